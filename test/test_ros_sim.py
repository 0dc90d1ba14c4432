"""sim_node over DDS: lockstep protocol, engine agreement, faults, parameters, recording.

Each test starts ``sim_node`` as its own process (``processes`` fixture: own process group,
always stopped) on a DDS domain of this test run with discovery limited to this host, and
talks to it from an in-test rclpy agent on the same domain.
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

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from usv_formation.core.scenario import load_scenario  # noqa: E402
from usv_formation.core.world import World  # noqa: E402
from usv_formation.ros import convert as cv  # noqa: E402

MODULE = "usv_formation.ros.sim_node"
VESSELS = cv.vessel_names(3)  # triangle_static: leader + 3 followers
DT_NS = 500_000_000  # triangle_static control period
# constant commands under which no vessel of triangle_static collides for the scenario's 240 steps
CMDS = {"leader": (0.05, 3.0), "follower_1": (-0.1, 2.5), "follower_2": (0.15, 3.0), "follower_3": (-0.15, 1.5)}

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(autouse=True)
def _domain(ros_env, monkeypatch):
    """This file's DDS domains: 40..60, so that it can run beside other ROS test files."""
    ros_env["ROS_DOMAIN_ID"] = str(module_domain(40 + os.getpid() % 21))
    monkeypatch.setenv("ROS_DOMAIN_ID", ros_env["ROS_DOMAIN_ID"])
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)


