"""Scenario files: loading, validation errors, target-ship tracks and random episodes."""

import math
import textwrap

import numpy as np
import pytest

from usv_formation.core.params import ParameterError
from usv_formation.core.scenario import available_scenarios, load_scenario, sample_random_episode

SHIPPED = ["hexagon", "random_arena", "six_dynamic", "triangle_static"]


def test_shipped_scenarios_load():
    assert set(SHIPPED) <= set(available_scenarios())
    for name in SHIPPED:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.duration > 0 and sc.n_followers == len(sc.offsets_d)
    hexagon = load_scenario("hexagon")
    assert hexagon.n_followers == 6 and hexagon.followers_start.shape == (6, 3)
    # yaw is given in degrees in the file and held in radians
    assert hexagon.leader_start[2] == pytest.approx(math.pi / 2)
    assert len(load_scenario("six_dynamic").target_ships) == 5


def test_unknown_scenario_lists_the_available_ones():
    with pytest.raises(ParameterError, match=r"unknown scenario 'atlantis'.*triangle_static"):
        load_scenario("atlantis")


def test_overrides_reach_the_random_arena():
    sc = load_scenario("random_arena", {"n_dynamic_obstacles": 3})
    assert sc.random.n_dynamic_obstacles == 3
    with pytest.raises(ParameterError, match="n_dynamic_obstacles"):
        load_scenario("random_arena", {"n_dynamic_obstacles": 11})
    with pytest.raises(ParameterError, match="n_dynamic_obstacles"):
        load_scenario("random_arena", {"n_dynamic_obstacles": "ten"})


BASE = """
/**:
  ros__parameters:
    scenario:
      name: t
      kind: scripted
      duration: 60.0
      leader: {start: [0.0, 0.0, 0.0], goal: [100.0, 0.0]}
      formation: {layout: ring, n_followers: 2, spacing: 10.0}
"""


def _file(tmp_path, text):
    p = tmp_path / "s.yaml"
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("old, new, word", [
    ("goal: [100.0, 0.0]", "goal: [100.0]", "scenario.leader.goal"),
    ("goal: [100.0, 0.0]", "gaol: [100.0, 0.0]", "scenario.leader.goal"),
    ("duration: 60.0", "duration: -5.0", "scenario.duration"),
    ("duration: 60.0", "duration: .nan", "scenario.duration"),
    ("kind: scripted", "kind: dreamt", "scenario.kind"),
    ("layout: ring", "layout: blob", "scenario.formation.layout"),
    ("n_followers: 2", "n_followers: 2.5", "scenario.formation.n_followers"),
])
def test_malformed_scenarios_name_the_parameter(tmp_path, old, new, word):
    with pytest.raises(ParameterError, match=word.replace(".", r"\.")):
        load_scenario(_file(tmp_path, BASE.replace(old, new)))


def test_bad_geometry_is_refused(tmp_path):
    cw = BASE + "      obstacles:\n        polygons: {box: [0.0, 0.0, 0.0, 10.0, 10.0, 10.0, 10.0, 0.0]}\n"
    with pytest.raises(ParameterError, match="counter-clockwise"):
        load_scenario(_file(tmp_path, cw))
    odd = BASE + "      obstacles:\n        circles: [1.0, 2.0]\n"
    with pytest.raises(ParameterError, match="multiple of 3"):
        load_scenario(_file(tmp_path, odd))
    neg = BASE + "      obstacles:\n        circles: [1.0, 2.0, -3.0]\n"
    with pytest.raises(ParameterError, match="radius"):
        load_scenario(_file(tmp_path, neg))
    with pytest.raises(ParameterError, match="not valid YAML"):
        load_scenario(_file(tmp_path, "/**: {ros__parameters: {scenario: [}"))
    with pytest.raises(ParameterError, match="does not exist"):
        load_scenario(tmp_path / "missing.yaml")


