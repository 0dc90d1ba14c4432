"""Hand-written blocks that survive the regeneration of a generated page (``docs/results.md``).

``usv-formation benchmark --write-results`` renders the page from one benchmark folder. Parts of
the published page come from elsewhere: sections kept from earlier runs (another budget, another
day) and prose that says what the figures mean. Such a part is wrapped in the markers below
(HTML comments, invisible where Markdown is rendered)::

    <!-- kept -->
    ... hand-written Markdown ...
    <!-- /kept -->

and regeneration puts it back before the same heading that followed it on the page before (the
next line starting with ``#`` outside any kept block), or at the end when that heading is gone.
A kept block holding a heading that the new run writes as well is refused: the run's section
and the kept one would stand side by side, one of them stale.
"""

from __future__ import annotations

from dataclasses import dataclass

BEGIN = "<!-- kept -->"
END = "<!-- /kept -->"


class KeptBlockError(ValueError):
    """Unbalanced markers, or a kept block that collides with a regenerated section."""


@dataclass(frozen=True)
class KeptBlock:
    text: str  # the block with its two marker lines, as it stood
    anchor: str | None  # the first heading after it outside kept blocks; None: the page's end
    line: int  # 1-based line of its BEGIN marker on the page it came from


def _is_heading(line: str) -> bool:
    return line.startswith("#")


def read_kept(text: str, source: str = "the page") -> list[KeptBlock]:
    """The kept blocks of ``text`` in page order, each with the heading it stood before."""
    lines = text.splitlines()
    spans: list[tuple[int, int]] = []
    start = None
    for i, line in enumerate(lines):
        marker = line.strip()
        if marker == BEGIN:
            if start is not None:
                raise KeptBlockError(f"{source} line {i + 1}: '{BEGIN}' inside the kept block opened at line "
                                     f"{start + 1}; close it with '{END}' first")
            start = i
        elif marker == END:
            if start is None:
                raise KeptBlockError(f"{source} line {i + 1}: '{END}' without a '{BEGIN}' before it")
            spans.append((start, i))
            start = None
    if start is not None:
        raise KeptBlockError(f"{source} line {start + 1}: '{BEGIN}' is never closed with '{END}'")
    inside = set()
    for a, b in spans:
        inside.update(range(a, b + 1))
    blocks = []
    for a, b in spans:
        anchor = next((lines[j] for j in range(b + 1, len(lines)) if j not in inside and _is_heading(lines[j])), None)
        blocks.append(KeptBlock("\n".join(lines[a:b + 1]), anchor, a + 1))
    return blocks


def merge_kept(new_text: str, blocks: list[KeptBlock], source: str = "the page") -> str:
    """``new_text`` with ``blocks`` put back, each before its anchor heading (at the end if the new
    page lacks it); blocks of one anchor keep their order."""
    if not blocks:
        return new_text
    new_lines = new_text.rstrip("\n").splitlines()
    generated = {line for line in new_lines if _is_heading(line)}
    for block in blocks:
        clash = next((line for line in block.text.splitlines() if _is_heading(line) and line in generated), None)
        if clash is not None:
            raise KeptBlockError(
                f"{source}: the kept block at line {block.line} holds the heading {clash!r}, which this run writes "
                f"too; take its markers away (the run's section replaces it) or leave that part out of the run")
    before: dict[str, list[str]] = {}
    at_end: list[str] = []
    for block in blocks:
        if block.anchor is not None and block.anchor in generated:
            before.setdefault(block.anchor, []).append(block.text)
        else:
            at_end.append(block.text)
    out: list[str] = []
    for line in new_lines:
        if line in before:
            for text in before.pop(line):
                out += [*text.splitlines(), ""]
        out.append(line)
    for text in at_end:
        out += ["", *text.splitlines()]
    return "\n".join(out) + "\n"
