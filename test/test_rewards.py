"""Leader and follower rewards (eqs. 17-23) against hand-worked values with Table 1's numbers."""

import textwrap

import numpy as np
import pytest

from usv_formation.core import rewards as rw
from usv_formation.core.params import ParameterError

LP, FP = rw.load_reward_params()


def test_table1_values_are_loaded():
    assert (LP.lidar_range, LP.safe_distance, LP.lambda_s1, LP.lambda_s2) == (60.0, 50.4, 1.04, 1.62)
    assert (FP.emergency_distance, FP.lambda_e, FP.tolerance_error, FP.max_error) == (20.7, 1.88, 0.5, 2.0)
    assert (FP.lambda_c, FP.lambda_v1, FP.lambda_v2) == (1.04, 0.77, 1.25)


def test_eq17_safety_paper_form():
    d = np.array([60.0, 55.0, 50.4, 30.0, 3.0])
    # >= R: 0; S1 <= d < R: -1.04 d; d < S1: +1.62 d
    np.testing.assert_allclose(rw.leader_safety_reward(d, LP), [0.0, -57.2, -52.416, 48.6, 4.86])


def test_eq17_safety_shaped_form():
    p = rw.LeaderRewardParams(safety_form="shaped")
    np.testing.assert_allclose(rw.leader_safety_reward([60.0, 50.4, 30.0], p), [0.0, 0.0, -1.62 * 20.4])


def test_leader_berth_term_is_off_by_default_and_acts_only_inside_its_distance():
    assert (LP.berth_distance, LP.berth_weight) == (0.0, 0.0)
    np.testing.assert_allclose(rw.leader_berth_reward([0.5, 10.0, 59.0], LP), [0.0, 0.0, 0.0])
    p = rw.LeaderRewardParams(berth_distance=25.0, berth_weight=0.2)
    # -0.2 (25 - d) inside 25 m, 0 from 25 m on
    np.testing.assert_allclose(rw.leader_berth_reward([5.0, 20.0, 25.0, 40.0], p), [-4.0, -1.0, 0.0, 0.0])
    tot, parts = rw.leader_reward(100.0, 98.0, 0.0, 20.0, False, False, p)
    assert parts["berth"] == pytest.approx(-1.0)
    assert tot == pytest.approx(parts["distance"] + parts["yaw"] + parts["safety"] - 1.0)


def test_leader_compound():
    tot, parts = rw.leader_reward(100.0, 98.0, 0.0, 60.0, False, False, LP)
    assert tot == pytest.approx(2.0 * 2.0 + 0.5 * 1.0 + 0.0)
    tot, _ = rw.leader_reward(100.0, 98.0, np.pi, 60.0, False, True, LP)
    assert tot == pytest.approx(4.0 - 0.5 + 200.0)
    tot, parts = rw.leader_reward(100.0, 98.0, 0.0, 1.0, True, False, LP)
    assert tot == -1000.0 and parts["collision"] == -1000.0


def test_eq18_formation_error():
    e = np.array([0.0, 0.5, 1.0, 1.99, 2.0, 5.0, 1.0])
    dm = np.array([30, 30, 30, 30, 30, 30, 10.0])
    np.testing.assert_allclose(rw.formation_error_reward(e, dm, FP), [3, 3, -1.88, -1.88 * 1.99, -10, -10, 0])


def test_eq21_speed():
    v = 3.0
    v_new = np.array([3.0, 3.5, 2.5, 4.0, 2.0, 4.0])
    dm = np.array([30, 30, 30, 30, 30, 10.0])
    np.testing.assert_allclose(rw.speed_reward(v_new, v, dm, FP), [1, 1, 1, -0.77, -1.25, 0])


def test_eq22_collision_avoidance():
    np.testing.assert_allclose(rw.collision_avoidance_reward([10.0, 25.0, 20.7, 1.0], [False, False, False, True], FP),
                               [-10.4, 0.0, 0.0, -1000.0])
    p = rw.FollowerRewardParams(proximity_form="shaped")
    assert rw.collision_avoidance_reward(10.0, False, p) == pytest.approx(-1.04 * 10.7)


def test_eq23_sum():
    tot, parts = rw.follower_reward(0.3, 3.2, 3.0, 30.0, False, FP)
    assert tot == pytest.approx(3 + 1 + 0)
    tot, parts = rw.follower_reward(0.3, 3.2, 3.0, 10.0, False, FP)  # emergency: only R_c
    assert tot == pytest.approx(-10.4) and parts["formation"] == 0 and parts["speed"] == 0


def _write(tmp_path, body):
    p = tmp_path / "training.yaml"
    p.write_text(textwrap.dedent(body))
    return p


