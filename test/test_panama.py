"""The Panama Canal scenario (paper 4.4, Fig. 13, Tables 3-4): route following, the scenario
file against Table 3, the Table 4 encounter figures against hand-worked values, and the run
itself: in-process with the shipped models, and over ROS 2 with the report recomputed from
the bag alone."""

from __future__ import annotations

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usv_formation.analysis.encounters import (KNOTS_PER_MPS, encounter_table, formation_excursions,
                                               relative_bearing_deg, ship_label, underway_mask)
from usv_formation.core.params import ParameterError
from usv_formation.core.route import RouteTracker, scenario_route
from usv_formation.core.scenario import load_scenario

DOMAIN = module_domain(43)
ROOT = Path(__file__).resolve().parents[1]
KN = 1852.0 / 3600.0

# Table 3: length, beam, speed (kn), initial course (deg true)
TABLE3 = {"ts_01": (15.4, 5.08, 5.61, 298.1), "ts_02": (26.4, 13.0, 6.26, 83.5), "ts_03": (27.1, 14.0, 7.39, 276.7),
          "ts_04": (300.4, 48.3, 4.63, 317.2), "ts_05": (28.8, 14.6, 1.31, 318.4)}


# ------------------------------------------------------------------------------------ route

def test_route_target_is_lookahead_along_the_path_hand_worked():
    r = RouteTracker([[0, 0], [100, 0], [100, 100]], n_envs=2, lookahead=50.0)
    tgt = r.target(np.array([[10.0, 5.0], [90.0, -3.0]]))
    # env 0 stands at arc 10 -> target at arc 60 on the first leg; env 1 at arc 90 -> arc 140: (100, 40)
    np.testing.assert_allclose(tgt, [[60.0, 0.0], [100.0, 40.0]], atol=1e-9)


def test_route_progress_never_goes_back_and_ends_at_the_goal():
    r = RouteTracker([[0, 0], [100, 0], [100, 100]], n_envs=1, lookahead=50.0)
    r.target(np.array([[80.0, 0.0]]))
    np.testing.assert_allclose(r.target(np.array([[0.0, 0.0]])), [[100.0, 30.0]])  # back at the start: still arc 130
    np.testing.assert_allclose(r.target(np.array([[100.0, 90.0]])), [[100.0, 100.0]])  # past the end: the goal
    r.reset()
    np.testing.assert_allclose(r.target(np.array([[0.0, 0.0]])), [[50.0, 0.0]])


def test_route_does_not_jump_to_a_later_leg_that_passes_close_by():
    # a hairpin: the return leg passes 10 m from the start; a leader at the start is on leg 1
    r = RouteTracker([[0, 0], [400, 0], [400, 10], [0, 10]], n_envs=1, lookahead=50.0)
    np.testing.assert_allclose(r.target(np.array([[0.0, 6.0]])), [[50.0, 0.0]])


def test_route_refuses_bad_input():
    with pytest.raises(ParameterError, match="at least 2"):
        RouteTracker([[0, 0]])
    with pytest.raises(ParameterError, match="repeated"):
        RouteTracker([[0, 0], [0, 0], [1, 1]])
    with pytest.raises(ParameterError, match="lookahead"):
        RouteTracker([[0, 0], [1, 1]], lookahead=0.0)


def test_scenario_route_only_for_waypoint_paths():
    assert scenario_route(load_scenario("triangle_static")) is None  # goal only: straight for it
    assert scenario_route(load_scenario("random_arena")) is None
    sc = load_scenario("panama")
    route = scenario_route(sc)
    np.testing.assert_allclose(route[0], sc.leader_start[:2])
    np.testing.assert_allclose(route[-1], sc.leader_goal)


# ------------------------------------------------------------------------------ the scenario

def test_panama_ships_are_table_3():
    sc = load_scenario("panama")
    assert [s.name for s in sc.target_ships] == list(TABLE3)
    windows = {"ts_01": (0, 480), "ts_02": (0, 440), "ts_03": (0, 480), "ts_04": (780, 1200), "ts_05": (780, 1200)}
    for s in sc.target_ships:
        length, beam, knots, course = TABLE3[s.name]
        assert (s.length, s.beam) == (length, beam)
        d = s.xy[1] - s.xy[0]
        speed = math.hypot(*d) / (s.times[1] - s.times[0])
        assert speed == pytest.approx(knots * KN, rel=2e-3)
        # ENU heading back to a course, clockwise from north
        assert (90.0 - math.degrees(math.atan2(d[1], d[0]))) % 360.0 == pytest.approx(course, abs=0.1)
        assert tuple(s.times) == windows[s.name]
    assert sc.geo_origin == pytest.approx((8.9287, -79.5419))
    assert sc.start_clock == "2024-03-02T19:16:00"
    assert sc.n_followers == 3 and sc.layout == "triangle"


