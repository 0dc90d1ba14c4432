"""The classical baselines: APF and DWA leaders, F-APF followers (core, no ROS).

Hand-checkable geometry for each law, the DWA's dynamic window as a property over random
states, its vessel constants against the vessel model, and each method end to end on a small
evaluation. F-ORCA's half-plane property (the velocity ORCA chooses satisfies every ORCA
half-plane when the program is feasible, and is the closest such velocity to v_pref) is
checked in ``test_orca.py::test_feasible_result_satisfies_every_half_plane_and_is_optimal``
(800 random problems, with and without polygon obstacles), not repeated here.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from usv_formation.policies.apf import APFPolicy, APFParams, apf_command, apf_force
from usv_formation.core.guidance import SteeringParams, heading_rudder
from usv_formation.policies.dwa import DWAPolicy, DWAParams, dwa_command, dwa_plan, dynamic_window
from usv_formation.policies.base import LeaderContext
from usv_formation.policies.engine import EngineLeader, engine_followers
from usv_formation.policies.fapf import FAPFParams, fapf_command, fapf_repulsion, fapf_velocity
from usv_formation.core.lidar import beam_angles
from usv_formation.core.params import ParameterError
from usv_formation.core.scenario import parse_scenario
from usv_formation.core.tasks import LeaderTask
from usv_formation.core.vessel import VesselBatch, VesselParams
from usv_formation.core.world import FormationParams, World

VP = VesselParams.from_file()
STEER = SteeringParams.from_params(FormationParams.from_file(), VP)
APF = APFParams.from_file()
DWA = DWAParams.from_file()
FAPF = FAPFParams.from_file()
OPEN = np.full(24, 60.0)  # a scan with no return
BEAM = 2 * math.pi / 24  # 15 deg between beams; beam 0 ahead, 6 to port, 18 to starboard


def _scan(**beams):
    """A 24-beam scan reading 60 m except the given beams (``b0=12.0`` etc.)."""
    r = OPEN.copy()
    for k, v in beams.items():
        r[int(k[1:])] = v
    return r


# ----------------------------------------------------------------------- parameters

def test_shipped_baseline_parameters_load_and_bad_ones_are_refused(tmp_path):
    assert APF.influence_distance > 0 and DWA.n_speeds >= 2 and FAPF.consensus_gain > 0
    assert (APFParams(), DWAParams(), FAPFParams()) == (APF, DWA, FAPF)  # the dataclass defaults are the file's
    with pytest.raises(ParameterError, match=r"apf.influence_distance.*-1"):
        replace(APF, influence_distance=-1.0)
    with pytest.raises(ParameterError, match=r"dwa.n_speeds"):
        replace(DWA, n_speeds=1)
    with pytest.raises(ParameterError, match=r"fapf.leader_velocity_feedforward"):
        replace(FAPF, leader_velocity_feedforward=2.0)
    bad = tmp_path / "b.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    apf: {attraction_gain: 1.0}\n")
    with pytest.raises(ParameterError, match=r"missing parameter 'apf.repulsion_gain'"):
        APFParams.from_file(bad)
    with pytest.raises(ParameterError, match=r"missing parameter section 'dwa'"):
        DWAParams.from_file(bad)


# ----------------------------------------------------------------------- APF

def test_apf_without_obstacles_heads_straight_for_the_goal():
    eta, nu = np.array([0.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    goal = 200.0 * np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    force = apf_force(eta, OPEN, goal, APF)
    np.testing.assert_allclose(force, APF.attraction_gain * goal / 200.0, atol=1e-12)  # the conic well: unit pull
    rudder, speed = apf_command(eta, nu, OPEN, goal, 4.0, 10.0, APF, STEER)
    want, _ = heading_rudder(0.0, 0.0, math.radians(30), STEER)
    assert rudder == pytest.approx(float(want), abs=1e-12) and rudder > 0  # goal to port: port rudder
    # cruise x max(turn_speed_fraction, cos(heading error)): the shipped fraction 1.0 keeps the cruise speed
    assert speed == pytest.approx(4.0 * max(APF.turn_speed_fraction, math.cos(math.radians(30))), abs=1e-12)
    slowing = replace(APF, turn_speed_fraction=0.4)
    assert apf_command(eta, nu, OPEN, goal, 4.0, 10.0, slowing, STEER)[1] == pytest.approx(
        4.0 * math.cos(math.radians(30)), abs=1e-12)


def test_apf_close_obstacle_on_the_bow_turns_it_away():
    """An obstacle dead ahead, slightly to port: beam 0 (ahead) reads 12 m and beam 1 (15 deg to port)
    10 m. Each pushes back along its beam; beam 1's push has a starboard (-y) component, so the
    heading sought turns to starboard: negative rudder."""
    eta, nu = np.array([0.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    goal = np.array([200.0, 0.0])
    ranges = _scan(b0=12.0, b1=10.0)
    rho0, k = APF.influence_distance, APF.repulsion_gain
    assert 12.0 < rho0
    m0 = k * (1 / 12.0 - 1 / rho0) / 12.0 ** 2
    m1 = k * (1 / 10.0 - 1 / rho0) / 10.0 ** 2
    want = np.array([APF.attraction_gain - m0 - m1 * math.cos(BEAM), -m1 * math.sin(BEAM)])
    np.testing.assert_allclose(apf_force(eta, ranges, goal, APF), want, rtol=1e-12)
    rudder, speed = apf_command(eta, nu, ranges, goal, 4.0, 10.0, APF, STEER)
    free_rudder, free_speed = apf_command(eta, nu, OPEN, goal, 4.0, 10.0, APF, STEER)
    assert free_rudder == 0.0 and rudder < 0.0
    err = math.atan2(want[1], want[0])  # the heading error (the vessel heads along +x)
    push = min(1.0, math.hypot(*want) / APF.attraction_gain)
    assert speed == pytest.approx(4.0 * push * max(APF.turn_speed_fraction, math.cos(err)), abs=1e-12)
    # the mirror image (obstacle slightly to starboard) turns it to port by the same amount
    mirror, _ = apf_command(eta, nu, _scan(b0=12.0, b23=10.0), goal, 4.0, 10.0, APF, STEER)
    assert mirror == pytest.approx(-rudder, abs=1e-12)


def test_apf_ignores_returns_beyond_its_influence_and_stops_at_the_goal():
    eta, nu = np.array([0.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    goal = np.array([200.0, 0.0])
    far = _scan(b0=APF.influence_distance + 0.1)
    np.testing.assert_array_equal(apf_force(eta, far, goal, APF), apf_force(eta, OPEN, goal, APF))
    assert apf_command(eta, nu, OPEN, np.array([5.0, 0.0]), 4.0, 10.0, APF, STEER) == (0.0, 0.0)


def test_apf_is_repelled_by_an_obstacle_in_the_engine():
    """A static disc just off the straight line to the goal: the APF leader passes it on the far
    side, at a distance, where the straight-line (no avoidance) track would hit it."""
    sc = parse_scenario({"name": "apf_one", "kind": "scripted", "duration": 100.0,
                         "leader": {"start": [0.0, 0.0, 0.0], "goal": [200.0, 0.0], "cruise_speed": 4.0},
                         "formation": {"layout": "column", "n_followers": 1, "spacing": 15.0},
                         "obstacles": {"circles": [80.0, 2.0, 6.0]}})
    task = LeaderTask(sc, 1, auto_reset=False)
    lead = EngineLeader(APFPolicy(LeaderContext.from_world(task.world)), task.world)
    closest, y_at_obstacle = math.inf, None
    for _ in range(200):
        obs, rew, term, trunc, info = task.step(lead())
        x, y = task.world.vessels.eta[0, 0, :2]
        closest = min(closest, math.hypot(x - 80.0, y - 2.0))
        if y_at_obstacle is None and x >= 80.0:
            y_at_obstacle = y
        if term[0] or trunc[0]:
            break
    assert info["success"][0] and not info["collision"][0]
    assert y_at_obstacle < -6.0  # passed to starboard of the disc (centre y = +2, radius 6)
    assert closest > 6.0 + FormationParams.from_file().vessel_radius


# ----------------------------------------------------------------------- DWA

def test_dwa_constants_match_the_vessel_model():
    """The window's limits are ones the hull meets within one period (so the window holds only what
    it can reach), and its turning constants are the hull's steady turns (bench/tune_baselines.py --measure)."""
    dt = 0.5
    vb = VesselBatch(VP, 3, 1)
    vb.reset(np.zeros((3, 1, 3)), np.tile([2.0, 0.0, 0.0], (3, 1))[:, None])
    for _ in range(60):
        vb.step(np.zeros((3, 1)), np.full((3, 1), 2.0), dt)
    nu0 = vb.nu.copy()
    vb.step(np.array([[0.0], [0.0], [STEER.rudder_max]]), np.array([[5.0], [0.0], [2.0]]), dt)
    d = (vb.nu - nu0)[:, 0] / dt
    assert d[0, 0] >= DWA.max_surge_accel
    assert -d[1, 0] >= DWA.max_surge_decel
    assert d[2, 2] >= DWA.max_yaw_accel
    # steady turns at 3 m/s: full action rudder and 10 deg
    vb = VesselBatch(VP, 2, 1)
    vb.reset(np.zeros((2, 1, 3)), np.tile([3.0, 0.0, 0.0], (2, 1))[:, None])
    rud = np.array([[STEER.rudder_max], [math.radians(10.0)]])
    for _ in range(200):
        vb.step(rud, np.full((2, 1), 3.0), dt)
    u, r = vb.nu[:, 0, 0], vb.nu[:, 0, 2]
    assert u[0] / r[0] == pytest.approx(DWA.min_turn_radius, rel=0.02)
    assert r[1] == pytest.approx(u[1] * rud[1, 0] / DWA.turn_rudder_length, rel=0.06)