def test_target_ship_track_hand_worked(tmp_path):
    text = BASE + textwrap.indent(textwrap.dedent("""
    target_ships:
      ts: {length: 20.0, beam: 5.0, speed: 2.0, start_time: 10.0, waypoints: [0.0, 0.0, 100.0, 0.0, 100.0, 50.0]}
    """), "      ")
    ship = load_scenario(_file(tmp_path, text)).target_ships[0]
    np.testing.assert_allclose(ship.times, [10.0, 60.0, 85.0])
    xy, heading, vel = ship.state(np.array([0.0, 35.0, 70.0, 200.0]))
    np.testing.assert_allclose(xy, [[0, 0], [50, 0], [100, 20], [100, 50]])
    np.testing.assert_allclose(heading[1:3], [0.0, math.pi / 2])
    np.testing.assert_allclose(vel, [[0, 0], [2, 0], [0, 2], [0, 0]], atol=1e-12)
    # before the start and after the end a ship lies still, headed along its first / last leg;
    # at a waypoint it is on the leg that starts there
    xy, heading, vel = ship.state(np.array([[-5.0, 60.0], [85.0, 1e6]]))
    np.testing.assert_allclose(xy, [[[0, 0], [100, 0]], [[100, 50], [100, 50]]])
    np.testing.assert_allclose(heading, [[0.0, math.pi / 2], [math.pi / 2, math.pi / 2]])
    np.testing.assert_allclose(vel, [[[0, 0], [0, 2]], [[0, 0], [0, 0]]], atol=1e-12)


def test_random_episode_is_seeded_and_obstacles_cross_the_path():
    arena = load_scenario("random_arena").random
    a = sample_random_episode(arena, np.random.default_rng(7))
    b = sample_random_episode(arena, np.random.default_rng(7))
    c = sample_random_episode(arena, np.random.default_rng(8))
    np.testing.assert_array_equal(a["moving_circles"], b["moving_circles"])
    assert not np.allclose(a["moving_circles"], c["moving_circles"])
    assert np.hypot(*a["goal"]) == pytest.approx(arena.start_goal_distance)
    u = a["goal"] / np.linalg.norm(a["goal"])
    n = np.array([-u[1], u[0]])
    mc = a["moving_circles"]
    assert mc.shape == (arena.n_dynamic_obstacles, 5)
    speeds = np.hypot(mc[:, 3], mc[:, 4])
    assert np.all((speeds >= arena.obstacle_speed[0]) & (speeds <= arena.obstacle_speed[1]))
    # every obstacle passes within the lateral spread of the start-goal line at some time
    ts = np.linspace(0, 200, 2001)
    for x, y, r, vx, vy in mc:
        p = np.stack([x + vx * ts, y + vy * ts], -1)
        along, lateral = p @ u, p @ n
        inside = (along > 0) & (along < arena.start_goal_distance) & (np.abs(lateral) <= arena.lateral_spread + 1e-9)
        assert inside.any()
        assert np.hypot(x, y) > arena.spawn_clear_radius  # not on top of the start


def test_gathering_episodes_start_the_followers_out_and_leave_the_other_draws_alone():
    from dataclasses import replace

    from usv_formation.core.formation import expected_positions
    from usv_formation.core.scenario import sample_random_episodes
    from usv_formation.core.world import World

    sc = load_scenario("random_arena", {"n_dynamic_obstacles": 5, "gather_fraction": 0.5})
    assert sc.random.gather_fraction == 0.5
    with pytest.raises(ParameterError, match="gather_fraction"):
        load_scenario("random_arena", {"gather_fraction": 1.5})
    # the gathering draw comes last: every other draw is that of the arena without it
    plain = sample_random_episodes(replace(sc.random, gather_fraction=0.0), np.random.default_rng(4), 64)
    mixed = sample_random_episodes(sc.random, np.random.default_rng(4), 64)
    g = mixed["gather"]
    assert 10 < g.sum() < 54 and not plain["gather"].any()
    np.testing.assert_array_equal(mixed["start"], plain["start"])
    np.testing.assert_array_equal(mixed["moving_circles"], plain["moving_circles"])
    np.testing.assert_array_equal(mixed["goal"][~g], plain["goal"][~g])
    np.testing.assert_array_equal(mixed["goal"][g], mixed["start"][g, :2])  # the leader starts at its goal
    # in the world: the followers of a gathering start 40-90 m out, near their places' bearings,
    # heading back within 45 deg; the others start at their places
    w = World(sc, 32, seed=2)
    gather = np.hypot(*(w.goal - w.start[:, :2]).T) < 1e-9
    assert gather.any() and (~gather).any()
    rel = w.vessels.eta[:, 1:, :2] - w.start[:, None, :2]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    assert np.all((dist[gather] >= 40.0) & (dist[gather] <= 90.0))
    place = expected_positions(w.start[:, :2], w.start[:, 2], sc.offsets_d, sc.offsets_theta) - w.start[:, None, :2]
    off = np.angle(np.exp(1j * (np.arctan2(rel[..., 1], rel[..., 0]) - np.arctan2(place[..., 1], place[..., 0]))))
    assert np.all(np.abs(off[gather]) <= math.radians(20.0) + 1e-9)
    back = np.angle(np.exp(1j * (w.vessels.eta[..., 1:, 2] - np.arctan2(-rel[..., 1], -rel[..., 0]))))
    assert np.all(np.abs(back[gather]) <= math.radians(45.0) + 1e-9)
    assert np.all(np.hypot(*(rel - place)[~gather].transpose(2, 0, 1)) < 5.0)


