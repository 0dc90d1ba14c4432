"""bench/follower_hits.py: the geometry of the followers' hits under way, from real formation episodes."""

import json
import math

import pytest
from conftest import load_script  # test/ is on sys.path under pytest


def _module():
    return load_script("bench/follower_hits.py")


def test_bearing_is_from_the_heading_positive_to_port():
    mod = _module()
    assert mod.relative_bearing_deg([0, 0], 0.0, [10, 0]) == pytest.approx(0.0)
    assert mod.relative_bearing_deg([0, 0], 0.0, [0, 10]) == pytest.approx(90.0)  # ENU: port is +y for a hull heading east
    assert mod.relative_bearing_deg([0, 0], math.pi / 2, [10, 0]) == pytest.approx(-90.0)
    assert mod.relative_bearing_deg([1, 1], 0.0, [-4, 1]) == pytest.approx(180.0)


def test_straight_run_clearance_against_hand_worked_passes():
    mod = _module()
    # east at 1 m/s past a still circle of radius 2 at (10, 5): closest at t = 10 s, 5 m centre to centre
    assert mod.straight_run_clearance([0, 0], 0.0, 1.0, [10, 5], 2.0, [0, 0]) == pytest.approx(3.0)
    # standing still while a circle of radius 1 comes down from (0, 10) at 1 m/s: it reaches the point
    assert mod.straight_run_clearance([0, 0], 0.0, 0.0, [0, 10], 1.0, [0, -1]) == pytest.approx(-1.0)
    # the same circle, but the point runs east at 2 m/s: at time t the gap is hypot(2t, 10 - t) - 1,
    # least at t = 2 s: hypot(4, 8) - 1
    assert mod.straight_run_clearance([0, 0], 0.0, 2.0, [0, 10], 1.0, [0, -1]) == pytest.approx(math.hypot(4, 8) - 1, abs=1e-9)


def test_every_hit_under_way_on_a_circle_is_measured(tmp_path):
    mod = _module()
    out = tmp_path / "hits.json"
    # F-ORCA on its own lidar is hit under way in most episodes (docs/followers.md): hits to measure
    assert mod.main(["--policy", "forca", "--followers", "6", "--obstacles", "10", "--episodes", "6",
                     "--seed", "4242", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    s = res["summary"]
    assert s["hits"] >= 1
    # the random arena's obstacles are circles: each hit classify_failure calls under way is measured
    assert s["hits"] == res["hits_underway_classified"]
    for h in res["hits"]:
        assert -180.0 < h["bearing_deg"] <= 180.0
        assert h["speed_mps"]["0.0"] >= 0.5  # under way at the hit
        assert set(h["straight_run_clears"]) == {"3.0", "5.0", "10.0"}
    assert sum(s["bearing_share"].values()) == pytest.approx(1.0)
    assert sum(s["by_follower"].values()) == s["hits"]


def test_bad_counts_are_refused_by_name(capsys):
    mod = _module()
    with pytest.raises(SystemExit) as e:
        mod.main(["--episodes", "0"])
    assert e.value.code == 2 and "--episodes must be >= 1, got 0" in capsys.readouterr().err
