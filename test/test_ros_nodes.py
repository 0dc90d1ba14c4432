"""ROS 2 policy nodes, bag reading and bag replay.

The nodes run as separate processes (``processes`` fixture) and talk to a probe node in this
process over DDS, on a domain of this module's own (61..80) with discovery limited to this
host. Every process is ended at teardown, also on failure.
"""

from __future__ import annotations

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from sensor_msgs.msg import JointState, LaserScan  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from conftest import first_answer, wait_for  # noqa: E402
from usv_formation.core.guidance import LOSLeader, SteeringParams  # noqa: E402
from usv_formation.core.senses import FollowerSenses  # noqa: E402
from usv_formation.core.params import ParameterError  # noqa: E402
from usv_formation.analysis.rollout import summarize  # noqa: E402
from usv_formation.core.scenario import load_scenario, parse_scenario  # noqa: E402
from usv_formation.core.tasks import LeaderTask  # noqa: E402
from usv_formation.core.vessel import VesselParams  # noqa: E402
from usv_formation.core.world import FormationParams, World  # noqa: E402
from usv_formation.ros import convert  # noqa: E402
from usv_formation.ros.bag_reader import (  # noqa: E402
    message_to_dict, read_bag, read_bag_mcap, trajectory_from_bag)
from usv_formation.ros.follower_node import follower_offset  # noqa: E402
from usv_formation.policies import FollowerContext  # noqa: E402
from usv_formation.policies.engine import EngineFollowers  # noqa: E402
from usv_formation.policies.forca import FORCAPolicy  # noqa: E402
from usv_formation.core.senses import leader_senses  # noqa: E402
from usv_formation.policies import LeaderContext  # noqa: E402
from usv_formation.ros.leader_node import make_leader_policy  # noqa: E402
from usv_formation.ros.node_common import (  # noqa: E402
    CMD_QOS, LATCHED_QOS, OBS_QOS, EpisodeAnnouncements, EpisodeTracker, ObservationMatcher)

DOMAIN = module_domain(61 + os.getpid() % 20)  # this module's own range (61..80)
BEAMS = np.arange(convert.N_BEAMS) * convert.ANGLE_INCREMENT
STEER = SteeringParams.from_params(FormationParams.from_file(), VesselParams.from_file())


def FORCAFollowers(world):  # noqa: N802 - the engine's F-ORCA: the policy layer's class on the world's senses
    return EngineFollowers(FORCAPolicy(FollowerContext.from_world(world)), world)


def forca_from_senses(eta, nu, ranges, beam_angles, range_max, leader_eta, leader_nu, offset_d, offset_theta, fp,
                      steering, control_period, scan_point_radius=0.5, stop_speed=0.15, deadlock_bias_deg=0.0):
    """F-ORCA (policies.forca.FORCAPolicy, as follower_node runs it) for one vessel's senses, as a dict."""
    assert np.allclose(beam_angles, BEAMS)  # the contract's beam layout
    ctx = FollowerContext(np.array([offset_d]), np.array([offset_theta]), 20.0, fp, VesselParams.from_file(),
                          control_period, scan_point_radius)
    pol = FORCAPolicy(ctx, stop_speed=stop_speed, deadlock_bias_deg=deadlock_bias_deg)
    s = FollowerSenses(np.zeros(1), np.asarray(eta, dtype=float)[None, None], np.asarray(nu, dtype=float)[None, None],
                       np.zeros((1, 1)), np.asarray(ranges, dtype=float)[None, None],
                       np.asarray(leader_eta, dtype=float)[None], np.asarray(leader_nu, dtype=float)[None], range_max)
    cmd = pol.act(s)[0, 0]
    r = pol.last
    return {"rudder": float(cmd[0]), "speed": float(cmd[1]), "v_new": r.v_new[0, 0], "v_pref": r.v_pref[0, 0],
            "expected": r.expected[0, 0], "feasible": bool(r.feasible[0, 0]), "n_neighbors": int(r.n_neighbors[0, 0]),
            "biased": bool(r.biased[0, 0])}


class Inbox(list):
    """(arrival monotonic time, message) of one subscription of the probe; ``infos`` holds the
    DDS message info of each (the publisher's ``source_timestamp`` and
    ``publication_sequence_number``).

    Keep-all history whatever ``qos`` says: a keep-last reader drops its oldest unread sample
    when more than ``depth`` arrive while the probe's executor thread is held up (a loaded
    machine), so only keep-all makes "reliable, once matched" mean "every sample, in order".
    """

    def __init__(self, node, msg_type, topic, qos, raw):
        super().__init__()
        self.node = node
        self.infos: list[dict] = []
        keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=qos.reliability, durability=qos.durability)
        self.sub = node.create_subscription(msg_type, topic, self._on_msg, keep_all, raw=raw)

    def _on_msg(self, msg, info):
        self.infos.append(info)  # before the message: len(self) never runs ahead of the infos
        self.append((time.monotonic(), msg))

    def close(self):
        self.node.destroy_subscription(self.sub)


def _inbox(node, msg_type, topic, qos=CMD_QOS, raw=False) -> Inbox:
    return Inbox(node, msg_type, topic, qos, raw)


def _acked(*pubs, timeout=10.0):
    """Every reliable subscriber of these publishers has acknowledged all they published: the
    samples are in the node's reader queues (not yet necessarily taken by its callbacks)."""
    for p in pubs:
        assert p.wait_for_all_acked(Duration(seconds=timeout)), f"{p.topic_name}: not acknowledged in {timeout} s"