def test_a_world_without_the_orca_reference_moves_and_senses_the_same():
    # with_orca=False (the ROS sim: no rewards) drops only eqs. 19-20's reference velocities
    from usv_formation.core.world import World

    sc = load_scenario("six_dynamic")
    a, b = World(sc, 2, seed=5), World(sc, 2, seed=5, with_orca=False)
    rng = np.random.default_rng(0)
    for _ in range(20):
        rudder, speed = rng.uniform(-0.3, 0.3, (2, a.n_vessels)), rng.uniform(0.0, 5.0, (2, a.n_vessels))
        a.step(rudder, speed)
        b.step(rudder, speed)
    assert {"pref_velocity", "orca_velocity", "orca_feasible"} <= a.obs.keys()
    assert not {"pref_velocity", "orca_velocity", "orca_feasible"} & b.obs.keys()
    np.testing.assert_array_equal(a.vessels.eta, b.vessels.eta)
    for k in b.obs:
        np.testing.assert_array_equal(a.obs[k], b.obs[k], err_msg=k)


def test_static_fraction_stills_obstacles_where_they_would_cross_and_leaves_the_rest():
    from dataclasses import replace

    from usv_formation.core.scenario import sample_random_episodes

    arena = load_scenario("random_arena").random
    plain = sample_random_episodes(arena, np.random.default_rng(11), 200)
    mixed = sample_random_episodes(replace(arena, static_fraction=0.3), np.random.default_rng(11), 200)
    a, b = plain["moving_circles"], mixed["moving_circles"]
    still = np.all(b[..., 3:5] == 0.0, axis=-1)
    assert 0.2 < still.mean() < 0.35  # 0.3, less the few kept moving near the start or goal
    np.testing.assert_array_equal(a[~still], b[~still])  # the others are the plain draws
    np.testing.assert_array_equal(a[..., 2], b[..., 2])
    np.testing.assert_array_equal(mixed["start"], plain["start"])
    np.testing.assert_array_equal(mixed["goal"], plain["goal"])
    # a still one lies on its moving twin's track, near the start-goal line (within the lateral
    # spread), and clear of the start and the goal
    e, k = np.nonzero(still)
    p0, v, p = a[e, k, :2], a[e, k, 3:5], b[e, k, :2]
    along = np.einsum("ij,ij->i", p - p0, v) / np.einsum("ij,ij->i", v, v)
    np.testing.assert_allclose(p0 + along[:, None] * v, p, atol=1e-9)
    g = plain["goal"][e]
    u = g / np.linalg.norm(g, axis=-1, keepdims=True)
    lateral = np.abs(p[:, 0] * u[:, 1] - p[:, 1] * u[:, 0])
    assert np.all(lateral <= arena.lateral_spread + 1e-9)
    clear = arena.spawn_clear_radius + b[e, k, 2]
    assert np.all(np.hypot(*p.T) > clear) and np.all(np.hypot(*(p - g).T) > clear)
    # the option is checked where the arena is read
    with pytest.raises(Exception, match="static_fraction"):
        load_scenario("random_arena", {"static_fraction": 1.5})


def test_a_scenario_park_error_is_read_and_only_allowed_where_the_leader_holds_station():
    """``formation.park_error`` / ``park_speed``: 0 and 0.2 by default (the paper's end), read where
    the leader holds station (cruise_speed 0), a named error where it cruises."""
    from usv_formation.core.scenario import load_scenario, parse_scenario
    from usv_formation.core.params import ParameterError, load_ros_params
    from usv_formation.core.scenario import scenario_path

    assert load_scenario("triangle_static").park_error == 0.0
    assert load_scenario("triangle_static").park_speed == 0.2
    raw = dict(load_ros_params(scenario_path("hexagon"))["scenario"])
    raw["formation"] = {**raw["formation"], "park_error": 1.0, "park_speed": 0.1}
    sc = parse_scenario(raw)
    assert (sc.park_error, sc.park_speed) == (1.0, 0.1)
    raw["leader"] = {**raw["leader"], "cruise_speed": 4.0}
    with pytest.raises(ParameterError, match=r"scenario\.formation\.park_error.*cruise_speed"):
        parse_scenario(raw)
    raw["leader"]["cruise_speed"] = 0.0
    raw["formation"]["park_speed"] = -1.0
    with pytest.raises(ParameterError, match=r"park_speed"):
        parse_scenario(raw)