def test_bad_reward_files(tmp_path):
    with pytest.raises(ParameterError, match="does not exist"):
        rw.load_reward_params(tmp_path / "nope.yaml")
    with pytest.raises(ParameterError, match="not valid YAML"):
        rw.load_reward_params(_write(tmp_path, "/**: {ros__parameters: [1, 2"))
    with pytest.raises(ParameterError, match="rewards"):
        rw.load_reward_params(_write(tmp_path, "/**:\n  ros__parameters:\n    algorithm: {}\n"))
    body = """
    /**:
      ros__parameters:
        rewards:
          leader: {lambda_s1: -1.0}
          follower: {}
    """
    with pytest.raises(ParameterError, match="rewards.leader.lambda_s1"):
        rw.load_reward_params(_write(tmp_path, body))
    body = body.replace("{lambda_s1: -1.0}", "{lamda_s1: 1.0}")
    with pytest.raises(ParameterError, match="lamda_s1"):
        rw.load_reward_params(_write(tmp_path, body))
    body = body.replace("{lamda_s1: 1.0}", "{safety_form: clever}")
    with pytest.raises(ParameterError, match="safety_form"):
        rw.load_reward_params(_write(tmp_path, body))


def test_collision_course_penalty_against_hand_worked_passes():
    """Ours (off by default): -w max_c (1 - t_c/T) clip((r_hull + r_c + m - d_c)/(r_hull + r_c + m), 0, 1)."""
    from dataclasses import replace

    assert FP.collision_course_weight == 0.0
    p = replace(FP, collision_course_weight=4.0, collision_course_horizon=10.0, collision_course_margin=1.0)
    hull = 2.0
    # a circle of radius 2 dead ahead at 20 m, closing at 4 m/s: meets at t = 5 s, d = 0
    # -> severity 1 * (1 - 5/10) = 0.5, penalty -2
    # a circle of radius 1 at (10, 4) still while the follower runs east at 1 m/s: closest at t = 10 s
    # (the horizon's end), d = 4, reach 4 -> severity 0
    # a circle of radius 1 at (0, 3), still, follower still: t = 0, d = 3, reach 4 -> 0.25
    rel_pos = np.array([[[20.0, 0.0]], [[10.0, 4.0]], [[0.0, 3.0]]])
    rel_vel = np.array([[[-4.0, 0.0]], [[-1.0, 0.0]], [[0.0, 0.0]]])
    radius = np.array([[2.0], [1.0], [1.0]])
    np.testing.assert_allclose(rw.collision_course_penalty(rel_pos, rel_vel, radius, hull, p), [-2.0, 0.0, -1.0])
    # a course that meets only beyond the horizon costs nothing; moving apart costs nothing
    np.testing.assert_allclose(rw.collision_course_penalty([[40.0 + 4 * 10, 0.0]], [[-4.0, 0.0]], [2.0], hull, p), 0.0)
    np.testing.assert_allclose(rw.collision_course_penalty([[20.0, 0.0]], [[4.0, 0.0]], [2.0], hull, p), 0.0)
    # the worst circle counts, and a radius-0 slot (no circle) never does
    both = rw.collision_course_penalty(np.concatenate([rel_pos[0], rel_pos[2]])[None],
                                       np.concatenate([rel_vel[0], rel_vel[2]])[None], [[2.0, 1.0]], hull, p)
    np.testing.assert_allclose(both, [-2.0])
    np.testing.assert_allclose(rw.collision_course_penalty([[[0.0, 0.0]]], [[[0.0, 0.0]]], [[0.0]], hull, p), [0.0])
    with pytest.raises(ParameterError, match="collision_course_horizon must be a finite number > 0 s, got 0"):
        replace(FP, collision_course_horizon=0)


def test_fellow_proximity_penalty_hand_values():
    from dataclasses import replace

    from usv_formation.core.rewards import FollowerRewardParams, fellow_proximity_penalty

    p = replace(FollowerRewardParams(), fellow_clearance=6.0, fellow_weight=5.0)
    r = 2.425
    # leader at 0; follower 1 at 7.85 m from it (rims 3 m apart), follower 2 100 m off everything
    pos = np.array([[0.0, 0.0], [7.85, 0.0], [0.0, 100.0]])
    out = fellow_proximity_penalty(pos, r, p)
    np.testing.assert_allclose(out, [-5.0 * (6.0 - 3.0) / 6.0, 0.0])
    # touching hulls cost the whole weight, and not more when they overlap
    pos[1] = [3.0, 0.0]
    np.testing.assert_allclose(fellow_proximity_penalty(pos, r, p), [-5.0, 0.0])
    # batched over environments
    assert fellow_proximity_penalty(np.stack([pos, pos]), r, p).shape == (2, 2)
    with pytest.raises(ParameterError, match="fellow_weight"):
        replace(FollowerRewardParams(), fellow_weight=1.0)  # no clearance
    with pytest.raises(ParameterError, match="fellow_clearance"):
        replace(FollowerRewardParams(), fellow_clearance=-1.0)