class Agent:
    """In-test agent: answers each vessel's odometry with that vessel's command, same stamp."""

    def __init__(self, domain_id: int, namespace: str = "", vessels=VESSELS, command=None):
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from visualization_msgs.msg import MarkerArray

        self.ctx = rclpy.Context()
        rclpy.init(args=[], context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("test_agent", namespace=namespace or None, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.vessels = list(vessels)
        self.command = command or (lambda v, stamp: cv.cmd_msg(stamp, *CMDS[v]))
        self.muted: set[str] = set()
        self.unanswered: dict[str, set[int]] = {v: set() for v in self.vessels}  # stamps seen while muted
        self.odom: dict[str, dict[int, tuple]] = {v: {} for v in self.vessels}
        self.latest: dict[str, object] = {v: None for v in self.vessels}
        self.statuses: list[dict] = []
        self.markers = []
        self.goals = []
        self.pubs = {v: self.node.create_publisher(JointState, f"{v}/cmd", QOS) for v in self.vessels}
        for v in self.vessels:
            self.node.create_subscription(Odometry, f"{v}/odom", lambda m, v=v: self._on_odom(v, m), QOS)
        self.node.create_subscription(String, "sim/status", lambda m: self.statuses.append(json.loads(m.data)),
                                      QOS_LATCHED)
        self.node.create_subscription(MarkerArray, "world/markers", self.markers.append, QOS_LATCHED)
        self.node.create_subscription(PoseStamped, "leader/goal", self.goals.append, QOS_LATCHED)

    def _on_odom(self, v, msg):
        ns = cv.ns_from_stamp(msg.header.stamp)
        self.odom[v][ns] = cv.odom_to_state(msg)
        self.latest[v] = msg.header.stamp
        if v not in self.muted:
            self.answer(v)
        else:
            self.unanswered[v].add(ns)

    def answer(self, v, stamp=None):
        stamp = stamp if stamp is not None else self.latest[v]
        if stamp is not None:
            self.pubs[v].publish(self.command(v, stamp))

    @property
    def status(self) -> dict:
        return self.statuses[-1] if self.statuses else {}

    def spin_until(self, predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
            value = predicate()
            if value:
                return value
        raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}; last status {self.status}")

    def spin_for(self, seconds: float):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


_COUNTER = [0]


@pytest.fixture
def ns():
    """A namespace of this test's own: even a stray node on the same domain cannot cross-talk."""
    _COUNTER[0] += 1
    return f"/t{os.getpid()}_{_COUNTER[0]}"


@pytest.fixture
def make_agent(ros_env, ns):
    agents = []

    def make(**kw):
        a = Agent(int(ros_env["ROS_DOMAIN_ID"]), ns, **kw)
        agents.append(a)
        return a

    try:
        yield make
    finally:
        for a in agents:
            a.close()


def start_sim(processes, ns="", name="sim", **params):
    args = ["--ros-args"] + (["-r", f"__ns:={ns}"] if ns else [])
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return processes.start(name, MODULE, *args)


def engine_run(seed: int, n_steps: int, cmds=CMDS, scenario="triangle_static"):
    """The same scenario, seed and commands in-process: eta, nu per step (step 0 = reset); the
    sim draws episode ``seed`` as ``evaluate`` does, from the episode's own generator."""
    w = World(load_scenario(scenario), 1, seed=seed)
    w.reset(seeds=np.array([seed]))
    rud = np.array([[cmds[v][0] for v in VESSELS]])
    spd = np.array([[cmds[v][1] for v in VESSELS]])
    out = [(w.vessels.eta[0].copy(), w.vessels.nu[0].copy())]
    for _ in range(n_steps):
        w.step(rud, spd)
        out.append((w.vessels.eta[0].copy(), w.vessels.nu[0].copy()))
    return out


def assert_matches_engine(odom: dict, expected, steps):
    for k in steps:
        for i, v in enumerate(VESSELS):
            eta, nu = odom[v][k * DT_NS]
            e_eta, e_nu = expected[k]
            np.testing.assert_allclose(eta[:2], e_eta[i, :2], atol=1e-9, err_msg=f"{v} position at step {k}")
            assert abs(math.remainder(eta[2] - e_eta[i, 2], 2 * math.pi)) < 1e-9, f"{v} yaw at step {k}"
            np.testing.assert_allclose(nu, e_nu[i], atol=1e-9, err_msg=f"{v} velocity at step {k}")


# --------------------------------------------------------------------------- lockstep
def test_lockstep_waits_for_all_and_matches_engine(processes, ns, make_agent):
    sim = start_sim(processes, ns, seed=7, lockstep_timeout_s=5.0)
    agent = make_agent()
    agent.spin_until(lambda: agent.status.get("step", 0) >= 5, 20, "5 lockstep steps")
    t0, s0 = time.monotonic(), agent.status["total_steps"]
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= s0 + 60, 20, "60 more steps")
    rate = (agent.status["total_steps"] - s0) / (time.monotonic() - t0)
    print(f"lockstep rate with the in-test agent: {rate:.0f} steps/s")

    # a vessel that does not answer holds the step (timeout is 5 s: no miss in this window)
    agent.muted.add("follower_2")
    # held once the sim's status is that of an observation follower_2 got and did not answer
    agent.spin_until(lambda: agent.status.get("stamp_ns") in agent.unanswered["follower_2"], 10,
                     "the step that waits for follower_2")
    held = agent.status["total_steps"]
    agent.spin_for(1.0)
    assert agent.status["total_steps"] == held, "the sim stepped without follower_2's answer"
    assert max(agent.odom["leader"]) == held * DT_NS, ([k // DT_NS for k in agent.odom["leader"]], agent.statuses[-3:])
    agent.muted.clear()
    agent.answer("follower_2")  # answer the pending observation: the step goes on at once
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= held + 10, 10, "steps after follower_2 answers")
    st = agent.status
    assert st["misses"] == {v: 0 for v in VESSELS}
    assert st["stale"] == 0 and st["rejected"] == 0 and st["clamped"] == 0
    assert st["episode"] == 1 and st["seed"] == 7 and st["outcome"] == "running"
    assert st["collided"] == []
    assert st["stamp_ns"] == st["total_steps"] * DT_NS

    # every vessel's odometry at every step, stamped t_k = k * dt, equal to the engine's; step n's
    # odometry went out before its status but on other topics, so it may come after it: wait for it
    n = st["total_steps"]
    agent.spin_until(lambda: all(n * DT_NS in agent.odom[v] for v in VESSELS), 10, f"the odometry of step {n}")
    for v in VESSELS:
        missing = sorted(set(range(0, n * DT_NS + 1, DT_NS)) - set(agent.odom[v]))
        assert not missing, f"{v}: no odometry stamped {missing}"
        assert all(ns % DT_NS == 0 for ns in agent.odom[v])
    expected = engine_run(7, n)
    assert_matches_engine(agent.odom, expected, range(n + 1))
    assert agent.goals and agent.goals[-1].pose.position.x == 200.0
    assert agent.markers and any(m.ns == cv.NS_CIRCLES for m in agent.markers[-1].markers)
    assert sim.poll() is None


def test_dead_vessel_is_skipped_then_resumes(processes, ns, make_agent):
    # a deadline the answering agents meet also on a loaded machine (they must show no miss, below);
    # the muted follower is declared dead 2 s after it stops answering
    start_sim(processes, ns, seed=1, lockstep_timeout_s=1.0, dead_after_misses=2)
    agent = make_agent()
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= 5, 20, "first steps")
    agent.muted.add("follower_1")
    agent.spin_until(lambda: "follower_1" in agent.status.get("dead", []), 10, "follower_1 declared dead")
    s_dead, waited = agent.status["total_steps"], agent.status["timeout_steps"]
    # without follower_1 the run goes on at the agents' pace: every step is taken on the last
    # live answer, none by the lockstep timer (a live agent late past the timeout would show
    # as its own miss, checked below)
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= s_dead + 20, 20, "steps without follower_1")
    st = agent.status
    assert st["timeout_steps"] == waited, "dead follower_1 is still waited for"
    assert st["misses"]["follower_1"] >= 2 + 20 - 1
    assert all(st["misses"][v] == 0 for v in VESSELS if v != "follower_1")
    # follower_1 comes back: its first answer makes it active again, misses stop growing
    agent.muted.clear()
    agent.spin_until(lambda: "follower_1" not in agent.status.get("dead", ["follower_1"]), 10, "follower_1 back")
    m_back = agent.status["misses"]["follower_1"]
    s_back = agent.status["total_steps"]
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= s_back + 10, 10, "steps after the return")
    assert agent.status["misses"]["follower_1"] == m_back
    assert agent.status["dead"] == []