def test_dwa_choice_stays_inside_the_dynamic_window():
    rng = np.random.default_rng(5)
    n = 400
    dt = 0.5
    u0 = rng.uniform(0.0, 4.5, n)
    r0 = rng.uniform(-0.25, 0.25, n)
    eta = np.stack([rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-math.pi, math.pi, n)], -1)
    nu = np.stack([u0, rng.uniform(-0.3, 0.3, n), r0], -1)
    ranges = np.where(rng.random((n, 24)) < 0.3, rng.uniform(3.0, 59.0, (n, 24)), 60.0)
    goal = rng.uniform(-250, 250, (n, 2))
    plan = dwa_plan(eta, nu, ranges, goal, 4.0, 10.0, DWA, dt)
    tol = 1e-12
    for u_s, r_s in ((plan["speeds"], plan["yaw_rates"]), (plan["speed"][:, None, None], plan["yaw_rate"][:, None, None])):
        du = u_s - u0[:, None, None]
        dr = r_s - r0[:, None, None]
        assert np.all(du <= DWA.max_surge_accel * dt + tol) and np.all(du >= -DWA.max_surge_decel * dt - tol)
        assert np.all(np.abs(dr) <= DWA.max_yaw_accel * dt + tol)
        assert np.all((u_s >= -tol) & (u_s <= 4.0 + tol))
    # and, where the window allows it, within what the hull can hold at that speed
    hold = plan["speed"] / DWA.min_turn_radius
    reach_ok = np.abs(np.clip(r0, -hold, hold) - r0) <= DWA.max_yaw_accel * dt
    assert np.all(np.abs(plan["yaw_rate"][reach_ok]) <= hold[reach_ok] + tol)
    rudder, speed, _ = dwa_command(eta, nu, ranges, goal, 4.0, 10.0, DWA, STEER, dt)
    assert np.all(np.abs(rudder) <= STEER.rudder_max) and np.all(np.isfinite(rudder))
    np.testing.assert_array_equal(speed, plan["speed"])