def test_panama_narrows_are_narrower_than_the_formation_with_its_margins():
    sc = load_scenario("panama")
    port, stbd = sc.coastlines
    # the narrowest gap between the two shores (vertex to vertex: the narrows are parallel straight reaches)
    gap = min(np.hypot(*(p - q)) for p in port for q in stbd)
    assert gap == pytest.approx(45.0, abs=0.5)
    # the rear followers' places are 2 d sin(60 deg) = 34.6 m apart: 5 m from each shore
    assert (gap - 2 * sc.spacing * math.sin(math.radians(60))) / 2 < 6.0


def test_geo_origin_is_validated(tmp_path):
    src = (ROOT / "params/scenarios/panama.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(src.replace("geo_origin: [8.9287, -79.5419]", "geo_origin: [98.9, -79.5]"))
    with pytest.raises(ParameterError, match="geo_origin"):
        load_scenario(bad)


# ------------------------------------------------------------------------------- Table 4

def test_relative_bearing_hand_worked():
    # heading east (yaw 0): north of us is to port (270), south to starboard (90), east dead ahead
    assert relative_bearing_deg([0, 0], 0.0, [0, 10]) == pytest.approx(270.0)
    assert relative_bearing_deg([0, 0], 0.0, [0, -10]) == pytest.approx(90.0)
    assert relative_bearing_deg([0, 0], 0.0, [10, 0]) == pytest.approx(0.0)
    # heading north (yaw 90 deg): east is on the starboard beam
    assert relative_bearing_deg([0, 0], math.pi / 2, [10, 0]) == pytest.approx(90.0)
    assert ship_label("ts_04") == "TS-04" and ship_label("tanker") == "tanker"


def test_encounter_table_hand_worked():
    # leader far away ahead; one follower sails east along y = 0 at 2 m/s for 100 s;
    # a ship (20 x 6 m, heading east) lies still at (50, 30): closest at x = 50, 30 m, abeam to port
    t = np.arange(0.0, 100.5, 0.5)
    T = len(t)
    eta = np.zeros((T, 2, 3))
    nu = np.zeros((T, 2, 3))
    eta[:, 0, 0] = 1000.0
    eta[:, 1, 0] = 2.0 * t - 50.0
    nu[:, 1, 0] = 2.0
    nu[:20, 1, 0] = np.linspace(0.0, 2.0, 20)  # start from rest: not "under way" yet
    ships = np.tile([50.0, 30.0, 0.0, 10.0, 3.0], (T, 1, 1))
    tab = encounter_table(t, eta, nu, ships, ["ts_01"], leader_goal=[5000.0, 0.0], cruise_speed=2.0, goal_radius=10.0)
    row = tab["followers"][0]
    e = row["encounters"][0]
    assert e["ship"] == "TS-01"
    assert e["min_distance_m"] == pytest.approx(30.0)
    assert e["min_distance_nmi"] == pytest.approx(30.0 / 1852.0)
    assert e["time_s"] == pytest.approx(50.0)
    assert e["encounter_angle_deg"] == pytest.approx(270.0)
    assert e["min_hull_clearance_m"] == pytest.approx(27.0)  # 30 m less the half beam
    assert row["max_speed_kn"] == pytest.approx(2.0 * KNOTS_PER_MPS)
    # under way from the first speed >= 90 % of cruise (1.8 m/s): the ramp's 18 * 2/19 m/s
    assert row["min_speed_kn"] == pytest.approx(36.0 / 19.0 * KNOTS_PER_MPS)


def test_underway_ends_when_the_leader_arrives():
    t = np.arange(6.0)
    speed = np.array([0.0, 4.0, 4.0, 4.0, 1.0, 0.0])
    goal_distance = np.array([50.0, 40.0, 30.0, 5.0, 5.0, 5.0])
    assert underway_mask(t, speed, goal_distance, 4.0, 10.0).tolist() == [False, True, True, False, False, False]


def test_formation_excursions():
    t = np.arange(8.0)
    err = np.array([[3, 0], [1, 0], [1, 0], [1, 2.5], [1, 2.6], [0, 1], [0, 1], [0, 3]], dtype=float)
    ex = formation_excursions(t, err, 2.0)
    assert ex["excursions"] == [
        {"start_s": 0.0, "end_s": 1.0, "max_error_m": 3.0, "followers": [1]},
        {"start_s": 3.0, "end_s": 5.0, "max_error_m": 2.6, "followers": [2]},
        {"start_s": 7.0, "end_s": None, "max_error_m": 3.0, "followers": [2]},
    ]
    assert ex["within_tolerance_at_end"] is False


# --------------------------------------------------------------------------- the runs

def _engine_panama(disturbance=None):
    """The Panama run in-process: the shipped G-PPO leader and 3-follower MHA-MAPPO model."""
    import torch

    from usv_formation.analysis.rollout import Trajectory
    from usv_formation.core.tasks import FormationTask
    from usv_formation.policies import LeaderContext
    from usv_formation.policies.checkpoints import FollowerActorNet, shipped_follower_model, shipped_model
    from usv_formation.policies.engine import EngineLeader
    from usv_formation.policies.leaders import GPPOPolicy

    torch.set_num_threads(1)
    task = FormationTask("panama", 1, seed=0, auto_reset=False, disturbance=disturbance)
    w = task.world
    task.leader = EngineLeader(GPPOPolicy(LeaderContext.from_world(w), 1, model=shipped_model("gppo_leader.pt")), w)
    obs = task.reset(seeds=np.array([0]))
    act = FollowerActorNet(shipped_follower_model(3), 1, 3)
    traj = Trajectory(w.scenario)

    def record():
        o = w.obs
        traj.t.append(float(w.t[0]))
        traj.eta.append(w.vessels.eta[0].copy())
        traj.nu.append(w.vessels.nu[0].copy())
        traj.rudder.append(w.vessels.rudder[0].copy())
        traj.speed_cmd.append(np.zeros(w.n_vessels))
        traj.expected.append(o["expected"][0].copy())
        traj.follower_error.append(o["follower_error"][0].copy())
        traj.clearance.append(np.concatenate([o["leader_clearance"][:1], o["follower_clearance"][0]]))
        traj.circles.append(w.circles[0].copy())
        traj.ships.append(w.boxes[0, : w.n_ships].copy())

    record()
    while True:
        obs, _, term, trunc, info = task.step(act(task, obs))
        record()
        if term[0] or trunc[0]:
            traj.outcome = "success" if info["success"][0] else ("collision" if info["collision"][0] else "timeout")
            return traj


@pytest.fixture(scope="module")
def engine_run():
    return _engine_panama()


def test_panama_in_process_reaches_the_goal_without_collision_and_reforms(engine_run):
    from usv_formation.analysis.rollout import summarize

    s = summarize(engine_run)
    assert s["outcome"] == "success", s
    a = engine_run.arrays()
    ex = formation_excursions(a["t"], a["follower_error"], 2.0)
    assert ex["within_tolerance_at_end"]
    # the followers leave their places in the narrows (after the first minutes in formation):
    # the longest excursion, the rear two squeezed inwards for the ~150 s the leader is in them ...
    late = [e for e in ex["excursions"] if e["start_s"] > 60.0]
    assert late, ex
    narrows = max(late, key=lambda e: (e["end_s"] or a["t"][-1]) - e["start_s"])
    assert narrows["end_s"] is not None and narrows["end_s"] - narrows["start_s"] > 100.0, ex
    # ... and re-form after them, well before arrival. (Shorter excursions may follow: with the
    # leader shipped on 2026-12-18 follower 1 lags 2.1 m for 30 s in the last, gentle turn;
    # docs/panama.md.)
    assert narrows["end_s"] < a["t"][-1] - 60.0, ex


def test_panama_over_ros_records_a_bag_whose_report_matches_the_in_process_run(engine_run, ros_env, tmp_path,
                                                                               monkeypatch):
    """The README's main job: `usv-formation panama` (sim_node, leader_node, 3 follower_nodes over DDS),
    then `usv-formation report BAG` recomputes the same report from the bag alone."""
    from usv_formation.cli import main
    from usv_formation.analysis.report import report_from_trajectory
    from usv_formation.ros.bag_reader import read_bag, read_bag_mcap

    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR"):
        monkeypatch.setenv(k, ros_env[k])
    out = tmp_path / "panama"
    assert main(["panama", "--out", str(out), "--timeout", "600", "--require-success"]) == 0
    rep = json.loads((out / "report" / "report.json").read_text())
    assert rep["outcome"] == "success" and rep["formation_tolerance"]["within_tolerance_at_end"]
    for name in ("table4.md", "table4.csv", "snapshots.png", "panama.png"):
        assert (out / "report" / name).stat().st_size > 500, name
    rows = (out / "report" / "table4.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 5  # a row per follower and ship
    # the bag opens with both readers (rosbags, mcap) alike
    a, b = read_bag(out / "bag"), read_bag_mcap(out / "bag")
    for topic in ("/leader/odom", "/follower_3/odom", "/world/markers", "/sim/status"):
        assert len(a[topic]) > 100 and len(a[topic]) == len(b[topic]), topic

    # recomputed from the bag alone, into another folder
    again = tmp_path / "again"
    assert main(["report", str(out / "bag"), "--out", str(again)]) == 0
    assert json.loads((again / "report.json").read_text())["table4"] == rep["table4"]

    # and it is the in-process run's: the same policies on the same engine
    ref = report_from_trajectory(engine_run, tmp_path / "engine")
    assert rep["time_s"] == pytest.approx(ref["time_s"], abs=1.0)
    for ours, theirs in zip(rep["table4"]["followers"], ref["table4"]["followers"]):
        for e, f in zip(ours["encounters"], theirs["encounters"]):
            assert e["ship"] == f["ship"]
            assert e["min_distance_m"] == pytest.approx(f["min_distance_m"], abs=2.0)


def test_report_refuses_a_missing_bag(tmp_path, capsys):
    from usv_formation.cli import main

    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def _inverse_enu(x, y, origin):
    """Latitude and longitude of ENU (x, y) by Newton steps on the importer's own projection."""
    from usv_formation.ais import project_enu

    lat, lon = origin
    for _ in range(6):
        e, n = project_enu(lat, lon, *origin)[:2]
        lat += (y - n) / 110_600.0
        lon += (x - e) / (111_320.0 * math.cos(math.radians(origin[0])))
    return lat, lon


def test_ais_import_into_the_panama_template_rebuilds_its_ships(tmp_path):
    """A user's AIS CSV of the five ships (here written from the shipped tracks) imported with
    `--template panama` gives the same tracks: the scenario can be built from real data."""
    from datetime import datetime, timedelta, timezone

    from usv_formation.cli import main

    sc = load_scenario("panama")
    t0 = datetime(2024, 3, 3, 0, 16, tzinfo=timezone.utc)  # 19:16 in Panama (UTC-5)
    lines = ["MMSI,BaseDateTime,LAT,LON,SOG,COG,Heading,VesselName,IMO,CallSign,VesselType,Status,Length,Width,Draft,Cargo,TransceiverClass"]
    for k, ship in enumerate(sc.target_ships):
        _, _, knots, course = TABLE3[ship.name]
        for t in np.arange(ship.times[0], ship.times[-1] + 1e-9, 10.0):
            (x, y), _, _ = ship.state(np.array(t))
            lat, lon = _inverse_enu(float(x), float(y), sc.geo_origin)
            stamp = (t0 + timedelta(seconds=float(t))).strftime("%Y-%m-%dT%H:%M:%S")
            lines.append(f"{372000001 + k},{stamp},{lat:.7f},{lon:.7f},{knots},{course},{course:.0f},TS{k + 1},,,52,0,"
                         f"{ship.length},{ship.beam},,,A")
    src = tmp_path / "panama_ais.csv"
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "panama_from_ais.yaml"
    assert main(["ais-import", str(src), "--out", str(out), "--template", "panama", "--start", "2024-03-03T00:16:00",
                 "--resample", "10"]) == 0
    got = load_scenario(out)
    assert len(got.target_ships) == 5 and got.coastlines and got.n_followers == 3
    for ship, ref in zip(sorted(got.target_ships, key=lambda s: s.times[0] + s.length), 
                         sorted(sc.target_ships, key=lambda s: s.times[0] + s.length)):
        assert (ship.length, ship.beam) == (ref.length, ref.beam)
        t = np.linspace(ref.times[0], ref.times[-1], 7)
        np.testing.assert_allclose(ship.state(t)[0], ref.state(t)[0], atol=0.5)


def test_cli_policy_choices_are_the_nodes_registries():
    """`ros-run` / `panama` refuse a policy name before starting any process; the names they
    accept are exactly those the nodes know."""
    from usv_formation.cli import ROS_FOLLOWER_POLICIES, ROS_LEADER_POLICIES
    from usv_formation.ros.follower_node import FOLLOWER_POLICIES
    from usv_formation.ros.leader_node import LEADER_POLICIES

    assert sorted(ROS_LEADER_POLICIES) == sorted(LEADER_POLICIES.names())
    assert sorted(ROS_FOLLOWER_POLICIES) == sorted(FOLLOWER_POLICIES.names())