def test_faulty_commands_rejected_or_clamped(processes, ns, make_agent):
    rmax = math.radians(20.0)

    def command(v, stamp):
        if v == "leader":  # NaN rudder: rejected
            return cv.cmd_msg(stamp, float("nan"), 2.0)
        if v == "follower_1":  # out of range: clamped to +20 deg, 5 m/s
            return cv.cmd_msg(stamp, 1.0, 9.0)
        if v == "follower_2":  # wrong joint name: rejected
            m = cv.cmd_msg(stamp, 0.1, 2.0)
            m.name = ["rudder", "thrust"]
            return m
        m = cv.cmd_msg(stamp, 0.1, 2.0)  # follower_3: infinite speed, rejected
        m.velocity = [0.0, float("inf")]
        return m

    start_sim(processes, ns, seed=3, lockstep_timeout_s=5.0)
    agent = make_agent(command=command)
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= 10, 20, "10 steps with faulty commands")
    # a stale answer (an old stamp) is ignored and counted
    agent.pubs["follower_3"].publish(cv.cmd_msg(cv.stamp_from_ns(0), 0.0, 1.0))
    agent.spin_until(lambda: agent.status.get("stale", 0) >= 1, 10, "the stale command counted")
    st = agent.status
    n = st["total_steps"]
    # step n's odometry went out before its status but on other topics: it may come after it
    agent.spin_until(lambda: all(n * DT_NS in agent.odom[v] for v in VESSELS), 10, f"the odometry of step {n}")
    assert st["rejected"] >= 3 * n and st["clamped"] >= n
    assert st["misses"] == {v: 0 for v in VESSELS}, "a rejected answer must still count as an answer"
    for v in VESSELS:
        for eta, nu in agent.odom[v].values():
            assert np.isfinite(eta).all() and np.isfinite(nu).all()
    # the engine saw: rejected -> hold the last valid command (none yet: zero); clamped -> the limits
    cmds = {"leader": (0.0, 0.0), "follower_1": (rmax, 5.0), "follower_2": (0.0, 0.0), "follower_3": (0.0, 0.0)}
    assert_matches_engine(agent.odom, engine_run(3, n, cmds), range(n + 1))
    processes.stop(processes.procs[0][1])
    log = processes.log("sim")
    assert "leader: rejected command" in log and "not finite: nan" in log
    assert "follower_1: command out of range clamped: rudder 1.0 rad" in log and "speed 9.0 m/s" in log
    assert "follower_2: rejected command: unknown joint name(s) ['thrust']" in log
    assert "follower_3: rejected command" in log and "inf" in log
    assert "follower_3: ignored a command stamped 0.000 s" in log