def test_dwa_window_by_hand():
    speeds, rates = dynamic_window(np.array(2.0), np.array(0.0), np.array(4.0), DWA, 0.5)
    np.testing.assert_allclose(speeds[:, 0], np.linspace(2.0 - 0.5 * DWA.max_surge_decel,
                                                         2.0 + 0.5 * DWA.max_surge_accel, DWA.n_speeds))
    # at each speed: |r| <= u / R_min (tighter than 0.5 s x the yaw acceleration here), evenly sampled
    hold = speeds[:, 0] / DWA.min_turn_radius
    assert np.all(hold < 0.5 * DWA.max_yaw_accel)
    np.testing.assert_allclose(rates[:, 0], -hold)
    np.testing.assert_allclose(rates[:, -1], hold)
    # at rest: no yaw rate can be held, and the window only speeds up
    speeds, rates = dynamic_window(np.array(0.0), np.array(0.0), np.array(4.0), DWA, 0.5)
    assert speeds.min() == 0.0 and speeds.max() == pytest.approx(0.5 * DWA.max_surge_accel)
    assert np.all(rates[0] == 0.0)
    assert np.all(np.abs(rates) <= speeds / DWA.min_turn_radius + 1e-15)


def test_dwa_goes_straight_in_open_water_and_turns_off_the_straight_arc_for_an_obstacle_ahead():
    eta, nu = np.array([[0.0, 0.0, 0.0]]), np.array([[3.0, 0.0, 0.0]])
    goal = np.array([[200.0, 0.0]])
    free = dwa_plan(eta, nu, OPEN[None], goal, 4.0, 10.0, DWA, 0.5)
    assert free["yaw_rate"][0] == 0.0  # the straight arc, the middle sample of a symmetric window
    assert free["speed"][0] == pytest.approx(min(4.0, 3.0 + 0.5 * DWA.max_surge_accel))
    blocked_scan = _scan(b0=15.0, b1=15.5, b23=15.5)  # a wall of returns 15 m ahead
    blocked = dwa_plan(eta, nu, blocked_scan[None], goal, 4.0, 10.0, DWA, 0.5)
    mid = DWA.n_yaw_rates // 2
    assert blocked["yaw_rate"][0] != 0.0
    assert np.all(blocked["yaw_rates"][0, :, mid] == 0.0)  # the straight arcs were there to choose
    # the chosen arc keeps more clearance than the straight one at the same speed
    s = int(np.argmin(np.abs(blocked["speeds"][0, :, 0] - blocked["speed"][0])))
    chosen = blocked["clearance"][0].ravel()[blocked["index"][0]]
    assert chosen > blocked["clearance"][0, s, mid]
    # rudder from the hull's steady turn plus the yaw-rate feedback, by hand
    rudder, speed, plan = dwa_command(eta, nu, blocked_scan[None], goal, 4.0, 10.0, DWA, STEER, 0.5)
    want = plan["yaw_rate"][0] * DWA.turn_rudder_length / 3.0 + DWA.yaw_rate_feedback * plan["yaw_rate"][0]
    assert rudder[0] == pytest.approx(float(np.clip(want, -STEER.rudder_max, STEER.rudder_max)), abs=1e-12)
    assert speed[0] == plan["speed"][0]


