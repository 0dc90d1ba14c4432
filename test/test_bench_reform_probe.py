"""bench/reform_probe.py: the scripted way back into the place and the true-state speed shield,
checked against hand geometry (docs/followers.md, "A way back into the place by hand")."""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import load_script  # test/ is on sys.path under pytest

mod = load_script("bench/reform_probe.py")


def test_the_way_back_brings_a_stopped_hull_beside_its_place_into_it():
    """A hull stopped 5 m beside a fixed place, heading past it (the place inside its turning
    circle, the stuck follower's case), and one 30 m behind it: the law's loop ends them within
    1 m of the place, below 0.2 m/s, inside 90 s, in the real vessel model."""
    from usv_formation.core.guidance import PlaceKeeping, SteeringParams
    from usv_formation.core.vessel import VesselBatch, VesselParams
    from usv_formation.core.world import FormationParams

    vp, pk = VesselParams.from_file(), PlaceKeeping()
    steering = replace(SteeringParams.from_params(FormationParams.from_file(), vp), heading_gain=pk.heading_gain,
                       yaw_rate_gain=pk.yaw_rate_gain)
    b = VesselBatch(vp, 2, 1)
    b.reset(np.array([[[0.0, 5.0, 0.0]], [[-30.0, 0.0, 0.5]]]), None)
    place = np.zeros((2, 2))
    for _ in range(180):
        rudder, speed = mod.reform_command(b.eta[:, 0], b.nu[:, 0], place, steering, pk)
        b.step(rudder[:, None], speed[:, None], 0.5)
    assert (np.hypot(*b.eta[:, 0, :2].T) < 1.0).all(), b.eta[:, 0, :2]
    assert (np.hypot(b.nu[:, 0, 0], b.nu[:, 0, 1]) < 0.2).all()


def test_a_fellow_ahead_is_one_within_the_range_and_the_bow_sector():
    pos, psi = np.zeros(2), np.array(0.0)
    assert mod.fellow_ahead(pos, psi, np.array([[5.0, 0.0]]), 8.0)
    assert mod.fellow_ahead(pos, psi, np.array([[5.0, 4.0]]), 8.0)  # 38.7 deg off the bow
    assert not mod.fellow_ahead(pos, psi, np.array([[0.0, 5.0]]), 8.0)  # abeam
    assert not mod.fellow_ahead(pos, psi, np.array([[9.0, 0.0]]), 8.0)  # too far
    assert not mod.fellow_ahead(pos, psi, np.array([[-5.0, 0.0]]), 8.0)  # astern


def test_the_nearest_unexplained_return_leaves_out_the_fellows():
    ranges = np.full(24, 60.0)
    ranges[0], ranges[6] = 10.0, 20.0  # dead ahead at 10 m, 90 deg to port at 20 m
    pos, psi = np.zeros(2), np.array(0.0)
    assert mod.unexplained_return(pos, psi, ranges, 60.0, np.array([[50.0, 50.0]])) == pytest.approx(10.0)
    # a fellow 2 m beyond the return ahead explains it: the next is the one at 20 m
    assert mod.unexplained_return(pos, psi, ranges, 60.0, np.array([[12.0, 0.0]])) == pytest.approx(20.0)
    assert mod.unexplained_return(pos, psi, np.full(24, 60.0), 60.0, np.array([[12.0, 0.0]])) == math.inf


def test_widest_gap_speed_takes_the_widest_and_the_slower_on_a_tie():
    gaps = np.array([[1.0, 3.0, 2.0, 3.0, 0.0, -1.0], [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]])
    assert list(mod.widest_gap_speed(gaps)) == [1.0, 0.0]


class _World:
    """The parts of a World that speed_shield reads: one environment, two followers."""

    dt = 0.5

    def __init__(self, circles, circle_vel):
        self.vessels = type("V", (), {})()
        self.vessels.eta = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 100.0, 0.0]]])
        self.obs = {"velocity": np.array([[[4.0, 0.0], [4.0, 0.0], [4.0, 0.0]]])}
        self.circles, self.circle_vel = np.array([circles], float), np.array([circle_vel], float)