def test_realtime_steps_without_agents_and_reset(processes, ns, make_agent):
    start_sim(processes, ns, mode="realtime", rate_hz=40.0, seed=5, disturbance="verification")
    agent = make_agent()
    agent.muted.update(VESSELS)  # nobody answers: realtime does not wait
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= 10, 20, "realtime steps")
    assert agent.status["mode"] == "realtime"
    # the reset service: a new episode with the next seed, markers and goal latched again
    from std_srvs.srv import Trigger

    client = agent.node.create_client(Trigger, "reset")
    assert client.wait_for_service(timeout_sec=10)
    n_markers = len(agent.markers)
    future = client.call_async(Trigger.Request())
    agent.spin_until(future.done, 10, "the reset response")
    res = future.result()
    assert res.success and "seed 6" in res.message
    agent.spin_until(lambda: agent.status.get("episode") == 2 and agent.status.get("seed") == 6, 10, "episode 2")
    agent.spin_until(lambda: len(agent.markers) > n_markers, 10, "markers republished")
    assert agent.status["step"] < agent.status["total_steps"]


# --------------------------------------------------------------------------- parameters
MALFORMED = "/**:\n  ros__parameters:\n    scenario: {name: x, kind: [unclosed\n"


@pytest.mark.parametrize("param,value", [
    ("scenario", "no_such_scenario"),
    ("mode", "fast"),
    ("rate_hz", "-1"),
    ("rate_hz", "-1.0"),
    ("scenario", "MALFORMED"),
    ("seed", "not_a_number"),
    ("dead_agent_policy", "explode"),
])
def test_bad_parameters_exit_nonzero(processes, tmp_path, param, value):
    if value == "MALFORMED":
        bad = tmp_path / "bad_scenario.yaml"
        bad.write_text(MALFORMED)
        value = str(bad)
    proc = start_sim(processes, **{param: value})
    rc = proc.wait(timeout=25)
    out = processes.log("sim")
    assert rc != 0, out
    assert f"parameter '{param}'" in out, out
    if value.endswith(".yaml"):
        assert "not valid YAML" in out


def test_record_refuses_existing_directory(processes, tmp_path):
    (tmp_path / "bag").mkdir()
    proc = start_sim(processes, record=str(tmp_path / "bag"))
    assert proc.wait(timeout=25) != 0
    out = processes.log("sim")
    assert "parameter 'record'" in out and "exists already" in out


