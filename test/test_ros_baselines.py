"""The classical baselines on ROS: ``leader_node`` policies ``apf`` / ``dwa`` and ``follower_node``
policy ``fapf`` compute, from a node's own observation, exactly what the engine computes.

In-process (no DDS): along engine rollouts with obstacles in lidar range, the node policy fed
with the vessel's state and scan gives the engine controller's command. Over DDS: the node
processes (``processes`` fixture, domain 72, LOCALHOST discovery) answer a probe's messages
with the core law's command for those messages.
"""

from __future__ import annotations

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import JointState, LaserScan  # noqa: E402

from conftest import first_answer, wait_for  # noqa: E402
from usv_formation.core.guidance import LOSLeader, SteeringParams  # noqa: E402
from usv_formation.core.senses import FollowerSenses  # noqa: E402
from usv_formation.policies.engine import engine_followers  # noqa: E402
from usv_formation.policies.fapf import FAPFParams  # noqa: E402
from usv_formation.core.params import ParameterError  # noqa: E402
from usv_formation.core.scenario import parse_scenario  # noqa: E402
from usv_formation.core.senses import leader_senses  # noqa: E402
from usv_formation.core.tasks import LeaderTask  # noqa: E402
from usv_formation.core.vessel import VesselParams  # noqa: E402
from usv_formation.core.world import FormationParams, World  # noqa: E402
from usv_formation.ros import convert  # noqa: E402
from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext  # noqa: E402
from usv_formation.ros.follower_node import make_follower_policy  # noqa: E402
from usv_formation.ros.senses import follower_senses_from_msgs  # noqa: E402


def fapf_from_senses(eta, nu, ranges, range_max, leader_eta, leader_nu, offset_d, offset_theta, fp, params):
    """F-APF (policies.fapf.FAPFPolicy, as follower_node builds it) on one follower's senses, as a dict."""
    ctx = FollowerContext(np.array([offset_d]), np.array([offset_theta]), 20.0, fp, VesselParams.from_file(), 0.5)
    pol = make_follower_policy("fapf", ctx, params=params)
    s = FollowerSenses(np.zeros(1), np.asarray(eta, dtype=float)[None, None], np.asarray(nu, dtype=float)[None, None],
                       np.full((1, 1), np.nan), np.asarray(ranges, dtype=float)[None, None],
                       np.asarray(leader_eta, dtype=float)[None], np.asarray(leader_nu, dtype=float)[None], range_max)
    cmd = pol.act(s)[0, 0]
    return {"rudder": float(cmd[0]), "speed": float(cmd[1]), "expected": pol.last["expected"][0, 0],
            "velocity": pol.last["velocity"][0, 0]}
from usv_formation.policies import LEADER_POLICIES, LeaderContext  # noqa: E402
from usv_formation.policies.apf import APFPolicy  # noqa: E402
from usv_formation.policies.dwa import DWAParams, DWAPolicy, dwa_command  # noqa: E402
from usv_formation.policies.engine import EngineLeader  # noqa: E402
from usv_formation.ros.leader_node import make_leader_policy  # noqa: E402
from usv_formation.ros.node_common import CMD_QOS, LATCHED_QOS, OBS_QOS  # noqa: E402
from usv_formation.ros.senses import leader_senses_from_msgs  # noqa: E402

DOMAIN = module_domain(72)
PROCESS_ENV = {"NUMBA_NUM_THREADS": "1"}
BEAMS = np.arange(convert.N_BEAMS) * convert.ANGLE_INCREMENT  # the node's angles, from the LaserScan layout
FP = FormationParams.from_file()
STEER = SteeringParams.from_params(FP, VesselParams.from_file())
LEADER_CTX = LeaderContext(FP, VesselParams.from_file(), 0.5)  # a leader_node's context without a scenario

# an obstacle course: static discs on and beside the way, so that the lidar sees them for most steps
COURSE = {"name": "baseline_course", "kind": "scripted", "duration": 90.0,
          "leader": {"start": [0.0, 0.0, 0.0], "goal": [220.0, 20.0], "cruise_speed": 4.0, "goal_radius": 8.0},
          "formation": {"layout": "triangle", "n_followers": 3, "spacing": 20.0},
          "obstacles": {"circles": [60.0, 3.0, 6.0, 110.0, -15.0, 5.0, 150.0, 25.0, 7.0, 35.0, 30.0, 4.0]}}


def test_registries_hold_the_baselines():
    assert {"apf", "dwa", "los", "gppo"} <= set(LEADER_POLICIES.names())
    assert {"fapf", "forca"} <= set(FOLLOWER_POLICIES.names())