def test_the_shield_slows_a_follower_whose_run_meets_a_circle_and_leaves_the_others():
    # follower 1 at the origin heading +x at 4 m/s, a still circle of radius 3 at (15, 0): at
    # 4 m/s it is hit inside 5 s; of 0..5 m/s, 0 keeps the widest gap. Follower 2 is far off it.
    w = _World([[15.0, 0.0, 3.0], [0.0, 0.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
    cmd = np.array([[[0.1, 4.0], [-0.1, 4.0]]])
    out, trig = mod.speed_shield(cmd, w, 5.0, fellows=False)
    assert trig.tolist() == [[True, False]]
    assert out.tolist() == [[[0.1, 0.0], [-0.1, 4.0]]]  # the rudder is left as it was
    # a circle crossing ahead: at (15, -10) going +y at 2 m/s it crosses the track at 5 s. Slow
    # runs keep clear of it; the shield takes the widest gap of 0..5 m/s, which is 0 here.
    w = _World([[15.0, -10.0, 3.0]], [[0.0, 2.0]])
    out, trig = mod.speed_shield(np.array([[[0.0, 3.0], [0.0, 3.0]]]), w, 5.0, fellows=False)
    assert trig.tolist() == [[True, False]] and out[0, 0, 1] == 0.0


def test_the_fellow_shield_holds_a_hull_off_a_fellow_in_its_way_from_the_shared_states():
    from usv_formation.core.senses import FollowerSenses

    # follower 0 at the origin heading +x, told 3 m/s; follower 1 stopped 10 m ahead of it, and
    # far from follower 0's way follower 1 is told 3 m/s too (heading +y, nothing ahead)
    eta = np.array([[[0.0, 0.0, 0.0], [10.0, 0.0, math.pi / 2]]])
    nu = np.zeros((1, 2, 3))
    s = FollowerSenses(np.zeros(1), eta, nu, np.zeros((1, 2)), np.full((1, 2, 24), 60.0), np.zeros((1, 3)),
                       np.zeros((1, 3)), fellow_eta=eta[:, [1, 0]][:, :, None], fellow_nu=nu[:, [1, 0]][:, :, None])
    speed, held = mod.fellow_speed_shield(s, np.array([[3.0, 3.0]]), 5.0)
    # 3 m/s for 5 s runs 15 m into the fellow; of 0..5 m/s, 0 keeps the widest gap (10 - 4.85 m)
    assert held.tolist() == [[True, False]]
    assert speed.tolist() == [[0.0, 3.0]]


def test_arrival_history_tells_the_four_ways_apart():
    # four followers of one episode, the leader holding from the second step on
    h = mod.ArrivalHistory(1, 4)
    steps = [  # (errors, speeds, leader held)
        ([5.0, 1.0, 1.0, 1.0], [0.0, 0.1, 0.1, 0.1], False),  # before the hold: nothing counts
        ([5.0, 1.5, 1.5, 1.5], [0.0, 2.0, 0.1, 0.1], True),   # 1 passes at 2 m/s; 2 and 3 parked
        ([4.0, 3.0, 2.5, 3.0], [0.1, 1.5, 0.15, 1.0], True),  # 2 slides out at 0.15 m/s; 3 leaves at 1 m/s
        ([4.0, 5.0, 3.0, 3.5], [0.0, 0.0, 0.0, 0.1], True),
    ]
    for err, speed, held in steps:
        h.update(np.array([err]), np.array([speed]), np.array([held]))
    assert [h.how_late(0, i) for i in range(4)] == ["never_back", "passed_through", "slid_out", "left_under_way"]
    assert list(h.closest_held[0]) == [4.0, 1.5, 1.5, 1.5]


def test_arrival_history_counts_nothing_before_the_leader_holds():
    h = mod.ArrivalHistory(1, 1)
    h.update(np.array([[0.5]]), np.array([[0.0]]), np.array([False]))
    h.update(np.array([[3.0]]), np.array([[0.0]]), np.array([True]))
    assert h.how_late(0, 0) == "never_back" and h.closest_held[0, 0] == 3.0