def _answered(box):
    """Stamps (ns) of the commands received, each once, in the order of their first arrival (the
    first observation may have been answered more than once: :func:`conftest.first_answer`)."""
    return list(dict.fromkeys(convert.ns_from_stamp(m.header.stamp) for _, m in list(box)))


def _ns(t):
    return convert.ns_from_stamp(convert.stamp_from_seconds(t))


def _cmd_for(box, t):
    for _, m in list(box):
        if convert.ns_from_stamp(m.header.stamp) == convert.ns_from_stamp(convert.stamp_from_seconds(t)):
            return m
    return None


def _wait_matched(node, pubs, cmd_topic, proc, processes, name, timeout=20.0):
    def ok():
        assert proc.poll() is None, f"{name} exited early:\n{processes.log(name)}"
        return all(p.get_subscription_count() > 0 for p in pubs) and node.count_publishers(cmd_topic) > 0

    wait_for(ok, timeout, what=f"{name} to discover the probe")


# ----------------------------------------------------------------------- pure parts (no DDS)

def test_los_policy_equals_engine_los_leader():
    sc = load_scenario("triangle_static", overrides={"leader": {
        "start": [0.0, 0.0, 0.0], "goal": [200.0, 0.0], "goal_radius": 5.0, "cruise_speed": 4.0,
        "waypoints": [50.0, 30.0, 110.0, -30.0]}})
    task = LeaderTask(sc, 1, auto_reset=False)
    w = task.world
    eng = LOSLeader(w)
    pol = make_leader_policy("los", LeaderContext.from_world(w), cruise_speed=w.scenario.cruise_speed,
                             goal_radius=w.scenario.goal_radius)
    for _ in range(120):
        got = tuple(pol.act(leader_senses(w))[0])  # (from messages: test_policy_parity.py)
        a = eng(w)
        assert got == (a[0, 0], a[0, 1])
        task.step(a)
    assert pol.wp_index == eng.wp_index[0] > 0


def test_forca_from_senses_equals_engine_when_nothing_in_range():
    sc = parse_scenario({"name": "solo", "kind": "scripted", "duration": 60.0,
                         "leader": {"start": [0.0, 0.0, 30.0], "goal": [150.0, 80.0], "cruise_speed": 3.0},
                         "formation": {"layout": "column", "n_followers": 1, "spacing": 15.0,
                                       "followers_start": [-30.0, 10.0, 0.0]}})
    w = World(sc, 1)
    lead, fol = LOSLeader(w), FORCAFollowers(w)
    st = SteeringParams.from_world(w)
    for _ in range(60):
        a, ld = fol(w), lead(w)
        eta, nu = w.vessels.eta[0], w.vessels.nu[0]
        r = forca_from_senses(eta[1], nu[1], w.obs["follower_scan"][0, 0], BEAMS, 60.0, eta[0], nu[0],
                              sc.offsets_d[0], sc.offsets_theta[0], w.fp, st, w.dt)
        assert r["n_neighbors"] == 0
        np.testing.assert_allclose(r["expected"], w.obs["expected"][0, 0], atol=1e-12)
        np.testing.assert_allclose(r["v_pref"], w.obs["pref_velocity"][0, 0], atol=1e-12)
        np.testing.assert_allclose(r["v_new"], w.obs["orca_velocity"][0, 0], atol=1e-12)
        np.testing.assert_allclose([r["rudder"], r["speed"]], a[0, 0], atol=1e-12)
        w.step(np.array([[ld[0, 0], a[0, 0, 0]]]), np.array([[ld[0, 1], a[0, 0, 1]]]))


