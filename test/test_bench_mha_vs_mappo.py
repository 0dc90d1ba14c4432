"""bench/mha_vs_mappo.py --lineage: whole lineages' histories laid end to end, thresholds on full windows."""

import json
from pathlib import Path

import pytest
from conftest import load_script  # test/ is on sys.path under pytest


def _module():
    return load_script("bench/mha_vs_mappo.py")


def _rows(steps_success_episodes):
    return [{"steps": s, "success_rate": r, "episodes": e} for s, r, e in steps_success_episodes]


def _write_lineage(root: Path, algo: str, stages: dict) -> None:
    for stage, rows in stages.items():
        (root / stage).mkdir(parents=True)
        (root / stage / f"{algo}_6.history.json").write_text(json.dumps(_rows(rows)))


def test_stages_are_laid_end_to_end_and_thin_windows_left_out(tmp_path):
    mod = _module()
    # stage 3 holds stages 1-3 (one resumed run, cumulative); stages 4-6 count steps and episodes from 0
    _write_lineage(tmp_path, "mappo", {
        "stage3": [(100, 1.0, 20), (200, 0.3, 250), (300, 0.55, 400)],
        "stage4": [(50, 0.9, 20), (100, 0.4, 210)],
        "stage5": [(50, 0.5, 199), (100, 0.62, 200)],
        "stage6": [(40, 0.81, 300)],
    })
    hist = mod.lineage_history(tmp_path, "mappo")
    # the first row of stage 3 (20 episodes) and of stage 4 and 5 (under 200) are not over a full window
    assert [(h["steps"], h["stage"]) for h in hist] == [
        (200, "stage3"), (300, "stage3"), (400, "stage4"), (500, "stage5"), (540, "stage6")]
    # 100 % over 20 episodes at step 100 does not count as reaching 50 %
    assert mod.steps_to(hist, 0.5) == 300
    assert mod.steps_to(hist, 0.6) == 500
    assert mod.steps_to(hist, 0.8) == 540
    assert mod.steps_to(hist, 0.9) is None


def test_an_unfinished_lineage_and_an_unknown_algorithm_are_named(tmp_path):
    mod = _module()
    _write_lineage(tmp_path, "mappo", {"stage3": [(100, 0.5, 300)]})
    with pytest.raises(SystemExit, match=r"stage4/mappo_6.history.json is missing"):
        mod.main(["--lineage", "mappo", "1", str(tmp_path), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit, match=r"algorithm 'foo' is unknown; allowed: \['mha_mappo', 'mappo'\]"):
        mod.main(["--lineage", "foo", "1", str(tmp_path), "--out", str(tmp_path / "o")])