@pytest.mark.parametrize("name, engine_cls", [("apf", APFPolicy), ("dwa", DWAPolicy)])
def test_leader_node_policy_equals_the_engine(name, engine_cls):
    task = LeaderTask(parse_scenario(COURSE), 1, auto_reset=False)
    w = task.world
    eng = EngineLeader(engine_cls(LeaderContext.from_world(w)), w)
    pol = make_leader_policy(name, LeaderContext.from_world(w), cruise_speed=w.scenario.cruise_speed,
                             goal_radius=w.scenario.goal_radius)
    seen = 0
    for _ in range(180):
        obs = leader_senses(w)  # (from messages: test_policy_parity.py)
        seen += bool((obs.ranges < 60.0).any())
        got = tuple(pol.act(obs)[0])
        a = eng(w)
        assert got == (a[0, 0], a[0, 1])
        o, r, term, trunc, info = task.step(a)
        if term[0] or trunc[0]:
            break
    assert seen > 30  # obstacles were in range for a good part of it


def test_fapf_node_policy_equals_the_engine():
    w = World(parse_scenario(COURSE), 1)
    lead, fol = LOSLeader(w), engine_followers("fapf", w)
    sc = w.scenario
    ctx = FollowerContext.from_world(w)
    pols = [make_follower_policy("fapf", ctx.only((sc.offsets_d[i], sc.offsets_theta[i]))) for i in range(3)]
    seen = 0
    for _ in range(150):
        a, ld = fol(w), lead(w)
        eta, nu = w.vessels.eta[0], w.vessels.nu[0]
        for i, pol in enumerate(pols):
            # follower i's senses (the node builds the same from its messages: test_follower_parity.py)
            ranges = w.obs["follower_scan"][0, i].astype(np.float32).astype(float)
            obs = FollowerSenses(w.t[:1].copy(), eta[None, i + 1:i + 2].copy(), nu[None, i + 1:i + 2].copy(),
                                 np.full((1, 1), np.nan), ranges[None, None], eta[None, 0].copy(), nu[None, 0].copy())
            seen += bool((obs.ranges < pol.params.influence_distance).any())
            rudder, speed = pol.act(obs)[0, 0]
            np.testing.assert_allclose(pol.last["expected"][0, 0], w.obs["expected"][0, i], atol=1e-12)
            # the beam angles differ from the engine's by at most an ulp (k * (2 pi / 24) vs 2 pi k / 24)
            np.testing.assert_allclose([rudder, speed], a[0, i], atol=1e-9)
        # (a collision does not end the world's run: the comparison goes on through it)
        w.step(np.r_[ld[0, 0], a[0, :, 0]][None], np.r_[ld[0, 1], a[0, :, 1]][None])
    assert seen > 60  # the repulsion was at work (neighbours, obstacles)


def test_baseline_policies_refuse_a_bad_parameter_file(tmp_path):
    bad = tmp_path / "b.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    apf: {attraction_gain: -1.0}\n")
    with pytest.raises(ParameterError, match=r"baseline_params.*missing parameter 'apf.repulsion_gain'"):
        make_leader_policy("apf", LEADER_CTX, baseline_params=str(bad))
    with pytest.raises(ParameterError, match=r"baseline_params.*missing parameter section 'dwa'"):
        make_leader_policy("dwa", LEADER_CTX, baseline_params=str(bad))
    with pytest.raises(ParameterError, match=r"control_period"):
        make_leader_policy("dwa", LeaderContext(FP, VesselParams.from_file(), 0.0))


# ----------------------------------------------------------------------- nodes over DDS

def _wire(msg):
    """The message as a subscriber gets it (serialised and back: float32 fields rounded)."""
    return deserialize_message(serialize_message(msg), type(msg))


def _cmd_for(box, t):
    for m in list(box):
        if convert.ns_from_stamp(m.header.stamp) == convert.ns_from_stamp(convert.stamp_from_seconds(t)):
            return m
    return None


def _wait_matched(node, pubs, cmd_topic, proc, processes, name, timeout=25.0):
    def ok():
        assert proc.poll() is None, f"{name} exited early:\n{processes.log(name)}"
        return all(p.get_subscription_count() > 0 for p in pubs) and node.count_publishers(cmd_topic) > 0

    wait_for(ok, timeout, what=f"{name} to discover the probe")


