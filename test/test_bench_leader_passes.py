"""bench/leader_passes.py: the leader's closest passes by side, from real formation episodes."""

import json

import pytest
from conftest import load_script  # test/ is on sys.path under pytest


def _module():
    return load_script("bench/leader_passes.py")


def test_passes_nest_by_distance_and_are_written(tmp_path):
    mod = _module()
    out = tmp_path / "passes.json"
    assert mod.main(["--policy", "forca", "--followers", "3", "--obstacles", "4", "--episodes", "3",
                     "--seed", "4242", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    bands = [res["passes"][f"within_{b:g}_m"] for b in mod.BANDS_M]
    for side in ("port", "starboard"):
        counts = [b[side] for b in bands]
        assert counts == sorted(counts), (side, counts)  # a pass within 10 m is also within 15 m
    # each obstacle of each episode is counted once, on one side
    assert 0 < bands[-1]["port"] + bands[-1]["starboard"] <= res["circles"]
    assert 0.0 <= res["success_rate"] <= 1.0 and res["closest_m_median"] is not None


def test_bad_counts_are_refused_by_name(capsys):
    mod = _module()
    with pytest.raises(SystemExit) as e:
        mod.main(["--episodes", "0"])
    assert e.value.code == 2 and "--episodes must be >= 1, got 0" in capsys.readouterr().err