def test_dwa_reaches_the_goal_in_an_empty_arena():
    sc = parse_scenario({"name": "dwa_open", "kind": "scripted", "duration": 120.0,
                         "leader": {"start": [0.0, 0.0, 0.0], "goal": [150.0, 90.0], "cruise_speed": 4.0},
                         "formation": {"layout": "column", "n_followers": 1, "spacing": 15.0}})
    task = LeaderTask(sc, 1, auto_reset=False)
    lead = EngineLeader(DWAPolicy(LeaderContext.from_world(task.world)), task.world)
    for _ in range(240):
        obs, rew, term, trunc, info = task.step(lead())
        if term[0] or trunc[0]:
            break
    assert info["success"][0], task.world.obs["leader_goal_distance"]
    assert task.world.t[0] < 1.3 * math.hypot(150.0, 90.0) / 4.0  # near the straight-line time at cruise


# ----------------------------------------------------------------------- F-APF

def test_fapf_without_obstacles_points_at_the_expected_position_with_epsilon_times_the_error():
    params = replace(FAPF, leader_velocity_feedforward=0.0)  # eq. 25 as printed
    eta = np.array([3.0, -1.0, 0.4])
    expected = np.array([4.8, 1.4])  # error (1.8, 2.4): 3 m
    v, raw = fapf_velocity(eta, OPEN, expected, np.zeros(2), params, 5.0)
    eps = params.consensus_gain
    assert eps * 3.0 < 5.0
    np.testing.assert_allclose(v, eps * np.array([1.8, 2.4]), atol=1e-12)
    assert math.hypot(*v) == pytest.approx(eps * 3.0, abs=1e-12)
    # with the feed-forward the leader's velocity is added
    ff = replace(FAPF, leader_velocity_feedforward=1.0)
    v_ff, _ = fapf_velocity(eta, OPEN, expected, np.array([1.0, -0.5]), ff, 5.0)
    np.testing.assert_allclose(v_ff, ff.consensus_gain * np.array([1.8, 2.4]) + [1.0, -0.5], atol=1e-12)
    # and steered along by forca_command: heading the velocity's direction
    rudder, speed, _ = fapf_command(eta, np.array([1.0, 0.0, 0.0]), OPEN, expected, np.zeros(2), 0.0, params, STEER)
    want, err = heading_rudder(0.4, 0.0, math.atan2(2.4, 1.8), STEER)
    assert rudder == pytest.approx(float(want), abs=1e-12)
    assert speed == pytest.approx(eps * 3.0 * max(FAPF.turn_speed_fraction, math.cos(float(err))), abs=1e-12)