def test_dwa_leader_node_answers_with_the_core_command(processes, probe):
    proc = processes.start("leader", "usv_formation.ros.leader_node", "--ros-args", "-p", "policy:=dwa",
                           "-p", "cruise_speed:=4.0", "-p", "goal_radius:=10.0", "-p", "control_period:=0.5")
    p_odom = probe.create_publisher(Odometry, "leader/odom", OBS_QOS)
    p_scan = probe.create_publisher(LaserScan, "leader/scan", OBS_QOS)
    p_goal = probe.create_publisher(PoseStamped, "leader/goal", LATCHED_QOS)
    box = []
    probe.create_subscription(JointState, "leader/cmd", box.append, CMD_QOS)
    _wait_matched(probe, [p_odom, p_scan, p_goal], "/leader/cmd", proc, processes, "leader")
    eta, nu, goal = [0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [200.0, 0.0]
    ranges = np.full(24, 60.0)
    ranges[[0, 1, 23]] = [15.0, 15.5, 15.5]  # a wall 15 m ahead
    st = convert.stamp_from_seconds(2.0)
    # (no scenario: the node holds the observation until it has a goal, whichever comes first)
    p_goal.publish(convert.goal_msg(st, goal))
    scan = convert.scan_msg(st, "leader", ranges)

    def observe():
        p_odom.publish(convert.odom_msg(st, "leader", eta, nu))
        p_scan.publish(scan)

    cmd = first_answer(observe, lambda: _cmd_for(box, 2.0), what="leader/cmd stamped 2.0 s")
    rudder, speed = convert.parse_cmd(cmd)
    o = leader_senses_from_msgs(_wire(convert.odom_msg(st, "leader", eta, nu)), _wire(scan), goal, None)
    ref_r, ref_s, plan = dwa_command(o.eta, o.nu, o.ranges, o.goal, 4.0, 10.0, DWAParams.from_file(), STEER, 0.5,
                                     o.range_max)
    assert plan["yaw_rate"][0] != 0.0  # not the straight arc into the wall
    assert (rudder, speed) == (pytest.approx(float(ref_r[0]), abs=1e-12), pytest.approx(float(ref_s[0]), abs=1e-12))


def test_fapf_follower_node_answers_with_the_core_command(processes, probe):
    proc = processes.start("follower", "usv_formation.ros.follower_node", "--ros-args", "-p", "follower_id:=2",
                           "-p", "policy:=fapf", "-p", "offset_distance:=20.0", "-p", "offset_angle_deg:=90.0")
    p_odom = probe.create_publisher(Odometry, "follower_2/odom", OBS_QOS)
    p_scan = probe.create_publisher(LaserScan, "follower_2/scan", OBS_QOS)
    p_lead = probe.create_publisher(Odometry, "leader/odom", OBS_QOS)
    box = []
    probe.create_subscription(JointState, "follower_2/cmd", box.append, CMD_QOS)
    _wait_matched(probe, [p_odom, p_scan, p_lead], "/follower_2/cmd", proc, processes, "follower")
    lead_eta, lead_nu = [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]  # heading east: expected point (0, 20)
    eta, nu = [-10.0, -5.0, 0.0], [1.0, 0.0, 0.0]
    ranges = np.full(24, 60.0)
    ranges[6] = 4.0  # something close abeam to port
    st = convert.stamp_from_seconds(3.0)
    scan = convert.scan_msg(st, "follower_2", ranges)

    def observe():
        p_lead.publish(convert.odom_msg(st, "leader", lead_eta, lead_nu))
        p_odom.publish(convert.odom_msg(st, "follower_2", eta, nu))
        p_scan.publish(scan)

    cmd = first_answer(observe, lambda: _cmd_for(box, 3.0), what="follower_2/cmd stamped 3.0 s")
    rudder, speed = convert.parse_cmd(cmd)
    # what the node reads from these messages, after the wire (a LaserScan's angles and ranges are float32)
    o = follower_senses_from_msgs(_wire(convert.odom_msg(st, "follower_2", eta, nu)), _wire(scan),
                                  _wire(convert.odom_msg(st, "leader", lead_eta, lead_nu)), None)
    o_eta, o_nu, o_ranges, o_leta, o_lnu = o.eta[0, 0], o.nu[0, 0], o.ranges[0, 0], o.leader_eta[0], o.leader_nu[0]
    ref = fapf_from_senses(o_eta, o_nu, o_ranges, o.range_max, o_leta, o_lnu, 20.0, math.pi / 2, FP,
                           FAPFParams.from_file())
    assert ref["expected"] == pytest.approx([0.0, 20.0])
    assert (rudder, speed) == (pytest.approx(ref["rudder"], abs=1e-12), pytest.approx(ref["speed"], abs=1e-12))
    free = fapf_from_senses(o_eta, o_nu, np.full(24, 60.0), 60.0, o_leta, o_lnu, 20.0, math.pi / 2, FP,
                            FAPFParams.from_file())
    assert ref["velocity"][1] < free["velocity"][1]  # pushed away from the return to port
