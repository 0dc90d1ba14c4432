"""Hand-written blocks of a generated page survive its regeneration (usv_formation/analysis/kept_blocks.py)."""

import pytest

from usv_formation.analysis.kept_blocks import BEGIN, END, KeptBlockError, merge_kept, read_kept

OLD = f"""# Title

Made by a run.

{BEGIN}
What the figures mean, by hand.
{END}

## Fig. 7

kept from another run? no: generated

{BEGIN}
## Fig. 8 (an earlier run)
its table
{END}

{BEGIN}
a second note before Fig. 9
{END}
## Fig. 9

generated table

{BEGIN}
a closing note
{END}
"""


def test_blocks_are_read_with_the_heading_after_them():
    blocks = read_kept(OLD)
    assert [b.anchor for b in blocks] == ["## Fig. 7", "## Fig. 9", "## Fig. 9", None]
    assert [b.line for b in blocks] == [5, 13, 18, 25]
    assert blocks[1].text == f"{BEGIN}\n## Fig. 8 (an earlier run)\nits table\n{END}"


def test_blocks_go_back_before_their_headings_in_order():
    new = "# Title\n\nMade by another run.\n\n## Fig. 7\n\nnew fig 7\n\n## Fig. 9\n\nnew table\n"
    merged = merge_kept(new, read_kept(OLD))
    lines = merged.splitlines()
    note, fig7 = lines.index("What the figures mean, by hand."), lines.index("## Fig. 7")
    fig8, second, fig9 = (lines.index("## Fig. 8 (an earlier run)"), lines.index("a second note before Fig. 9"),
                          lines.index("## Fig. 9"))
    assert lines.index("Made by another run.") < note < fig7 < lines.index("new fig 7") < fig8 < second < fig9
    assert lines[-2:] == ["a closing note", END]
    assert merged.count(BEGIN) == 4 and merged.count(END) == 4
    # idempotent: regenerating the merged page with the same run changes nothing
    assert merge_kept(new, read_kept(merged)) == merged


def test_a_missing_anchor_puts_the_block_at_the_end():
    merged = merge_kept("# Title\n\n## Fig. 9\n\nx\n", read_kept(OLD)[:1])
    assert merged.splitlines()[-3:] == [BEGIN, "What the figures mean, by hand.", END]


def test_no_blocks_leaves_the_page_alone():
    assert merge_kept("# T\n\nbody\n", read_kept("# T\n\nold body\n")) == "# T\n\nbody\n"


@pytest.mark.parametrize("text, message", [
    (f"a\n{BEGIN}\nb\n", "line 2: '<!-- kept -->' is never closed"),
    (f"a\n{END}\n", "line 2: '<!-- /kept -->' without"),
    (f"{BEGIN}\n{BEGIN}\n{END}\n", "line 2: '<!-- kept -->' inside the kept block opened at line 1"),
])
def test_unbalanced_markers_are_named_by_line(text, message):
    with pytest.raises(KeptBlockError, match="doc.md " + message.replace("(", r"\(")):
        read_kept(text, "doc.md")


def test_a_kept_section_that_the_run_writes_too_is_refused():
    with pytest.raises(KeptBlockError, match=r"line 13 holds the heading '## Fig. 8 \(an earlier run\)'"):
        merge_kept("# Title\n\n## Fig. 8 (an earlier run)\n\nnew\n", read_kept(OLD))