def test_fapf_obstacle_within_influence_pushes_away_from_it():
    eta = np.array([0.0, 0.0, 0.0])
    rho0 = FAPF.influence_distance
    d = 0.5 * rho0
    port = _scan(b6=d)  # a return abeam to port (+y)
    rep = fapf_repulsion(eta, port, FAPF)
    np.testing.assert_allclose(rep, [0.0, -(1 / d - 1 / rho0)], atol=1e-12)  # pushed to starboard
    expected = np.array([4.0, 0.0])
    v_free, _ = fapf_velocity(eta, OPEN, expected, np.zeros(2), FAPF, 5.0)
    v, _ = fapf_velocity(eta, port, expected, np.zeros(2), FAPF, 5.0)
    np.testing.assert_allclose(v - v_free, FAPF.repulsion_gain * rep, atol=1e-9)
    # turned with the vessel: heading north, the same return (beam 6) lies to the west
    rep_n = fapf_repulsion(np.array([0.0, 0.0, math.pi / 2]), port, FAPF)
    np.testing.assert_allclose(rep_n, [1 / d - 1 / rho0, 0.0], atol=1e-12)
    # beyond the influence radius: nothing
    np.testing.assert_array_equal(fapf_repulsion(eta, _scan(b6=rho0 + 0.01), FAPF), [0.0, 0.0])


def test_fapf_velocity_above_the_maximum_is_scaled_down_keeping_its_direction():
    v, raw = fapf_velocity(np.zeros(3), OPEN, np.array([300.0, 400.0]), np.zeros(2), FAPF, 5.0)
    assert math.hypot(*raw) > 5.0
    assert math.hypot(*v) == pytest.approx(5.0, abs=1e-12)
    np.testing.assert_allclose(v / 5.0, raw / math.hypot(*raw), atol=1e-12)


def test_fapf_engine_policy_uses_the_expected_positions_and_scans():
    sc = parse_scenario({"name": "fapf_two", "kind": "scripted", "duration": 30.0,
                         "leader": {"start": [0.0, 0.0, 0.0], "goal": [150.0, 0.0], "cruise_speed": 3.0},
                         "formation": {"layout": "column", "n_followers": 2, "spacing": 15.0}})
    w = World(sc, 2)
    a = engine_followers("fapf", w)(w)
    assert a.shape == (2, 2, 2) and np.all(np.isfinite(a))
    eta, nu = w.vessels.eta, w.vessels.nu
    lead_v = w.obs["velocity"][:, 0]
    for e in range(2):
        for i in range(2):
            # the follower senses its scan as a LaserScan carries it (float32 ranges)
            ranges = w.obs["follower_scan"][e, i].astype(np.float32).astype(float)
            r, s, _ = fapf_command(eta[e, i + 1], nu[e, i + 1], ranges, w.obs["expected"][e, i],
                                   lead_v[e], w.obs["chi"][e], FAPF, STEER, angles=beam_angles(24))
            assert (a[e, i, 0], a[e, i, 1]) == (pytest.approx(float(r), abs=1e-12), pytest.approx(float(s), abs=1e-12))


# ----------------------------------------------------------------------- end to end

@pytest.mark.parametrize("policy", ["apf", "dwa"])
def test_leader_baselines_run_end_to_end(policy):
    from usv_formation.learn.evaluate import evaluate_leader

    r = evaluate_leader(policy, obstacles=1, episodes=10, seed=0)
    assert r["policy"] == policy and r["episodes"] == 10
    for k in ("success_rate", "collision_rate", "timeout_rate", "average_reward"):
        assert math.isfinite(r[k]), k
    assert r["success_rate"] + r["collision_rate"] + r["timeout_rate"] == pytest.approx(1.0)
    assert r["success_rate"] >= 0.5  # one obstacle: most arenas are passed


def test_fapf_followers_run_end_to_end():
    pytest.importorskip("torch")
    from usv_formation.learn.evaluate import FOLLOWER_POLICIES, evaluate_followers

    assert "fapf" in FOLLOWER_POLICIES
    r = evaluate_followers("fapf", n_followers=3, obstacles=1, episodes=10, seed=0)
    for k in ("success_rate", "collision_rate", "follower_collision_rate", "timeout_rate", "average_reward",
              "mean_formation_error_m"):
        assert math.isfinite(r[k]), k
    assert 0.0 <= r["mean_formation_error_m"] < 60.0


def test_unknown_leader_policy_lists_the_baselines():
    from usv_formation.learn.evaluate import evaluate_leader

    with pytest.raises(ValueError, match=r"'apf', 'dwa'"):
        evaluate_leader("apff", obstacles=1, episodes=1)