# --------------------------------------------------------------------------- recording
def read_bag(path: Path):
    """(connections {topic: type}, messages [(topic, t_ns, msg)]) via rosbags, and the mcap_ros2 view."""
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        msgs = [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
    (mcap_file,) = path.glob("*.mcap")
    mc = [(m.channel.topic, m.schema.name, m.log_time_ns, m.ros_msg) for m in read_ros2_messages(str(mcap_file))]
    return topics, msgs, mc


def expected_topics(ns: str) -> dict:
    """Every topic in a recording, with its type: all under the node's namespace but /clock."""
    rel = {
        **{f"{v}/odom": "nav_msgs/msg/Odometry" for v in VESSELS},
        **{f"{v}/scan": "sensor_msgs/msg/LaserScan" for v in VESSELS},
        **{f"{v}/cmd": "sensor_msgs/msg/JointState" for v in VESSELS},
        **{f"{v}/joint_states": "sensor_msgs/msg/JointState" for v in VESSELS},
        "leader/goal": "geometry_msgs/msg/PoseStamped", "formation/expected": "geometry_msgs/msg/PoseArray",
        "world/markers": "visualization_msgs/msg/MarkerArray", "sim/status": "std_msgs/msg/String",
        "sim/episode": "std_msgs/msg/String",
    }
    return {f"{ns}/{k}": t for k, t in rel.items()} | {"/clock": "rosgraph_msgs/msg/Clock"}


def test_recording_reads_back_and_matches_engine(processes, ns, make_agent, tmp_path):
    bag = tmp_path / "run"
    n = 25
    sim = start_sim(processes, ns, seed=11, record=str(bag), max_steps=n, lockstep_timeout_s=5.0)
    agent = make_agent()
    agent.spin_until(lambda: sim.poll() is not None, 25, "the sim to stop after max_steps")
    assert sim.returncode == 0, processes.log("sim")
    assert (bag / "metadata.yaml").is_file()
    topics, msgs, mc = read_bag(bag)
    assert topics == expected_topics(ns)
    assert {t: s for t, s, _, _ in mc} == expected_topics(ns)
    assert len(mc) == len(msgs)
    odom = {v: {} for v in VESSELS}
    for topic, t_ns, m in msgs:
        if topic.endswith("/odom"):
            v = topic.split("/")[-2]
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            assert t_ns == stamp, "odometry is recorded at the sim time it was published"
            p, q, tw = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist
            odom[v][stamp] = (np.array([p.x, p.y, math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z)]),
                              np.array([tw.linear.x, tw.linear.y, tw.angular.z]))
    for v in VESSELS:
        assert sorted(odom[v]) == [k * DT_NS for k in range(n + 1)]
    assert_matches_engine(odom, engine_run(11, n), range(n + 1))
    # the actual rudder angle (servo lag and rate limit), per vessel and step, as the engine has it
    w = World(load_scenario("triangle_static"), 1, seed=11)
    w.reset(seeds=np.array([11]))
    rud = np.array([[CMDS[v][0] for v in VESSELS]])
    spd = np.array([[CMDS[v][1] for v in VESSELS]])
    joints = {(topic.split("/")[-2], m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec): m
              for topic, _, m in msgs if topic.endswith("/joint_states")}
    assert len(joints) == (n + 1) * len(VESSELS)
    prev = w.vessels.rudder[0].copy()
    for k in range(n + 1):
        for i, v in enumerate(VESSELS):
            m = joints[(v, k * DT_NS)]
            assert list(m.name) == ["rudder"] and m.position[0] == w.vessels.rudder[0, i], (v, k)
            assert abs(m.velocity[0] - (w.vessels.rudder[0, i] - prev[i]) / 0.5) < 1e-12, (v, k)
        prev = w.vessels.rudder[0].copy()
        w.step(rud, spd)
    assert 0.0 < abs(joints[("follower_3", DT_NS)].position[0]) < abs(CMDS["follower_3"][0])  # lags the command
    cmds = [m for topic, _, m in msgs if topic == f"{ns}/follower_3/cmd"]
    assert len(cmds) >= n and all(abs(m.position[0] - CMDS["follower_3"][0]) < 1e-12 for m in cmds)
    # mcap_ros2 decodes the same odometry
    mc_odom = {ts: m for topic, _, ts, m in mc if topic == f"{ns}/leader/odom"}
    assert abs(mc_odom[n * DT_NS].pose.pose.position.x - odom["leader"][n * DT_NS][0][0]) < 1e-12
    last = json.loads([m for topic, _, m in msgs if topic == f"{ns}/sim/status"][-1].data)
    assert last["total_steps"] == n
    # one episode, announced once, recorded ahead of its first observation
    episodes = [(i, json.loads(m.data)) for i, (topic, _, m) in enumerate(msgs) if topic == f"{ns}/sim/episode"]
    assert [e for _, e in episodes] == [{"episode": 1, "seed": 11, "scenario": "triangle_static", "stamp_ns": 0,
                                         "mode": "lockstep"}]
    assert episodes[0][0] < min(i for i, (topic, _, _) in enumerate(msgs) if topic.endswith("/odom"))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_during_recording_leaves_readable_bag(processes, ns, make_agent, tmp_path, sig):
    bag = tmp_path / "interrupted"
    sim = start_sim(processes, ns, seed=2, record=str(bag), lockstep_timeout_s=5.0)
    agent = make_agent()
    agent.spin_until(lambda: agent.status.get("total_steps", 0) >= 8, 20, "steps while recording")
    rc = processes.stop(sim, sig=sig, timeout=10)
    assert rc == 0, processes.log("sim")
    assert (bag / "metadata.yaml").is_file()
    topics, msgs, mc = read_bag(bag)
    assert topics == expected_topics(ns)
    n_odom = sum(1 for t, _, _ in msgs if t == f"{ns}/leader/odom")
    assert n_odom >= 9
    assert sum(1 for t, _, _, _ in mc if t == f"{ns}/leader/odom") == n_odom
    import yaml

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == len(msgs)


