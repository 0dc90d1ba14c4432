"""``sim_node``: one simulated world (leader, followers, obstacles, target ships) on ROS 2 topics.

A thin adapter over :class:`usv_formation.core.world.World` (``n_envs = 1``): it publishes
each vessel's odometry, lidar and actual rudder angle (``<vessel>/joint_states``: the servo's
lagged, rate-limited angle that the learned policies observe, not the commanded one), the
goal, the expected formation, markers, ``/clock`` and a JSON status, takes
``sensor_msgs/JointState`` commands and advances the engine. The topic contract, QoS and the
lockstep protocol are in ``msg_docs/topics.md``.

Modes
-----
``lockstep`` (default): the node publishes the observation of step k stamped with the sim
time t_k and advances when every *active* agent has answered with ``header.stamp == t_k``,
or when ``lockstep_timeout_s`` has passed since the observation went out. At the timeout each
agent that did not answer gets a miss and ``dead_agent_policy`` supplies its command
(``hold``: its last valid command, zero before the first one; ``stop``: rudder 0, speed 0).
An agent that missed ``dead_after_misses`` steps in a row is *dead*: it is no longer waited
for (a killed follower does not stall the run), its command comes from the policy, and its
misses keep counting; its first answer to a current observation makes it active again. If at
the timeout no agent at all has answered, the world does not advance (nobody is driving);
the current observation is published again, so an agent that started late gets it. At the
run's very first observation the node also waits (republishing, counting no misses) for up to
``dead_after_misses`` timeouts while only some agents have answered, so that agents started
together with the node, whose discovery takes a moment, all drive from step 0.
A command stamped other than t_k is stale: ignored and counted (answers to the last
observation of an episode that has ended are dropped silently). A malformed command with the
right stamp counts as an answer whose command comes from the policy.

``realtime``: a timer at ``rate_hz`` advances one control period per tick with each vessel's
latest valid command, so the sim runs ``rate_hz * control_period`` times faster than real
time (10 Hz x 0.5 s = 5x). A vessel that sent nothing for ``dead_after_misses`` ticks gets
its command from ``dead_agent_policy``.

Commands: rudder (rad) and speed (m/s) are clamped to the action space (+-20 deg,
[0, 5] m/s) with a warning naming the vessel and the value; NaN/inf, wrong, missing or
repeated joint names and short arrays are rejected with a warning. Warnings are rate
limited per vessel and kind. The engine never sees a non-finite command.

Sim time is continuous over episodes: ``/clock`` and the stamps keep increasing after a
reset (the new episode starts one control period after the last observation), while
``sim/status`` also reports the episode time ``t``.

Episodes end like those of :class:`usv_formation.core.tasks.FormationTask`: ``collision``
(any vessel), ``success`` (the leader has reached its goal and every follower is within
``max_error`` of its expected position) or ``timeout`` (the scenario's duration). Then the
node shuts down cleanly if ``stop_at_episode_end`` is set, else starts the next episode with
the next seed, as the ``reset`` service does. Episode ``n`` (counting from 1) uses seed
``seed + n - 1`` and is exactly ``World(scenario, seed=seed + n - 1)``.

Recording (``record`` = a new directory): every topic published and every command
received, with its type, stamped with the sim time at which it was sent or received, into
a rosbag2 MCAP bag (:class:`usv_formation.ros.bag_writer.BagRecorder`); the bag is closed
(and complete) on shutdown, SIGINT and SIGTERM. Observations republished while waiting for
agents are not recorded again.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..core.disturbance import DisturbanceParams
from ..core.rewards import load_reward_params
from ..core.scenario import load_scenario
from ..core.world import World
from . import convert as cv
from .shutdown import StopRequest, single_numba_thread

MODES = ("lockstep", "realtime")
POLICIES = ("hold", "stop")
DISTURBANCES = ("", "calm", "verification")
OUTCOME_RUNNING = "running"
_NS = 1_000_000_000
_WARN_INTERVAL_S = 2.0
REPUBLISH_S = 0.25  # lockstep: while no agent answers, the observation goes out again this often

# QoS: observations and commands reliable (a lost observation would cost a lockstep timeout);
# goal, markers and status latched (transient local, last sample kept for late joiners).
QOS_DATA = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


class SimConfigError(ValueError):
    """A start-up parameter is missing, of the wrong type, out of range or unusable."""


def _descr(text: str, ptype: int, *, frange=None, irange=None, constraints: str = "",
           dynamic: bool = False) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text, type=ptype, read_only=True, additional_constraints=constraints,
                            dynamic_typing=dynamic)
    if frange is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(frange[0]), to_value=float(frange[1]), step=0.0)]
    if irange is not None:
        d.integer_range = [IntegerRange(from_value=int(irange[0]), to_value=int(irange[1]), step=1)]
    return d


# name: (default, descriptor, (low, high) for numbers)
PARAMETERS = {
    "scenario": ("triangle_static", _descr(
        "scenario name (params/scenarios/<name>.yaml) or path to a scenario yaml file", ParameterType.PARAMETER_STRING), None),
    "seed": (0, _descr("seed of the first episode; each new episode uses the next seed", ParameterType.PARAMETER_INTEGER,
                       irange=(0, 2**31 - 1)), (0, 2**31 - 1)),
    "mode": ("lockstep", _descr("'lockstep': advance when every active agent has answered the observation; "
                                "'realtime': advance at rate_hz with the latest commands", ParameterType.PARAMETER_STRING,
                                constraints="one of: lockstep, realtime"), None),
    "rate_hz": (10.0, _descr("realtime mode: control steps per second of wall time", ParameterType.PARAMETER_DOUBLE,
                             frange=(0.01, 1000.0), dynamic=True), (0.01, 1000.0)),
    "lockstep_timeout_s": (1.0, _descr("lockstep mode: seconds to wait for answers before counting misses",
                                       ParameterType.PARAMETER_DOUBLE, frange=(0.001, 3600.0), dynamic=True),
                           (0.001, 3600.0)),
    "dead_agent_policy": ("hold", _descr("command of an agent that missed a step or is dead: 'hold' = its last valid "
                                         "command (zero before the first), 'stop' = rudder 0, speed 0",
                                         ParameterType.PARAMETER_STRING, constraints="one of: hold, stop"), None),
    "dead_after_misses": (3, _descr("consecutive misses after which an agent is no longer waited for (until it "
                                    "answers again)", ParameterType.PARAMETER_INTEGER, irange=(1, 1_000_000)),
                          (1, 1_000_000)),
    "record": ("", _descr("directory of a new rosbag2 MCAP bag recording every topic; '' = no recording",
                          ParameterType.PARAMETER_STRING), None),
    "disturbance": ("", _descr("wind and waves: '' = the scenario's setting, 'calm' or 'verification' (paper sec. 4.1)",
                               ParameterType.PARAMETER_STRING, constraints="one of: '', calm, verification"), None),
    "stop_at_episode_end": (False, _descr("shut down cleanly when the episode ends (else the next episode starts)",
                                          ParameterType.PARAMETER_BOOL), None),
    "max_steps": (0, _descr("shut down cleanly after this many control steps in all; 0 = no limit",
                            ParameterType.PARAMETER_INTEGER, irange=(0, 2**31 - 1)), (0, 2**31 - 1)),
}


class SimNode(Node):
    """One simulated world on ROS 2 topics (see the module docstring)."""

    def __init__(self, node_name: str = "sim_node", **kwargs):
        super().__init__(node_name, **kwargs)
        cfg = self._read_parameters()
        self.cfg = cfg
        self.mode = cfg["mode"]
        self.lockstep = self.mode == "lockstep"
        self.policy_stop = cfg["dead_agent_policy"] == "stop"
        self.dead_after = cfg["dead_after_misses"]
        self.max_steps = cfg["max_steps"]
        self.stop_at_episode_end = cfg["stop_at_episode_end"]
        self.scenario = cfg["_scenario"]
        self.disturbance = cfg["disturbance"] or None
        self.seed = cfg["seed"]
        self.max_error = load_reward_params()[1].max_error

        self.world = self._make_world(self.seed)
        w = self.world
        self.n_vessels = V = w.n_vessels
        self.vessels = cv.vessel_names(w.n_followers)
        self.rudder_max = float(w.vp.action_rudder_max)
        self.speed_min = float(w.vp.action_speed_min)
        self.speed_max = float(w.vp.action_speed_max)
        self.dt_ns = int(round(w.dt * _NS))
        self.has_motion = cv.markers_have_motion(w)

        # ---- state
        self.done = False
        self.exit_reason = ""
        self.episode = 1
        self.total_steps = 0
        self.k = 0  # steps in this episode
        self.origin_ns = 0  # clock at step 0 of this episode
        self.now_ns = 0
        self.stamp = cv.stamp_from_ns(0)
        self.outcome = OUTCOME_RUNNING
        self.leader_reached = False
        self.ignore_ns = -1  # stamp of an ended episode's last observation: late answers dropped silently
        self.answered = [False] * V
        self.cmd = [[0.0, 0.0] for _ in range(V)]  # this step's answers (lockstep) / latest (realtime)
        self.last_valid = [[0.0, 0.0] for _ in range(V)]
        self.valid = [False] * V
        self.fresh = [False] * V  # realtime: a command came since the last tick
        self.last_cmd_ns = [-1] * V
        self.consecutive = [0] * V
        self.misses = [0] * V
        self.n_rejected = 0
        self.n_stale = 0
        self.n_clamped = 0
        self.waiting = False  # lockstep: nobody answered the last observation before the timeout
        self._rud = np.zeros((1, V))
        self._spd = np.zeros((1, V))
        self._warned: dict[tuple[str, str], list] = {}
        self._deadline = math.inf
        self._start_waits = 0  # timeouts waited at the run's first observation with some agents answered
        self._last_pub = 0.0
        self.step_ms = 0.0  # wall time of the previous step: engine call + publishing (+ recording)

        # ---- topics
        self.pub_odom, self.pub_scan, self.pub_joint, self.subs = [], [], [], []
        self.m_odom = [Odometry() for _ in range(V)]
        self.m_scan = [LaserScan() for _ in range(V)]
        self.m_joint = [JointState() for _ in range(V)]
        self._rudder_rate = np.zeros(V)  # mean actual rudder rate over the last control period (rad/s)
        for i, v in enumerate(self.vessels):
            self.pub_odom.append(self.create_publisher(Odometry, f"{v}/odom", QOS_DATA))
            self.pub_scan.append(self.create_publisher(LaserScan, f"{v}/scan", QOS_DATA))
            self.pub_joint.append(self.create_publisher(JointState, f"{v}/joint_states", QOS_DATA))
        self.pub_goal = self.create_publisher(PoseStamped, "leader/goal", QOS_LATCHED)
        self.pub_expected = self.create_publisher(PoseArray, "formation/expected", QOS_DATA)
        self.pub_markers = self.create_publisher(MarkerArray, "world/markers", QOS_LATCHED)
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", QOS_DATA)
        self.pub_status = self.create_publisher(String, "sim/status", QOS_LATCHED)
        self.m_goal, self.m_expected, self.m_clock, self.m_status = PoseStamped(), PoseArray(), ClockMsg(), String()
        self.m_markers = None
        for i, v in enumerate(self.vessels):
            self.subs.append(self.create_subscription(JointState, f"{v}/cmd", lambda m, i=i: self._on_cmd(i, m), QOS_DATA))
        self.srv_reset = self.create_service(Trigger, "reset", self._on_reset)

        # topic names as resolved (namespace applied), for the bag and the log
        self.t_odom = [p.topic_name for p in self.pub_odom]
        self.t_scan = [p.topic_name for p in self.pub_scan]
        self.t_joint = [p.topic_name for p in self.pub_joint]
        self.t_cmd = [s.topic_name for s in self.subs]
        self.t_goal, self.t_expected = self.pub_goal.topic_name, self.pub_expected.topic_name
        self.t_markers, self.t_clock, self.t_status = (self.pub_markers.topic_name, self.pub_clock.topic_name,
                                                       self.pub_status.topic_name)

        self.recorder = None
        if cfg["record"]:
            self.recorder = self._open_recorder(cfg["record"])

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.poll_timer = None
        if self.lockstep:
            self.timer = self.create_timer(cfg["lockstep_timeout_s"], self._on_timeout, clock=steady)
            self.poll_timer = self.create_timer(REPUBLISH_S, self._on_poll, clock=steady)
        else:
            self.timer = self.create_timer(1.0 / cfg["rate_hz"], self._on_tick, clock=steady)
        self.timeout_s = cfg["lockstep_timeout_s"]
        self._slack = 0.05 * self.timeout_s

        self.get_logger().info(
            f"scenario '{self.scenario.name}' ({self.scenario.source}), {V} vessels {self.vessels}, mode {self.mode}"
            + (f" (timeout {self.timeout_s:g} s)" if self.lockstep else f" at {cfg['rate_hz']:g} Hz")
            + f", seed {self.seed}, disturbance '{self.disturbance or self.scenario.disturbance}'"
            + (f", recording to {self.recorder.path}" if self.recorder else ""))
        self._start_episode(first=True)

    # ------------------------------------------------------------------ parameters
    def _read_parameters(self) -> dict:
        cfg = {}
        for name, (default, descr, bounds) in PARAMETERS.items():
            try:
                value = self.declare_parameter(name, default, descr).value
            except ParameterException as exc:
                raise SimConfigError(f"parameter '{name}': {exc}") from None
            if isinstance(default, float):  # accept integers for doubles (rate_hz:=20)
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise SimConfigError(f"parameter '{name}' must be a number, got {value!r} ({type(value).__name__})")
                value = float(value)
            if bounds is not None and not (math.isfinite(value) and bounds[0] <= value <= bounds[1]):
                raise SimConfigError(f"parameter '{name}' = {value!r} is out of range [{bounds[0]}, {bounds[1]}]")
            cfg[name] = value
        for name, choices in (("mode", MODES), ("dead_agent_policy", POLICIES), ("disturbance", DISTURBANCES)):
            if cfg[name] not in choices:
                raise SimConfigError(f"parameter '{name}' = {cfg[name]!r} is not one of {list(choices)}")
        if cfg["disturbance"]:
            try:
                DisturbanceParams.from_file(set_name=cfg["disturbance"])
            except Exception as exc:
                raise SimConfigError(f"parameter 'disturbance' = {cfg['disturbance']!r}: {exc}") from None
        try:
            cfg["_scenario"] = load_scenario(cfg["scenario"])
        except Exception as exc:
            raise SimConfigError(f"parameter 'scenario' = {cfg['scenario']!r}: {exc}") from None
        if cfg["record"]:
            p = Path(cfg["record"]).expanduser()
            if p.exists():
                raise SimConfigError(f"parameter 'record' = {cfg['record']!r}: the directory exists already; "
                                     "a recording never overwrites, give a new directory")
            if not p.parent.is_dir():
                raise SimConfigError(f"parameter 'record' = {cfg['record']!r}: parent directory {str(p.parent)!r} "
                                     "does not exist")
        return cfg

    def _make_world(self, seed: int) -> World:
        try:
            w = World(self.scenario, 1, with_followers=True, disturbance=self.disturbance, seed=int(seed))
            # the episode's own generator, as `usv-formation evaluate --seed S` draws its episode S:
            # seed S over DDS is the same arena as seed S in-process
            w.reset(seeds=np.array([int(seed)]))
            return w
        except Exception as exc:
            raise SimConfigError(f"cannot build the world of scenario '{self.scenario.name}' (parameters 'scenario', "
                                 f"'disturbance', 'seed'): {exc}") from None

    def _open_recorder(self, path: str):
        from .bag_writer import BagRecorder  # noqa: PLC0415 - rosbags only when recording

        topics = {}
        for i in range(self.n_vessels):
            topics[self.t_odom[i]] = Odometry
            topics[self.t_scan[i]] = LaserScan
            topics[self.t_joint[i]] = JointState
            topics[self.t_cmd[i]] = JointState
        topics.update({self.t_goal: PoseStamped, self.t_expected: PoseArray, self.t_markers: MarkerArray,
                       self.t_clock: ClockMsg, self.t_status: String})
        try:
            return BagRecorder(Path(path).expanduser(), topics, latched=[self.t_goal, self.t_markers, self.t_status])
        except Exception as exc:
            raise SimConfigError(f"parameter 'record' = {path!r}: {exc}") from None

    # ------------------------------------------------------------------ publishing
    def _send(self, pub, msg, topic: str, record: bool = True) -> None:
        rec = self.recorder
        if rec is not None and record:
            data = serialize_message(msg)
            pub.publish(data)
            rec.write(topic, data, self.now_ns)
        else:
            pub.publish(msg)

    def _publish_observation(self, record: bool = True) -> None:
        w = self.world
        o = w.obs
        stamp = self.stamp
        self._last_pub = time.monotonic()
        eta, nu, rudder, rate = w.vessels.eta[0], w.vessels.nu[0], w.vessels.rudder[0], self._rudder_rate
        self._send(self.pub_clock, cv.clock_msg(stamp, out=self.m_clock), self.t_clock, record)
        lscan, fscan = o["leader_scan"][0], o.get("follower_scan")
        for i in range(self.n_vessels):
            v = self.vessels[i]
            self._send(self.pub_odom[i], cv.odom_msg(stamp, v, eta[i], nu[i], out=self.m_odom[i]), self.t_odom[i], record)
            ranges = lscan if i == 0 else fscan[0, i - 1]
            self._send(self.pub_scan[i], cv.scan_msg(stamp, v, ranges, out=self.m_scan[i]), self.t_scan[i], record)
            self._send(self.pub_joint[i], cv.joint_state_msg(stamp, v, rudder[i], rate[i], out=self.m_joint[i]),
                       self.t_joint[i], record)
        self._send(self.pub_goal, cv.goal_msg(stamp, w.goal[0], out=self.m_goal), self.t_goal, record)
        if w.n_followers:
            self._send(self.pub_expected, cv.expected_msg(stamp, o["expected"][0], float(o["chi"][0]),
                                                          out=self.m_expected), self.t_expected, record)
        if self.has_motion and self.k > 0:
            cv.update_markers(self.m_markers, stamp, w)
            self._send(self.pub_markers, self.m_markers, self.t_markers, record)
        self._publish_status(record)

    def status(self) -> dict:
        return {
            "step": self.k, "total_steps": self.total_steps, "t": float(self.world.t[0]),
            "clock": self.now_ns / _NS, "stamp_ns": self.now_ns, "episode": self.episode, "seed": self.seed,
            "scenario": self.scenario.name, "mode": self.mode, "outcome": self.outcome,
            "misses": dict(zip(self.vessels, self.misses)),
            "dead": [v for v, c in zip(self.vessels, self.consecutive) if c >= self.dead_after],
            "rejected": self.n_rejected, "stale": self.n_stale, "clamped": self.n_clamped,
            "waiting_for_agents": self.waiting, "step_ms": round(self.step_ms, 3),
            # which vessels are in collision now (a trainer puts eq. 22's penalty on the right one)
            "collided": [v for v, c in zip(self.vessels, self.world.obs["collided"][0]) if c],
        }

    def _publish_status(self, record: bool = True) -> None:
        self.m_status.data = json.dumps(self.status(), separators=(",", ":"))
        self._send(self.pub_status, self.m_status, self.t_status, record)

    # ------------------------------------------------------------------ episodes
    def _start_episode(self, first: bool = False) -> None:
        if not first:
            self.ignore_ns = self.now_ns
            self.origin_ns = self.now_ns + self.dt_ns
            self.world = self._make_world(self.seed)
        self._rudder_rate[:] = 0.0
        self.k = 0
        self.outcome = OUTCOME_RUNNING
        self.leader_reached = bool(self.world.obs["leader_goal_distance"][0] < self.scenario.goal_radius)
        self._set_clock()
        self.m_markers = cv.markers_msg(self.stamp, self.world)
        self._send(self.pub_markers, self.m_markers, self.t_markers)
        self._publish_observation()
        self._arm()

    def _set_clock(self) -> None:
        self.now_ns = self.origin_ns + self.k * self.dt_ns
        self.stamp = cv.stamp_from_ns(self.now_ns)

    def _arm(self) -> None:
        """Open the current step for answers (lockstep) and restart the timeout."""
        answered = self.answered
        for i in range(self.n_vessels):
            answered[i] = False
        if self.lockstep:
            self._deadline = time.monotonic() + self.timeout_s
            self.timer.reset()

    def _next_episode(self) -> None:
        self.seed += 1
        self.episode += 1
        self._start_episode()

    def _finish(self, reason: str) -> None:
        self.done = True
        self.exit_reason = reason
        self.timer.cancel()
        if self.poll_timer is not None:
            self.poll_timer.cancel()

    # ------------------------------------------------------------------ stepping
    def _fallback(self, i: int):
        return (0.0, 0.0) if self.policy_stop else self.last_valid[i]

    def _advance(self) -> None:
        """Step the engine once with the commands gathered, publish, check the episode."""
        rud, spd = self._rud[0], self._spd[0]
        for i in range(self.n_vessels):
            if self.lockstep:
                use_cmd = self.answered[i] and self.valid[i]
            else:
                use_cmd = self.valid[i] and not (self.policy_stop and self.consecutive[i] >= self.dead_after)
            r, s = self.cmd[i] if use_cmd else self._fallback(i)
            rud[i] = r
            spd[i] = s
        w = self.world
        t0 = time.perf_counter()
        prev = w.vessels.rudder[0].copy()
        w.step(self._rud, self._spd)
        np.subtract(w.vessels.rudder[0], prev, out=self._rudder_rate)
        self._rudder_rate /= w.dt
        self.k += 1
        self.total_steps += 1
        self._set_clock()
        self.outcome = self._check_outcome()
        ended = self.outcome != OUTCOME_RUNNING
        self._publish_observation()
        self.step_ms = (time.perf_counter() - t0) * 1e3  # engine + publishing; the next status reports it
        if ended and self.stop_at_episode_end:
            self.get_logger().info(f"episode {self.episode} ended: {self.outcome} at t = {w.t[0]:.1f} s; stopping")
            self._finish(self.outcome)
        elif self.max_steps and self.total_steps >= self.max_steps:
            self.get_logger().info(f"max_steps = {self.max_steps} reached; stopping")
            self._finish("max_steps")
        elif ended:
            self.get_logger().info(f"episode {self.episode} ended: {self.outcome} at t = {w.t[0]:.1f} s; "
                                   f"next episode with seed {self.seed + 1}")
            self._next_episode()
        else:
            self._arm()

    def _check_outcome(self) -> str:
        o, w = self.world.obs, self.world
        if o["leader_goal_distance"][0] < self.scenario.goal_radius:
            self.leader_reached = True
        if o["collided"][0].any():
            return "collision"
        formed = True if not w.n_followers else bool((o["follower_error"][0] < self.max_error).all())
        if self.leader_reached and formed:
            return "success"
        if w.t[0] >= self.scenario.duration - 1e-9:
            return "timeout"
        return OUTCOME_RUNNING

    # ------------------------------------------------------------------ callbacks
    def _warn(self, vessel: str, kind: str, text: str) -> None:
        now = time.monotonic()
        entry = self._warned.get((vessel, kind))
        if entry is None or now - entry[0] >= _WARN_INTERVAL_S:
            extra = f" ({entry[1]} more like it since the last warning)" if entry and entry[1] else ""
            self.get_logger().warning(f"{vessel}: {text}{extra}")
            self._warned[(vessel, kind)] = [now, 0]
        else:
            entry[1] += 1

    def _on_cmd(self, i: int, msg: JointState) -> None:
        if self.done:
            return
        rec = self.recorder
        if rec is not None:
            rec.write(self.t_cmd[i], msg, self.now_ns)
        st = msg.header.stamp
        stamp_ns = st.sec * _NS + st.nanosec
        if self.lockstep and stamp_ns != self.now_ns:
            if stamp_ns != self.ignore_ns:
                self.n_stale += 1
                self._warn(self.vessels[i], "stale", f"ignored a command stamped {stamp_ns / _NS:.3f} s: the "
                           f"current observation is stamped {self.now_ns / _NS:.3f} s (stale commands: {self.n_stale})")
            return
        if not self.lockstep:
            if stamp_ns < self.last_cmd_ns[i]:
                self.n_stale += 1
                self._warn(self.vessels[i], "stale", f"ignored a command stamped {stamp_ns / _NS:.3f} s, older "
                           f"than its previous one ({self.last_cmd_ns[i] / _NS:.3f} s)")
                return
            self.last_cmd_ns[i] = stamp_ns
        try:
            r, s = cv.parse_cmd(msg)
            ok = True
        except cv.CommandError as exc:
            ok = False
            self.n_rejected += 1
            self._warn(self.vessels[i], "rejected", f"rejected command: {exc} (rejected commands: {self.n_rejected})")
        if ok:
            rc = min(max(r, -self.rudder_max), self.rudder_max)
            sc = min(max(s, self.speed_min), self.speed_max)
            if rc != r or sc != s:
                self.n_clamped += 1
                self._warn(self.vessels[i], "clamped",
                           f"command out of range clamped: rudder {r!r} rad -> {rc:.6f} "
                           f"(limit +-{self.rudder_max:.6f} rad = +-{math.degrees(self.rudder_max):.0f} deg), "
                           f"speed {s!r} m/s -> {sc:g} (range [{self.speed_min:g}, {self.speed_max:g}] m/s)")
            c = self.cmd[i]
            c[0] = rc
            c[1] = sc
            lv = self.last_valid[i]
            lv[0] = rc
            lv[1] = sc
        if not self.lockstep:
            if ok:
                self.valid[i] = True
            self.fresh[i] = True
            return
        # lockstep: an answer to the current observation (a rejected one counts, with the fallback command)
        self.valid[i] = ok
        self.answered[i] = True
        if self.consecutive[i] >= self.dead_after:
            self.get_logger().info(f"{self.vessels[i]} answers again after {self.consecutive[i]} missed steps")
        self.consecutive[i] = 0
        answered, consecutive, dead = self.answered, self.consecutive, self.dead_after
        for j in range(self.n_vessels):
            if not answered[j] and consecutive[j] < dead:
                return
        self._step_lockstep()

    def _step_lockstep(self) -> None:
        self.waiting = False
        for j in range(self.n_vessels):
            if not self.answered[j]:
                self.misses[j] += 1
                self.consecutive[j] += 1
        self._advance()

    def _on_timeout(self) -> None:
        if self.done or time.monotonic() < self._deadline - self._slack:
            return  # reset after it became ready: not due
        anyone = any(self.answered)
        start_gate = self.total_steps == 0 and self._start_waits < self.dead_after
        if not anyone or start_gate:
            # nobody is driving, or the run's first step still lacks agents that may be starting:
            # do not advance; publish the observation again for late joiners
            if anyone:
                self._start_waits += 1
            self.waiting = True
            self._publish_observation(record=False)
            self._deadline = time.monotonic() + self.timeout_s
            return
        newly = [v for j, v in enumerate(self.vessels)
                 if not self.answered[j] and self.consecutive[j] + 1 == self.dead_after]
        if newly:
            self.get_logger().warning(f"{newly} missed {self.dead_after} steps in a row: no longer waited for "
                                      f"until they answer again (dead_agent_policy '{self.cfg['dead_agent_policy']}')")
        self._step_lockstep()

    def _on_poll(self) -> None:
        """Lockstep: republish the observation while no agent has answered it (or, at the run's
        first observation, while some have not), so that agents that start late get it soon."""
        if self.done:
            return
        answered = self.answered
        if all(answered) or (any(answered) and self.total_steps > 0):
            return
        if time.monotonic() - self._last_pub < REPUBLISH_S * 0.9:
            return
        self.waiting = not any(answered)
        self._publish_observation(record=False)

    def _on_tick(self) -> None:
        if self.done:
            return
        for j in range(self.n_vessels):
            if self.fresh[j]:
                self.consecutive[j] = 0
                self.fresh[j] = False
            else:
                self.misses[j] += 1
                self.consecutive[j] += 1
        self._advance()

    def _on_reset(self, request, response):
        if self.done:
            response.success = False
            response.message = "the simulation is shutting down"
            return response
        self.get_logger().info(f"reset requested: episode {self.episode + 1} with seed {self.seed + 1}")
        self._next_episode()
        response.success = True
        response.message = f"episode {self.episode} started with seed {self.seed}"
        return response

    # ------------------------------------------------------------------ shutdown
    def linger(self, timeout_s: float = 1.0) -> None:
        """Give subscribers a moment to receive the last (latched) status before the node goes."""
        try:
            self.pub_status.wait_for_all_acked(Duration(seconds=timeout_s))
        except Exception:  # pragma: no cover - best effort
            pass

    def close(self) -> None:
        """Stop the timer and close the recording (idempotent)."""
        self.done = True
        try:
            self.timer.cancel()
            if self.poll_timer is not None:
                self.poll_timer.cancel()
        except Exception:  # pragma: no cover
            pass
        if self.recorder is not None:
            self.recorder.close()
            self.get_logger().info(f"recording closed: {self.recorder.path} "
                                   f"({sum(self.recorder.counts.values())} messages)")


_stop = StopRequest()


def main(args=None) -> int:
    """Console script ``sim_node``; returns the exit status (0 clean, 2 bad parameters)."""
    # Own SIGINT/SIGTERM handlers that only set a flag: the loop then ends, the bag is closed
    # and metadata.yaml written; no KeyboardInterrupt can land in the middle of a bag write.
    single_numba_thread()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    old = _stop.install()
    node = None
    code = 0
    try:
        node = SimNode()
        _stop.guard = node.create_guard_condition(lambda: None)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not node.done and not _stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=0.25)
        if node.done and node.exit_reason:
            node.linger()
    except SimConfigError as exc:
        msg = f"sim_node: error: {exc}"
        print(msg, file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        _stop.guard = None
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
        _stop.restore(old)
    return code


if __name__ == "__main__":
    sys.exit(main())