def test_forca_from_senses_avoids_a_lidar_return():
    fp = FormationParams.from_file()
    eta, nu = np.array([0.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    lead_eta, lead_nu = np.array([40.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])  # expected point 40 m ahead
    free = forca_from_senses(eta, nu, np.full(24, 60.0), BEAMS, 60.0, lead_eta, lead_nu, 0.0, 0.0, fp, STEER, 0.5)
    assert free["v_new"][0] > 4.0 and abs(free["v_new"][1]) < 1e-9 and free["n_neighbors"] == 0
    ranges = np.full(24, 60.0)
    ranges[0] = 9.0  # something dead ahead at 9 m
    blocked = forca_from_senses(eta, nu, ranges, BEAMS, 60.0, lead_eta, lead_nu, 0.0, 0.0, fp, STEER, 0.5)
    assert blocked["n_neighbors"] == 1
    assert blocked["v_new"][0] < free["v_new"][0] - 1.0  # slows down / turns away
    # an object in range but astern does not hold it back
    ranges = np.full(24, 60.0)
    ranges[12] = 9.0
    astern = forca_from_senses(eta, nu, ranges, BEAMS, 60.0, lead_eta, lead_nu, 0.0, 0.0, fp, STEER, 0.5)
    np.testing.assert_allclose(astern["v_new"], free["v_new"], atol=1e-9)


def test_forca_from_senses_breaks_the_symmetric_deadlock():
    fp = FormationParams.from_file()
    eta, nu = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0])  # slowed down in front of ...
    lead_eta, lead_nu = np.array([60.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    ranges = np.full(24, 60.0)
    ranges[0] = 8.0  # ... one return dead ahead, right on the way to the expected position
    args = (eta, nu, ranges, BEAMS, 60.0, lead_eta, lead_nu, 0.0, 0.0, fp, STEER, 0.5)
    plain = forca_from_senses(*args, deadlock_bias_deg=0.0)
    assert abs(plain["v_new"][1]) < 1e-9 and plain["v_new"][0] < 0.5 * plain["v_pref"][0]  # stuck in front of it
    tie = forca_from_senses(*args, deadlock_bias_deg=20.0)
    assert tie["biased"] and tie["v_new"][0] >= plain["v_new"][0] and tie["v_new"][1] < -0.5  # to starboard
    assert tie["rudder"] < 0.0
    free = forca_from_senses(eta, nu, np.full(24, 60.0), *args[3:], deadlock_bias_deg=20.0)
    assert not free["biased"]


def test_follower_offset_from_scenario_or_explicit():
    sc = load_scenario("hexagon")
    assert follower_offset(sc, 2) == (pytest.approx(20.0), pytest.approx(math.pi / 3))
    assert follower_offset(None, 1, 12.0, -90.0) == (12.0, pytest.approx(-math.pi / 2))
    with pytest.raises(ParameterError, match="follower_id"):
        follower_offset(sc, 7)
    with pytest.raises(ParameterError, match="offset_angle_deg"):
        follower_offset(sc, 1, 12.0)
    with pytest.raises(ParameterError, match="scenario"):
        follower_offset(None, 1)


def test_observation_matcher_joins_by_stamp_and_survives_rewind():
    m = ObservationMatcher(["a", "b"])
    assert m.add("a", 10, "a10") is None
    assert m.add("b", 5, "b5") is None  # a different stamp
    assert m.add("goal", 10, "g10") is None  # not required, but joined when there
    assert m.add("b", 10, "b10") == (10, {"a": "a10", "b": "b10", "goal": "g10"})
    assert 5 not in m.pending  # older incomplete sets are dropped
    assert m.add("a", 0, "a0") is None and m.add("b", 0, "b0") is not None  # a rewound stream from t = 0
    m.require("status")
    assert m.add("a", 20, 1) is None and m.add("b", 20, 2) is None
    assert m.add("status", 20, {"episode": 1})[1]["status"] == {"episode": 1}


def test_episode_announcements_give_the_episode_of_a_stamp():
    ann = EpisodeAnnouncements(keep=3)
    assert not ann and ann.at(0) is None
    for ep, t in ((1, 0), (2, 50), (3, 90)):
        ann.add(String(data=json.dumps({"episode": ep, "stamp_ns": t})))
    assert [ann.at(t)["episode"] for t in (0, 49, 50, 89, 90, 10**12)] == [1, 1, 2, 2, 3, 3]
    assert ann.add(String(data="not json")) is None and ann.at(90)["episode"] == 3
    ann.add(String(data=json.dumps({"episode": 4, "stamp_ns": 120})))
    assert ann.at(10) is None and [k for k, _ in ann.starts] == [50, 90, 120]  # keeps the newest 3
    ann.add(String(data=json.dumps({"episode": 1, "stamp_ns": 0})))  # a rewound stream: a new run
    assert [k for k, _ in ann.starts] == [0] and ann.at(100)["episode"] == 1


def test_episode_tracker_sees_new_episodes_and_rewinds():
    e = EpisodeTracker()
    assert e.update(0.0, {"episode": 1}) is None and e.update(0.5, {"episode": 1}) is None
    assert e.update(1.0, {"episode": 2}) == "episode 2"  # the sim's clock keeps running over episodes
    assert e.update(1.5, None) is None
    assert "time went back" in e.update(0.0, None)


def test_unknown_policy_names_the_allowed_ones():
    with pytest.raises(ParameterError, match=r"parameter 'policy'.*allowed: \[.*'gppo', 'los'.*\]"):
        make_leader_policy("gppo_typo", None)


# ----------------------------------------------------------------------- nodes over DDS

def _odom(t, vessel, eta, nu):
    return convert.odom_msg(convert.stamp_from_seconds(t), vessel, eta, nu)


def _scan(t, vessel, ranges=None):
    return convert.scan_msg(convert.stamp_from_seconds(t), vessel, np.full(24, 60.0) if ranges is None else ranges)


def test_leader_node_answers_with_the_stamp_and_turns_toward_the_goal(processes, probe):
    # status_topic: the per-step status join, for a sim that has no sim/episode announcements
    proc = processes.start("leader", "usv_formation.ros.leader_node", "--ros-args", "-p", "policy:=los",
                           "-p", "status_topic:=sim/status")
    p_odom = probe.create_publisher(Odometry, "leader/odom", OBS_QOS)
    p_scan = probe.create_publisher(LaserScan, "leader/scan", OBS_QOS)
    p_goal = probe.create_publisher(PoseStamped, "leader/goal", LATCHED_QOS)
    box = _inbox(probe, JointState, "leader/cmd")
    _wait_matched(probe, [p_odom, p_scan, p_goal], "/leader/cmd", proc, processes, "leader")

    # heading east at 2 m/s, goal due north: the bearing is +90 deg, so the rudder goes to port (> 0)
    p_goal.publish(convert.goal_msg(convert.stamp_from_seconds(1.5), [0.0, 100.0]))

    def first():
        p_odom.publish(_odom(1.5, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
        p_scan.publish(_scan(1.5, "leader"))

    cmd = first_answer(first, lambda: _cmd_for(box, 1.5), what="leader/cmd stamped 1.5 s")
    rudder, speed = convert.parse_cmd(cmd)
    assert rudder == pytest.approx(STEER.rudder_max)  # a 90 deg error saturates at +20 deg
    assert 0.0 < speed <= 5.0

    # a new goal due south (a new episode): starboard rudder (< 0). Without a sim status the
    # latest goal counts, and DDS orders nothing across topics: observations at 1.6 s, 1.7 s, ...
    # go out until an answer shows the new goal (the node has taken it), then 2.0 s must too
    p_goal.publish(convert.goal_msg(convert.stamp_from_seconds(2.0), [0.0, -100.0]))
    for k in range(40):
        t = round(1.6 + 0.01 * k, 3)
        p_odom.publish(_odom(t, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
        p_scan.publish(_scan(t, "leader"))
        cmd = wait_for(lambda: _cmd_for(box, t), 10.0, what=f"leader/cmd stamped {t} s")
        if convert.parse_cmd(cmd)[0] == pytest.approx(-STEER.rudder_max):
            break
    else:
        pytest.fail("40 observations after the southern goal, none answered toward it")
    p_odom.publish(_odom(2.0, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    p_scan.publish(_scan(2.0, "leader"))
    cmd = wait_for(lambda: _cmd_for(box, 2.0), 10.0, what="leader/cmd stamped 2.0 s")
    assert convert.parse_cmd(cmd)[0] == pytest.approx(-STEER.rudder_max)

    # an odom without the scan of its stamp is not answered: each topic reaches the node in the
    # order it was published, so once 2.6 s (complete) is answered, the node has taken the odom
    # of 2.5 s and the scan of 2.4 s, and an answer to either would have come before (one
    # publisher: DDS keeps its order)
    p_odom.publish(_odom(2.5, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    p_scan.publish(_scan(2.4, "leader"))
    p_odom.publish(_odom(2.6, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    p_scan.publish(_scan(2.6, "leader"))
    wait_for(lambda: _cmd_for(box, 2.6), 10.0, what="leader/cmd stamped 2.6 s")
    assert _cmd_for(box, 2.5) is None and _cmd_for(box, 2.4) is None
    answered = _answered(box)
    assert answered[-2:] == [_ns(2.0), _ns(2.6)] and proc.poll() is None

    # with a sim status (as sim_node sends it), goal and status of the same stamp are joined too
    p_status = probe.create_publisher(String, "sim/status", LATCHED_QOS)
    wait_for(lambda: p_status.get_subscription_count() > 0, 10.0, what="leader_node to see sim/status")

    def status(t, episode):
        p_status.publish(String(data=json.dumps({"stamp_ns": convert.ns_from_stamp(convert.stamp_from_seconds(t)),
                                                 "episode": episode})))

    # the status is in the node's queue before the observation is sent (acknowledged), and the
    # observation before the goal: answered at once, with the old goal (due south), the rudder
    # would go to starboard; joined with its goal (due north), to port
    status(3.0, 1)
    _acked(p_status)
    p_odom.publish(_odom(3.0, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    p_scan.publish(_scan(3.0, "leader"))
    _acked(p_odom, p_scan)
    p_goal.publish(convert.goal_msg(convert.stamp_from_seconds(3.0), [0.0, 100.0]))
    cmd = wait_for(lambda: _cmd_for(box, 3.0), 10.0, what="leader/cmd stamped 3.0 s")
    assert convert.parse_cmd(cmd)[0] > 0.0  # the goal that came with the observation counts
    for t, ep in ((3.5, 1), (4.0, 2)):  # the sim's clock runs on into episode 2
        p_goal.publish(convert.goal_msg(convert.stamp_from_seconds(t), [0.0, 100.0]))
        status(t, ep)
        p_odom.publish(_odom(t, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
        p_scan.publish(_scan(t, "leader"))
        wait_for(lambda: _cmd_for(box, t), 10.0, what=f"leader/cmd stamped {t} s")
    answered = _answered(box)
    assert answered[-3:] == [_ns(3.0), _ns(3.5), _ns(4.0)]
    # each stamp answered once (the handshake's first one may repeat, with the same command)
    assert len(box) - len(answered) == sum(1 for _, m in box if convert.ns_from_stamp(m.header.stamp) == _ns(1.5)) - 1
    wait_for(lambda: "new episode (episode 2)" in processes.log("leader"), 5.0, what="the episode-2 reset in the log")


def test_leader_node_takes_episodes_and_the_goal_join_from_announcements(processes, probe):
    """sim/episode, as sim_node announces it: once seen, the goal of the observation's stamp is
    joined, and an observation belongs to the newest episode announced at or before its stamp.
    Each announcement is acknowledged before the observations follow, as the sim does it."""
    from rclpy.duration import Duration

    proc = processes.start("leader", "usv_formation.ros.leader_node", "--ros-args", "-p", "policy:=los")
    p_episode = probe.create_publisher(String, "sim/episode", LATCHED_QOS)
    p_odom = probe.create_publisher(Odometry, "leader/odom", OBS_QOS)
    p_scan = probe.create_publisher(LaserScan, "leader/scan", OBS_QOS)
    p_goal = probe.create_publisher(PoseStamped, "leader/goal", LATCHED_QOS)
    box = _inbox(probe, JointState, "leader/cmd")
    _wait_matched(probe, [p_episode, p_odom, p_scan, p_goal], "/leader/cmd", proc, processes, "leader")

    def announce(episode, t):
        p_episode.publish(String(data=json.dumps({"episode": episode, "seed": episode - 1, "scenario": "test",
                                                  "stamp_ns": convert.ns_from_stamp(convert.stamp_from_seconds(t)),
                                                  "mode": "lockstep"})))
        assert p_episode.wait_for_all_acked(Duration(seconds=10.0)), "leader_node did not acknowledge sim/episode"

    def goal(t, y):
        p_goal.publish(convert.goal_msg(convert.stamp_from_seconds(t), [0.0, y]))

    def observe(t):
        p_odom.publish(_odom(t, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
        p_scan.publish(_scan(t, "leader"))
        return convert.parse_cmd(wait_for(lambda: _cmd_for(box, t), 10.0, what=f"leader/cmd stamped {t} s"))[0]

    # before any announcement the latest goal counts: due south, starboard rudder
    goal(0.5, -100.0)
    p_goal.wait_for_all_acked(Duration(seconds=10.0))
    assert observe(0.5) < 0.0
    # announced: the observation at 1.0 waits for the goal stamped 1.0 (due north, port rudder),
    # it is not answered with the south goal it already holds
    announce(1, 1.0)
    p_odom.publish(_odom(1.0, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    p_scan.publish(_scan(1.0, "leader"))
    goal(1.0, 100.0)
    assert convert.parse_cmd(wait_for(lambda: _cmd_for(box, 1.0), 10.0, what="leader/cmd stamped 1.0 s"))[0] > 0.0
    # episode 2 announced from 2.0 on: 1.5 still belongs to episode 1, 2.0 starts episode 2
    announce(2, 2.0)
    goal(1.5, 100.0)
    observe(1.5)
    assert "(episode 2)" not in processes.log("leader")  # a reset is logged before its answer goes out
    goal(2.0, 100.0)
    observe(2.0)
    assert processes.log("leader").count("new episode (episode 2): policy reset") == 1
    assert proc.poll() is None


def test_follower_node_answers_with_the_stamp_and_heads_for_its_expected_position(processes, probe):
    proc = processes.start("follower", "usv_formation.ros.follower_node", "--ros-args", "-p", "follower_id:=2",
                           "-p", "policy:=forca", "-p", "offset_distance:=20.0", "-p", "offset_angle_deg:=90.0")
    p_odom = probe.create_publisher(Odometry, "follower_2/odom", OBS_QOS)
    p_scan = probe.create_publisher(LaserScan, "follower_2/scan", OBS_QOS)
    p_lead = probe.create_publisher(Odometry, "leader/odom", OBS_QOS)
    box = _inbox(probe, JointState, "follower_2/cmd")
    _wait_matched(probe, [p_odom, p_scan, p_lead], "/follower_2/cmd", proc, processes, "follower")
    fp = FormationParams.from_file()
    lead_eta, lead_nu = [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]  # leader heading east: expected point (0, 20)

    def observe(t, eta, leader_t=None):
        p_lead.publish(_odom(t if leader_t is None else leader_t, "leader", lead_eta, lead_nu))
        p_odom.publish(_odom(t, "follower_2", eta, [1.0, 0.0, 0.0]))
        p_scan.publish(_scan(t, "follower_2"))

    # south-west of its place, heading east: it must turn to port (north-east)
    cmd = first_answer(lambda: observe(3.0, [-10.0, -5.0, 0.0]), lambda: _cmd_for(box, 3.0),
                       what="follower_2/cmd stamped 3.0 s")
    rudder, speed = convert.parse_cmd(cmd)
    ref = forca_from_senses([-10.0, -5.0, 0.0], [1.0, 0.0, 0.0], np.full(24, 60.0), BEAMS, 60.0, lead_eta, lead_nu,
                            20.0, math.pi / 2, fp, STEER, 0.5)
    assert ref["expected"] == pytest.approx([0.0, 20.0])
    assert rudder > 0.0 and speed > 0.0
    assert (rudder, speed) == (pytest.approx(ref["rudder"], abs=1e-9), pytest.approx(ref["speed"], abs=1e-9))

    # north-west of its place: starboard (toward the south-east)
    observe(3.5, [-10.0, 40.0, 0.0])
    cmd = wait_for(lambda: _cmd_for(box, 3.5), 10.0, what="follower_2/cmd stamped 3.5 s")
    assert convert.parse_cmd(cmd)[0] < 0.0

    # the leader's odometry of another stamp does not complete an observation: the leader of
    # 3.9 s heads west (its expected point is south of the follower: starboard), the one of 4.0 s east; once all of 4.0 s but
    # the leader's are in the node's queues, its leader odometry of 4.0 s completes it, and the
    # answer must be the one for the eastbound leader (only one answer: each stamp once)
    p_lead.publish(_odom(3.9, "leader", [0.0, 0.0, math.pi], lead_nu))
    p_odom.publish(_odom(4.0, "follower_2", [-10.0, -5.0, 0.0], [1.0, 0.0, 0.0]))
    p_scan.publish(_scan(4.0, "follower_2"))
    _acked(p_lead, p_odom, p_scan)
    p_lead.publish(_odom(4.0, "leader", lead_eta, lead_nu))
    cmd = wait_for(lambda: _cmd_for(box, 4.0), 10.0, what="follower_2/cmd stamped 4.0 s")
    west = forca_from_senses([-10.0, -5.0, 0.0], [1.0, 0.0, 0.0], np.full(24, 60.0), BEAMS, 60.0,
                             [0.0, 0.0, math.pi], lead_nu, 20.0, math.pi / 2, fp, STEER, 0.5)
    assert west["rudder"] < 0.0 < ref["rudder"]  # the two leaders give different answers
    assert convert.parse_cmd(cmd) == (pytest.approx(ref["rudder"], abs=1e-9), pytest.approx(ref["speed"], abs=1e-9))
    assert _answered(box) == [_ns(3.0), _ns(3.5), _ns(4.0)]
    assert [convert.ns_from_stamp(m.header.stamp) for _, m in box][-2:] == [_ns(3.5), _ns(4.0)]  # each once
    assert proc.poll() is None


@pytest.mark.parametrize("module, allowed", [("usv_formation.ros.leader_node", "'los'"),
                                             ("usv_formation.ros.follower_node", "'forca'")])
def test_nodes_reject_an_unknown_policy(processes, module, allowed):
    proc = processes.start("node", module, "--ros-args", "-p", "policy:=no_such_policy", "-p", "follower_id:=1",
                           "-p", "scenario:=triangle_static")
    rc = proc.wait(timeout=25)
    log = processes.log("node")
    assert rc != 0, log
    assert "parameter 'policy'" in log and "no_such_policy" in log and allowed in log, log


_LEADER = ("usv_formation.ros.leader_node", "/leader/cmd", ["policy:=los"])
_FOLLOWER = ("usv_formation.ros.follower_node", "/follower_1/cmd",
             ["policy:=forca", "follower_id:=1", "scenario:=triangle_static"])


# each node with each signal and each executor, in four runs
@pytest.mark.parametrize("module, cmd_topic, params, sig, executor", [
    (*_LEADER, signal.SIGINT, "events"), (*_LEADER, signal.SIGTERM, "single"),
    (*_FOLLOWER, signal.SIGTERM, "events"), (*_FOLLOWER, signal.SIGINT, "single"),
], ids=["leader-SIGINT-events", "leader-SIGTERM-single", "follower-SIGTERM-events", "follower-SIGINT-single"])
def test_policy_nodes_answer_and_end_cleanly_on_signals(processes, probe, module, cmd_topic, params, sig, executor):
    """On either executor (USV_ROS_EXECUTOR) a policy node answers an observation, and SIGINT or
    SIGTERM ends it with exit status 0 and no traceback (rclpy's own signal handling shuts the
    context down, which ends the spin_once loop)."""
    vessel = cmd_topic.split("/")[1]
    args = ["--ros-args"] + [x for p in params for x in ("-p", p)]
    proc = processes.start("node", module, *args, env_extra={"USV_ROS_EXECUTOR": executor})
    pubs = [probe.create_publisher(Odometry, f"{vessel}/odom", OBS_QOS),
            probe.create_publisher(LaserScan, f"{vessel}/scan", OBS_QOS)]
    if vessel == "leader":
        pubs.append(probe.create_publisher(PoseStamped, "leader/goal", LATCHED_QOS))
    else:
        pubs.append(probe.create_publisher(Odometry, "leader/odom", OBS_QOS))
    box = _inbox(probe, JointState, cmd_topic.lstrip("/"))
    _wait_matched(probe, pubs, cmd_topic, proc, processes, "node")
    if vessel == "leader":
        pubs[2].publish(convert.goal_msg(convert.stamp_from_seconds(0.5), [100.0, 0.0]))
    else:
        pubs[2].publish(_odom(0.5, "leader", [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    pubs[0].publish(_odom(0.5, vessel, [-10.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    pubs[1].publish(_scan(0.5, vessel))
    wait_for(lambda: _cmd_for(box, 0.5), 20.0, what=f"{cmd_topic} stamped 0.5 s")
    os.killpg(proc.pid, sig)
    rc = proc.wait(timeout=10)
    log = processes.log("node")
    assert rc == 0, log
    assert "Traceback" not in log, log


def test_a_bad_executor_choice_is_refused(processes):
    proc = processes.start("node", "usv_formation.ros.leader_node", "--ros-args", "-p", "policy:=los",
                           env_extra={"USV_ROS_EXECUTOR": "multi"})
    rc = proc.wait(timeout=60)
    log = processes.log("node")
    assert rc == 2, log
    assert "USV_ROS_EXECUTOR" in log and "'multi'" in log and "'events'" in log and "'single'" in log, log


# ----------------------------------------------------------------------- bags

def _write_bag(path: Path, items):
    """items: (topic, msg, t_ns) with rclpy messages -> an MCAP rosbag2 bag, with the rosbags writer."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    conns = {}
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, msg, t_ns in items:
            if topic not in conns:
                mod = type(msg).__module__.split(".")
                conns[topic] = w.add_connection(topic, f"{mod[0]}/msg/{type(msg).__name__}", typestore=ts)
            w.write(conns[topic], t_ns, serialize_message(msg))
    return path


def _marker(ns, mid, mtype, x, y, sx, sy, stamp):
    mk = Marker()
    mk.header.stamp = stamp
    mk.header.frame_id = "map"
    mk.ns, mk.id, mk.type, mk.action = ns, mid, mtype, Marker.ADD
    mk.pose.position.x, mk.pose.position.y = x, y
    mk.pose.orientation.w = 1.0
    mk.scale.x, mk.scale.y, mk.scale.z = sx, sy, 1.0
    return mk


def _run_items(n_steps=6, dt=0.5):
    """A small two-vessel run: leader + follower_1, every topic the sim publishes."""
    items = []
    for k in range(n_steps):
        t = k * dt
        st = convert.stamp_from_seconds(t)
        t_ns = int(1e9 * t) + 1000
        le = [2.0 * t, 0.0, 0.0]
        fe = [2.0 * t - 10.0, 1.0 + 0.1 * k, 0.05 * k]
        items += [("/clock", convert.clock_msg(t), t_ns),
                  ("/leader/odom", convert.odom_msg(st, "leader", le, [2.0, 0.0, 0.0]), t_ns + 1),
                  ("/leader/scan", convert.scan_msg(st, "leader", np.linspace(5.0, 60.0, 24)), t_ns + 2),
                  ("/follower_1/odom", convert.odom_msg(st, "follower_1", fe, [2.0, 0.1, 0.01]), t_ns + 3),
                  ("/follower_1/scan", convert.scan_msg(st, "follower_1", np.full(24, 30.0 - k)), t_ns + 4),
                  ("/formation/expected", convert.expected_msg(st, [[le[0] - 10.0, 0.0]], 0.0), t_ns + 5),
                  ("/leader/cmd", convert.cmd_msg(st, 0.01 * k, 3.0), t_ns + 6),
                  ("/follower_1/cmd", convert.cmd_msg(st, -0.02 * k, 2.5), t_ns + 7)]
        if k == 0:
            ma = MarkerArray()
            ma.markers = [_marker("circles", 0, Marker.CYLINDER, 50.0, 5.0, 8.0, 8.0, st),
                          _marker("target_ships", 0, Marker.CUBE, 80.0, -20.0, 30.0, 6.0, st)]
            items += [("/leader/goal", convert.goal_msg(st, [100.0, 0.0]), t_ns + 8),
                      ("/world/markers", ma, t_ns + 9)]
    return items


def test_bag_readers_agree_with_each_other_and_with_what_was_written(tmp_path):
    items = _run_items()
    bag = _write_bag(tmp_path / "run", items)
    a, b = read_bag(bag), read_bag_mcap(bag)
    assert set(a) == set(b) == {t for t, _, _ in items}
    for topic in a:
        want = [(t_ns, message_to_dict(deserialize_message(serialize_message(m), type(m))))
                for tp, m, t_ns in items if tp == topic]
        got_a = [(t, message_to_dict(m)) for t, m in a[topic]]
        got_b = [(t, message_to_dict(m)) for t, m in b[topic]]
        assert got_a == got_b == want, topic
    # a single .mcap file reads the same as its bag directory
    (mcap_file,) = sorted(bag.glob("*.mcap"))
    assert [t for t, _ in read_bag(mcap_file)["/leader/odom"]] == [t for t, _ in a["/leader/odom"]]


def test_trajectory_from_bag_feeds_summary_and_plot(tmp_path):
    from usv_formation.analysis.plots import plot_run

    bag = _write_bag(tmp_path / "run", _run_items(n_steps=6))
    traj = trajectory_from_bag(bag)
    arr = traj.arrays()
    assert arr["t"].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
    assert arr["eta"].shape == (6, 2, 3) and arr["eta"][3, 1] == pytest.approx([-7.0, 1.3, 0.15])
    assert arr["nu"][0, 1] == pytest.approx([2.0, 0.1, 0.01])
    # the command shown at step k is the one that answered step k-1
    assert arr["speed_cmd"][:, 0].tolist() == [0.0] + [3.0] * 5
    assert arr["rudder"][:, 1] == pytest.approx([0.0] + [-0.02 * k for k in range(5)])
    assert arr["follower_error"][:, 0] == pytest.approx(np.hypot(0.0, 1.0 + 0.1 * np.arange(6)))
    assert arr["clearance"][:, 0] == pytest.approx(np.full(6, 5.0))
    assert arr["circles"][0].tolist() == [[50.0, 5.0, 4.0]]
    assert arr["ships"][0, 0] == pytest.approx([80.0, -20.0, 0.0, 15.0, 3.0])
    assert traj.scenario.leader_goal.tolist() == [100.0, 0.0]
    s = summarize(traj)
    assert s["time_s"] == 2.5 and s["final_follower_error_m"] == [pytest.approx(1.5)]
    assert s["final_follower_speed_mps"] == [pytest.approx(math.hypot(2.0, 0.1))]  # surge 2.0, sway 0.1 m/s
    assert plot_run(traj, tmp_path / "run.png").stat().st_size > 10_000
    # the same world recorded under a namespace is found by itself
    ns_items = [(tp if tp == "/clock" else "/w1" + tp, m, t) for tp, m, t in _run_items(n_steps=6)]
    ns_traj = trajectory_from_bag(_write_bag(tmp_path / "ns_run", ns_items))
    np.testing.assert_array_equal(ns_traj.arrays()["eta"], arr["eta"])


def _replay_bag(tmp_path, n=10, dt_s=0.15):
    items = []
    for k in range(n):
        t = k * dt_s
        t_ns = 5_000_000_000 + int(round(t * 1e9))  # a bag need not start at 0
        items.append(("/clock", convert.clock_msg(t), t_ns))
        items.append(("/leader/odom", convert.odom_msg(convert.stamp_from_seconds(t), "leader", [k, 0.0, 0.0],
                                                       [1.0, 0.0, 0.0]), t_ns + 1_000_000))
    return _write_bag(tmp_path / "replay", items), items


def _play(processes, probe, bag, name, *params, expect=None, timeout=20.0):
    """Run replay_node on ``bag`` to its end; with ``expect``, wait for that many odometry and clock
    messages. The node waits (``wait_for_subscribers_s``) until its writers have matched our
    readers: from then on a reliable writer delivers all it publishes to them, and before it
    exits it waits until they have acknowledged everything."""
    odom = _inbox(probe, Odometry, "/leader/odom", qos=OBS_QOS, raw=True)
    clock = _inbox(probe, Clock, "/clock", qos=OBS_QOS, raw=True)
    args = ["--ros-args", "-p", f"bag:={bag}", "-p", "wait_for_subscribers_s:=15.0"]
    for p in params:
        args += ["-p", p]
    proc = processes.start(name, "usv_formation.ros.replay_node", *args)
    rc = proc.wait(timeout=timeout)
    log = processes.log(name)
    assert rc == 0, log
    assert "no subscriber after" not in log, log  # it did not start before it had met our readers
    if expect is not None:
        assert f"done: {2 * expect} messages in 1 pass(es)" in log, log  # what it published: no more
        wait_for(lambda: len(odom) >= expect and len(clock) >= expect, 10.0, what="all replayed messages")
    return odom, clock


def _publication_order(box):
    """DDS promises one writer's samples in the order written: the publisher's sequence numbers
    of what arrived, strictly increasing and without a gap (reliable: nothing lost)."""
    seq = [i["publication_sequence_number"] for i in box.infos]
    assert seq == list(range(seq[0], seq[0] + len(seq))), seq
    return seq


def test_replay_node_replays_in_order_at_the_recorded_timing(processes, probe, tmp_path):
    bag, items = _replay_bag(tmp_path)
    # the bytes as stored in the bag: serialising the same message again need not give the same
    # bytes (CDR alignment padding is not guaranteed to be zeroed), so compare with the bag's own
    from usv_formation.ros.bag_reader import read_bag_raw

    stored = list(read_bag_raw(bag))
    want_odom = [raw for tp, _, _, raw, _ in stored if tp == "/leader/odom"]
    want_clock = [raw for tp, _, _, raw, _ in stored if tp == "/clock"]
    assert len(want_odom) == len(want_clock) == 10
    spans = {}
    for rate in (1.0, 2.0):
        odom, clock = _play(processes, probe, bag, f"replay_{rate}", f"rate:={rate}", expect=10)
        got = [bytes(m) for _, m in odom]
        if got != want_odom:  # say how they differ: count, and the first differing message decoded
            from rclpy.serialization import deserialize_message

            i = next((k for k, (a, b) in enumerate(zip(got, want_odom)) if a != b), min(len(got), len(want_odom)))
            show = [deserialize_message(x[i], Odometry) if i < len(x) else None for x in (got, want_odom)]
            pytest.fail(f"replayed {len(got)} odometry messages, want {len(want_odom)}; first difference at {i}: "
                        f"got {show[0]}, want {show[1]}")
        assert [bytes(m) for _, m in clock] == want_clock
        _publication_order(odom), _publication_order(clock)
        # the timing is the node's: the writer's source timestamps (taken when it published),
        # not when this process's executor thread got round to each message
        sent = np.array([i["source_timestamp"] for i in odom.infos]) * 1e-9
        gaps = np.diff(sent)
        assert np.all(gaps > 0.0), gaps
        assert np.median(gaps) == pytest.approx(0.15 / rate, rel=0.35), gaps
        spans[rate] = sent[-1] - sent[0]
        odom.close()  # the next round gets fresh inboxes
        clock.close()
    assert spans[1.0] == pytest.approx(9 * 0.15, rel=0.25)
    assert spans[2.0] / spans[1.0] == pytest.approx(0.5, rel=0.25)


def test_replay_node_start_offset_and_loop(processes, probe, tmp_path):
    bag, items = _replay_bag(tmp_path)
    from usv_formation.ros.bag_reader import read_bag_raw

    want_odom = [raw for tp, _, _, raw, _ in read_bag_raw(bag) if tp == "/leader/odom"]
    # start 0.6 s into the bag: the first four steps (0, 0.15, 0.3, 0.45 s) are skipped (the node
    # says it published 6 + 6 messages, and all of them have arrived)
    odom, clock = _play(processes, probe, bag, "offset", "start_offset_s:=0.6", "rate:=4.0", expect=6)
    assert [bytes(m) for _, m in odom] == want_odom[4:]
    _publication_order(odom)
    odom.close()
    clock.close()
    # looping (one topic of the two): plays over and over until stopped. At 8x, 53 messages a
    # second: a keep-last-10 reader loses its oldest unread sample whenever this process's
    # executor thread is held up for ~0.2 s (the chance failure "differs at index 4"); the
    # inbox is keep-all, so every sample the writer sent after matching it arrives, in order
    box = _inbox(probe, Odometry, "/leader/odom", qos=OBS_QOS, raw=True)
    proc = processes.start("loop", "usv_formation.ros.replay_node", "--ros-args", "-p", f"bag:={bag}",
                           "-p", "loop:=true", "-p", "rate:=8.0", "-p", "wait_for_subscribers_s:=15.0",
                           "-p", "topics:=[/leader/odom]")
    wait_for(lambda: len(box) >= 25, 20.0, what="three passes of a looping replay")
    assert proc.poll() is None
    got = [bytes(m) for _, m in box[:25]]
    assert got == want_odom + want_odom + want_odom[:5]
    assert _publication_order(box)[0] == 1  # from the first sample it wrote
    assert processes.stop(proc) in (0, -2)


@pytest.mark.parametrize("params, name", [((), "bag"), (("bag:=/no/such/bag",), "bag"), (("rate:=0.0",), "rate"),
                                          (("rate:=-2.0",), "rate")])
def test_replay_node_rejects_bad_parameters(processes, tmp_path, params, name):
    if name == "rate":
        params = (f"bag:={_replay_bag(tmp_path)[0]}",) + params
    args = ["--ros-args"]
    for p in params:
        args += ["-p", p]
    proc = processes.start("bad", "usv_formation.ros.replay_node", *args)
    rc = proc.wait(timeout=25)
    log = processes.log("bad")
    assert rc == 2, log
    assert f"parameter '{name}'" in log, log