def test_stop_at_episode_end_with_scenario_file(processes, ns, make_agent, tmp_path):
    src = (Path(__file__).resolve().parents[1] / "params" / "scenarios" / "triangle_static.yaml").read_text()
    short = tmp_path / "short.yaml"
    short.write_text(src.replace("duration: 120.0", "duration: 3.0"))
    sim = start_sim(processes, ns, scenario=str(short), stop_at_episode_end="true", lockstep_timeout_s=5.0)
    agent = make_agent()
    agent.spin_until(lambda: sim.poll() is not None, 25, "the sim to stop at the episode's end")
    assert sim.returncode == 0, processes.log("sim")
    agent.spin_until(lambda: agent.status.get("outcome") == "timeout", 5, "the final status")
    assert agent.status["step"] == 6 and agent.status["episode"] == 1
    assert "episode 1 ended: timeout" in processes.log("sim")


# --------------------------------------------------------------------------- in-process units
def test_convert_round_trips_and_command_errors():
    st = cv.stamp_from_seconds(12.5)
    assert (st.sec, st.nanosec) == (12, 500_000_000) and cv.seconds_from_stamp(st) == 12.5
    assert cv.ns_from_stamp(cv.stamp_from_ns(3 * DT_NS + 7)) == 3 * DT_NS + 7
    assert cv.vessel_names(2) == ["leader", "follower_1", "follower_2"]
    m = cv.odom_msg(st, "follower_2", [1.0, -2.0, 3.0], [0.5, -0.1, 0.02])
    assert (m.header.frame_id, m.child_frame_id) == ("map", "follower_2/base_link")
    eta, nu = cv.odom_to_state(m)
    np.testing.assert_allclose(eta, [1.0, -2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(nu, [0.5, -0.1, 0.02])
    ranges = np.full(24, 60.0)
    ranges[3] = 12.345
    s = cv.scan_msg(st, "leader", ranges)
    assert s.header.frame_id == "leader/base_link" and s.range_max == 60.0 and s.angle_min == 0.0
    assert abs(s.angle_increment - 2 * math.pi / 24) < 1e-6 and abs(s.angle_max - 2 * math.pi * 23 / 24) < 1e-5
    back = cv.scan_to_ranges(s)
    assert back[0] == 60.0 and abs(back[3] - 12.345) < 1e-5
    c = cv.cmd_msg(st, 0.1, 2.0)
    assert list(c.name) == ["rudder", "surge"] and cv.parse_cmd(c) == (0.1, 2.0)
    c.name, c.position, c.velocity = ["surge", "rudder"], [0.0, -0.2], [3.0, 0.0]
    assert cv.parse_cmd(c) == (-0.2, 3.0)  # by name, any order
    bad = []
    for mutate in (lambda m: setattr(m, "name", ["rudder", "thrust"]), lambda m: setattr(m, "name", ["rudder"]),
                   lambda m: setattr(m, "position", []), lambda m: setattr(m, "velocity", [0.0]),
                   lambda m: setattr(m, "position", [float("nan"), 0.0]),
                   lambda m: setattr(m, "velocity", [0.0, float("-inf")])):
        c = cv.cmd_msg(st, 0.1, 2.0)
        mutate(c)
        with pytest.raises(cv.CommandError) as err:
            cv.parse_cmd(c)
        bad.append(str(err.value))
    assert "unknown joint name(s) ['thrust']" in bad[0] and "missing joint name(s) ['surge']" in bad[1]
    assert "not finite" in bad[4] and "not finite" in bad[5]


def test_markers_of_a_world_with_ships():
    w = World(load_scenario("six_dynamic"), 1, seed=0)
    st = cv.stamp_from_seconds(0.0)
    msg = cv.markers_msg(st, w)
    assert msg.markers[0].action == msg.markers[0].DELETEALL
    ships = [m for m in msg.markers if m.ns == cv.NS_TARGET_SHIPS]
    assert [m.id for m in ships] == list(range(5)) and all(m.type == m.CUBE for m in ships)
    assert (ships[0].scale.x, ships[0].scale.y) == (20.0, 6.0)
    assert all(m.header.frame_id == "map" for m in msg.markers)
    x0 = ships[0].pose.position.y
    w.step(np.zeros((1, w.n_vessels)), np.zeros((1, w.n_vessels)))
    cv.update_markers(msg, cv.stamp_from_seconds(0.5), w)
    assert ships[0].pose.position.y < x0  # ts_01 heads south
    assert ships[0].id == 0 and ships[0].header.stamp.nanosec == 500_000_000
    expected = cv.expected_msg(st, w.obs["expected"][0], float(w.obs["chi"][0]))
    np.testing.assert_allclose(cv.expected_to_array(expected), w.obs["expected"][0])


def test_bag_recorder_flushes_and_refuses_existing(tmp_path):
    import io

    from mcap.stream_reader import StreamReader
    from nav_msgs.msg import Odometry

    from usv_formation.ros.bag_writer import BagExistsError, BagRecorder

    rec = BagRecorder(tmp_path / "b", {"/leader/odom": Odometry}, flush_interval_s=3600.0)
    for k in range(5):
        rec.write("/leader/odom", cv.odom_msg(cv.stamp_from_ns(k), "leader", [k, 0, 0], [0, 0, 0]), k)
    rec.flush()
    rec.write("/leader/odom", cv.odom_msg(cv.stamp_from_ns(9), "leader", [9, 0, 0], [0, 0, 0]), 9)
    # as if the process died now: the flushed messages are on disk, readable by a streaming reader
    data = (tmp_path / "b" / "b.mcap").read_bytes()
    seen = []
    with pytest.raises(Exception):
        for r in StreamReader(io.BytesIO(data)).records:
            if type(r).__name__ == "Message":
                seen.append(r.log_time)
    assert seen == [0, 1, 2, 3, 4]
    rec.close()
    rec.close()  # idempotent
    assert (tmp_path / "b" / "metadata.yaml").is_file()
    with pytest.raises(BagExistsError, match="'record' parameter"):
        BagRecorder(tmp_path / "b", {"/leader/odom": Odometry})
    with pytest.raises(RuntimeError, match="closed"):
        rec.write("/leader/odom", cv.odom_msg(cv.stamp_from_ns(10), "leader", [0, 0, 0], [0, 0, 0]), 10)