def test_a_ship_at_one_time_is_where_the_array_path_puts_it_to_the_bit():
    # TargetShip.state takes a Python-float path for one time (a ROS sim's single world); it must
    # give the array path's (np.interp's) values exactly, at and between waypoints, before and after
    rng = np.random.default_rng(3)
    for ship in load_scenario("six_dynamic").target_ships:
        times = np.concatenate([rng.uniform(ship.times[0] - 20, ship.times[-1] + 20, 3000), ship.times,
                                np.nextafter(ship.times, np.inf), np.nextafter(ship.times, -np.inf)])
        for t in times:
            one = ship.state(np.array([t]))
            many = ship.state(np.array([t, 0.0]))
            for a, b in zip(one, many):
                assert a.shape[1:] == b.shape[1:] and a.shape[0] == 1
                assert np.array_equal(a[0], b[0]), (ship.name, t)


def test_crossing_time_factor_sets_when_each_obstacle_crosses_the_line():
    """With the factor fixed at 1, every obstacle is on the line exactly when a vessel at
    nominal_speed from the start gets to the same distance along it: (p0 + v t).u = U t at a
    t with the crossing inside [0.2, 0.85] of the line and within the lateral spread. The
    shipped range (0.8, 1.2) gives the draws of a scenario without the key."""
    from dataclasses import replace

    from usv_formation.core.scenario import sample_random_episodes

    arena = load_scenario("random_arena").random
    assert arena.crossing_time_factor == (0.8, 1.2)
    exact = sample_random_episodes(replace(arena, crossing_time_factor=(1.0, 1.0), spawn_clear_radius=0.0),
                                   np.random.default_rng(5), 50)
    U, D = arena.nominal_speed, arena.start_goal_distance
    u = exact["goal"] / np.linalg.norm(exact["goal"], axis=-1, keepdims=True)
    n = np.stack([-u[:, 1], u[:, 0]], axis=-1)
    p0, v = exact["moving_circles"][..., :2], exact["moving_circles"][..., 3:5]
    pu, vu = np.einsum("ekc,ec->ek", p0, u), np.einsum("ekc,ec->ek", v, u)
    t = pu / (U - vu)  # (p0 + v t).u = U t; obstacles are slower than U, so U - v.u > 0
    cross = p0 + v * t[..., None]
    np.testing.assert_allclose(np.einsum("ekc,ec->ek", cross, u), U * t, atol=1e-9)
    assert np.all((U * t >= 0.2 * D - 1e-9) & (U * t <= 0.85 * D + 1e-9))
    assert np.all(np.abs(np.einsum("ekc,ec->ek", cross, n)) <= arena.lateral_spread + 1e-9)
    # the shipped range: on some obstacles the same equation puts the crossing off the line's window
    shipped = sample_random_episodes(replace(arena, spawn_clear_radius=0.0), np.random.default_rng(5), 50)
    p0s, vs = shipped["moving_circles"][..., :2], shipped["moving_circles"][..., 3:5]
    ts = np.einsum("ekc,ec->ek", p0s, u) / (U - np.einsum("ekc,ec->ek", vs, u))
    lateral = np.abs(np.einsum("ekc,ec->ek", p0s + vs * ts[..., None], n))
    assert not np.all((U * ts >= 0.2 * D - 1e-9) & (U * ts <= 0.85 * D + 1e-9) & (lateral <= arena.lateral_spread + 1e-9))
    # the key in the file (or an override) parses and is checked
    assert load_scenario("random_arena", {"crossing_time_factor": [0.0, 2.0]}).random.crossing_time_factor == (0.0, 2.0)
    with pytest.raises(ParameterError, match="crossing_time_factor"):
        load_scenario("random_arena", {"crossing_time_factor": [1.5, 1.0]})
