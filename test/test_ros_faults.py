"""A follower node killed mid-run and restarted; the recorded bag replayed onto the topics.

Real processes over DDS (own domain, LOCALHOST discovery, always ended by the fixture).
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from usv_formation.ros.bag_reader import read_bag, read_bag_raw
from conftest import wait_for  # noqa: E402 - test/ is on sys.path under pytest

rclpy = pytest.importorskip("rclpy")


def _node(processes, name, module, **params):
    args = ["--ros-args"] + [a for k, v in params.items() for a in ("-p", f"{k}:={v}")]
    return processes.start(name, module, *args)


def _statuses(bag):
    return [json.loads(m.data) for _, m in read_bag(bag)["/sim/status"]]


def test_killed_follower_is_counted_and_a_restarted_one_takes_over(processes, probe, tmp_path):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    bag = tmp_path / "bag"
    last = {}  # the sim's latest status, as it publishes it (each step)
    probe.create_subscription(String, "/sim/status", lambda m: last.update(json.loads(m.data)), QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    sc = "triangle_static"
    _node(processes, "leader", "usv_formation.ros.leader_node", scenario=sc, policy="los")
    f2 = _node(processes, "f2", "usv_formation.ros.follower_node", follower_id=2, scenario=sc, policy="forca")
    for i in (1, 3):
        _node(processes, f"f{i}", "usv_formation.ros.follower_node", follower_id=i, scenario=sc, policy="forca")
    sim = _node(processes, "sim", "usv_formation.ros.sim_node", scenario=sc, mode="lockstep", record=str(bag),
                lockstep_timeout_s=1.5, dead_after_misses=3, dead_agent_policy="stop", max_steps=1_000_000)
    # (the deadline is wall-clock, which the OS does not promise to a live node: at 0.3 s, three
    # misses in a row took a live follower stalled 0.9 s for dead, 1 try in 8 with two CPU-bound
    # processes beside the test; a live follower now has to stall 4.5 s, the killed one is
    # declared dead 4.5 s after its kill)
    # (episodes follow one another until max_steps, which is out of reach: the test ends the run
    # with SIGINT once the restarted node has answered long enough. A fixed max_steps raced the
    # restart: while follower 2 is dead the sim runs unhindered, and on a fast machine it used up
    # 2400 steps before the restarted node had started and matched)
    # let the formation get going (steps answered by everyone), then kill follower 2 without
    # warning; restart it once the sim has declared it dead (and goes on without it)
    def going():
        assert sim.poll() is None, processes.log("sim")
        return last.get("total_steps", 0) >= 100 and not last.get("dead")

    wait_for(going, 90.0, what="100 lockstep steps with every agent alive")
    assert bag.exists()
    processes.stop(f2, sig=signal.SIGKILL)
    dead_at = wait_for(lambda: last.get("dead") == ["follower_2"] and dict(last), 60.0,
                       what="the sim to declare follower_2 dead")
    wait_for(lambda: last.get("total_steps", 0) > dead_at["total_steps"] + 5, 60.0,
             what="the sim to go on without follower_2")
    f2b = _node(processes, "f2b", "usv_formation.ros.follower_node", follower_id=2, scenario=sc, policy="forca")
    alive_at = wait_for(lambda: sim.poll() is None and last.get("dead") == [] and dict(last), 120.0,
                        what="the restarted follower_2 to be waited for again")
    # run on until the steps answered since the revival outnumber all steps before it, so that
    # the restarted node has answered more than half of the run; then end the run as a user would
    wait_for(lambda: sim.poll() is None and last.get("total_steps", 0) > 2 * alive_at["total_steps"] + 50, 180.0,
             what="the restarted follower_2 to answer for as many steps as came before")
    assert processes.stop(sim, sig=signal.SIGINT, timeout=60) == 0, processes.log("sim")
    assert f2b.poll() is None  # the restarted node was still serving
    statuses = _statuses(bag)
    final = statuses[-1]
    assert final["misses"]["follower_2"] >= 3, final
    # the live followers may miss a 0.3 s deadline on a loaded machine, but never died
    assert not any(set(s["dead"]) & {"follower_1", "follower_3"} for s in statuses)
    assert final["misses"]["follower_2"] > max(final["misses"]["follower_1"], final["misses"]["follower_3"]), final
    # the simulation went on while follower 2 was dead: its misses grew while steps advanced
    missing = [s for s in statuses if s["misses"]["follower_2"] > 0]
    assert missing[-1]["total_steps"] - missing[0]["total_steps"] > 5
    assert any(s["dead"] == ["follower_2"] for s in statuses)  # no longer waited for while dead
    assert statuses[-1]["dead"] == []  # ... and alive again at the end
    # the restarted node took over: follower 2 commands are recorded again after the outage
    cmds = read_bag(bag)["/follower_2/cmd"]
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in cmds]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert max(gaps) > 1.0  # the outage (sim seconds without an answer)
    assert stamps[-1] > stamps[gaps.index(max(gaps)) + 1] - 1e-9  # answers after it
    assert len(cmds) > len(statuses) // 2


def test_replaying_a_recorded_run_reproduces_the_topic_stream(processes, tmp_path, ros_env):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    bag = tmp_path / "bag"
    sim = _node(processes, "sim", "usv_formation.ros.sim_node", scenario="triangle_static", mode="realtime",
                rate_hz=20.0, start_wait_s=0.0, record=str(bag), max_steps=40)
    sim.wait(timeout=60)
    assert sim.returncode == 0, processes.log("sim")
    want = {"/leader/odom": [], "/follower_1/scan": []}
    for topic, _type, _t, data, _conn in read_bag_raw(bag, list(want)):
        want[topic].append(data)
    assert len(want["/leader/odom"]) >= 40

    rclpy.init(domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("replay_probe")
        got = {t: [] for t in want}
        # keep-all: a keep-last reader would drop unread samples if this loop fell behind
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        node.create_subscription(Odometry, "/leader/odom", lambda m: got["/leader/odom"].append(m), qos, raw=True)
        node.create_subscription(LaserScan, "/follower_1/scan", lambda m: got["/follower_1/scan"].append(m), qos, raw=True)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        rep = _node(processes, "replay", "usv_formation.ros.replay_node", bag=str(bag), rate=4.0,
                    wait_for_subscribers_s=10.0, topics="['/leader/odom', '/follower_1/scan']")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and rep.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        assert rep.returncode == 0, processes.log("replay")
        assert "no subscriber after" not in processes.log("replay")  # it played once it had met our readers
        # the replay waited for our readers before playing and for their acknowledgements before
        # exiting: everything is in our reader queues; take it
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(len(got[t]) < len(want[t]) for t in want):
            ex.spin_once(timeout_sec=0.05)
        for t in want:
            assert [bytes(m) for m in got[t]] == want[t], t
        node.destroy_node()
    finally:
        rclpy.shutdown()
