"""``sim_node``: one simulated world (leader, followers, obstacles, target ships) on ROS 2 topics.

A thin adapter over :class:`usv_formation.ros.sim_session.SimSession` (the world,
``n_envs = 1``; parameters and their checks; the lockstep / realtime protocol with its answers,
misses, dead agents and fallbacks; outcomes, episodes and the status: its docstring). It
publishes each vessel's odometry, lidar and actual rudder angle (``<vessel>/joint_states``: the
servo's lagged, rate-limited angle that the learned policies observe, not the commanded one),
the goal, the expected formation, markers, ``/clock`` and a JSON ``sim/status`` every step,
announces each episode once on ``sim/episode`` (JSON, latched; every subscriber has
acknowledged it before the episode's first observation goes out, so a policy node knows the
episode before it sees that observation, without reading the per-step status), takes
``sensor_msgs/JointState`` commands on ``<vessel>/cmd`` and offers the ``reset`` service. Topic
contract, QoS and the lockstep protocol: ``msg_docs/topics.md``. Odometry, scans, rudder states
and the goal are written, and commands read, as their CDR bytes (:mod:`usv_formation.ros.wire`):
the same messages on the wire, without rclpy's Python message objects; the recording gets the
same bytes.

``mode``: ``lockstep`` (default; advance when every active agent has answered the observation
stamped t_k, or at ``lockstep_timeout_s``; at the run's first observation wait for late agents)
or ``realtime`` (``rate_hz`` steps per second of wall time). Commands are clamped to the action
space or rejected (NaN/inf, bad joint names, short arrays) with rate-limited warnings. Sim time
is continuous over episodes; episode ``n`` uses seed ``seed + n - 1``. At an episode's end the
node stops cleanly if ``stop_at_episode_end`` is set, else starts the next one.

Recording (``record`` = a new directory): every topic published and every command received,
with its type, stamped with the sim time at which it was sent or received, into a rosbag2 MCAP
bag (:class:`usv_formation.ros.bag_writer.BagRecorder`), closed (and complete) on shutdown,
SIGINT and SIGTERM. Observations republished while waiting for agents are not recorded again.
A bad parameter: a message naming it and exit status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..core.params import ParameterError
from . import convert as cv
from .node_common import executor_name, make_executor, spin_until
from .shutdown import StopRequest, single_numba_thread
from .sim_session import PARAMETERS, REPUBLISH_S, SimConfigError, SimSession, check_config, check_value
from .wire import CmdWire, GoalWire, OdomWire, RudderWire, ScanWire

# QoS: observations and commands reliable (a lost observation would cost a lockstep timeout);
# goal, markers and status latched (transient local, last sample kept for late joiners).
QOS_DATA = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
ANNOUNCE_WAIT_S = 0.5  # s, longest wait for every subscriber to acknowledge an episode announcement
_TYPES = {str: ParameterType.PARAMETER_STRING, bool: ParameterType.PARAMETER_BOOL,
          int: ParameterType.PARAMETER_INTEGER, float: ParameterType.PARAMETER_DOUBLE}


def descriptor(name: str) -> ParameterDescriptor:
    """The read-only descriptor of a :data:`~usv_formation.ros.sim_session.PARAMETERS` entry."""
    default, text, bounds, choices = PARAMETERS[name]
    constraints = "one of: " + ", ".join(c or "''" for c in choices) if choices else ""
    d = ParameterDescriptor(description=text, type=_TYPES[type(default)], read_only=True,
                            dynamic_typing=isinstance(default, float),  # rate_hz:=20 is a double
                            additional_constraints=constraints)
    if bounds is not None and isinstance(default, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
    elif bounds is not None:
        d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
    return d


class SimNode(Node):
    """One simulated world on ROS 2 topics (see the module docstring); ``self.sim`` is its session."""

    def __init__(self, node_name: str = "sim_node", **kwargs):
        super().__init__(node_name, **kwargs)
        self.recorder = None
        self.cfg = cfg = check_config({name: self._declare(name) for name in PARAMETERS})
        self.sim = sim = SimSession(cfg, self, cv.vessel_names)
        self.vessels, V = sim.vessels, sim.n_vessels
        self.has_motion = cv.markers_have_motion(sim.world)

        # the per-step messages written as their bytes (usv_formation.ros.wire): rclpy's conversion
        # of Python message objects was most of the sim's publishing CPU
        self.w_odom = [OdomWire(v) for v in self.vessels]
        self.w_scan = [ScanWire(v) for v in self.vessels]
        self.w_joint = [RudderWire(v) for v in self.vessels]
        self.w_cmd = CmdWire()
        self.w_goal = GoalWire()
        self.m_expected, self.m_clock, self.m_status = PoseArray(), ClockMsg(), String()
        self.m_markers = None
        pub = self.create_publisher
        self.pub_odom = [pub(Odometry, f"{v}/odom", QOS_DATA) for v in self.vessels]
        self.pub_scan = [pub(LaserScan, f"{v}/scan", QOS_DATA) for v in self.vessels]
        self.pub_joint = [pub(JointState, f"{v}/joint_states", QOS_DATA) for v in self.vessels]
        self.pub_goal = pub(PoseStamped, "leader/goal", QOS_LATCHED)
        self.pub_expected = pub(PoseArray, "formation/expected", QOS_DATA)
        self.pub_markers = pub(MarkerArray, "world/markers", QOS_LATCHED)
        self.pub_clock = pub(ClockMsg, "/clock", QOS_DATA)
        self.pub_status = pub(String, "sim/status", QOS_LATCHED)
        self.pub_episode = pub(String, "sim/episode", QOS_LATCHED)
        self.m_episode = String()
        self.subs = [self.create_subscription(JointState, f"{v}/cmd", lambda data, i=i: self._on_cmd(i, data),
                                              QOS_DATA, raw=True)
                     for i, v in enumerate(self.vessels)]
        self.srv_reset = self.create_service(Trigger, "reset", self._on_reset)

        # topic names as resolved (namespace applied), for the bag and the log
        self.t_odom = [p.topic_name for p in self.pub_odom]
        self.t_scan = [p.topic_name for p in self.pub_scan]
        self.t_joint = [p.topic_name for p in self.pub_joint]
        self.t_cmd = [s.topic_name for s in self.subs]
        self.t_goal, self.t_expected = self.pub_goal.topic_name, self.pub_expected.topic_name
        self.t_markers, self.t_clock, self.t_status = (self.pub_markers.topic_name, self.pub_clock.topic_name,
                                                       self.pub_status.topic_name)
        self.t_episode = self.pub_episode.topic_name
        # how long an episode announcement may wait for its acknowledgements: a vanished subscriber
        # (a killed agent not yet unmatched) must not hold the world up for longer than a lockstep
        # timeout, and in realtime not for more than half a tick
        self.announce_wait_s = (min(ANNOUNCE_WAIT_S, cfg["lockstep_timeout_s"]) if cfg["mode"] == "lockstep"
                                else min(ANNOUNCE_WAIT_S, 0.5 / cfg["rate_hz"]))
        if cfg["record"]:
            self.recorder = self._open_recorder(cfg["record"])

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.poll_timer = self.pace_timer = None
        if sim.lockstep:
            self.timer = self.create_timer(cfg["lockstep_timeout_s"], sim.timeout, clock=steady)
            self.poll_timer = self.create_timer(REPUBLISH_S, sim.poll, clock=steady)
            if sim.paced:
                self.pace_timer = self.create_timer(1.0 / cfg["max_rate_hz"], sim.pace, clock=steady)
        else:
            self.timer = self.create_timer(1.0 / cfg["rate_hz"], sim.tick, clock=steady)

        self.get_logger().info(
            f"scenario '{sim.scenario.name}' ({sim.scenario.source}), {V} vessels {self.vessels}, mode {sim.mode}"
            + (f" (timeout {sim.timeout_s:g} s" + (f", at most {cfg['max_rate_hz']:g} Hz)" if sim.paced else ")")
               if sim.lockstep else f" at {cfg['rate_hz']:g} Hz")
            + f", seed {sim.seed}, disturbance '{sim.disturbance or sim.scenario.disturbance}'"
            + (f", recording to {self.recorder.path}" if self.recorder else ""))
        sim.start()

    @property
    def done(self) -> bool:
        return self.sim.done

    @property
    def exit_reason(self) -> str:
        return self.sim.exit_reason

    def _declare(self, name: str):
        try:
            value = self.declare_parameter(name, PARAMETERS[name][0], descriptor(name)).value
        except ParameterException as exc:
            raise SimConfigError(f"parameter '{name}': {exc}") from None
        return check_value(name, value)

    def _open_recorder(self, path: str):
        from .bag_writer import BagRecorder  # noqa: PLC0415 - rosbags only when recording

        topics = {}
        for i in range(self.sim.n_vessels):
            topics.update({self.t_odom[i]: Odometry, self.t_scan[i]: LaserScan, self.t_joint[i]: JointState,
                           self.t_cmd[i]: JointState})
        topics.update({self.t_goal: PoseStamped, self.t_expected: PoseArray, self.t_markers: MarkerArray,
                       self.t_clock: ClockMsg, self.t_status: String, self.t_episode: String})
        try:
            return BagRecorder(Path(path).expanduser(), topics,
                               latched=[self.t_goal, self.t_markers, self.t_status, self.t_episode])
        except Exception as exc:
            raise SimConfigError(f"parameter 'record' = {path!r}: {exc}") from None

    # ------------------------------------------------------------------ the session's io
    def _send(self, pub, msg, topic: str, record: bool = True) -> None:
        """Publish ``msg`` (a message object, or its CDR bytes from :mod:`usv_formation.ros.wire`) and
        record it; a message object is serialised once, for both."""
        rec = self.recorder
        if rec is not None and record:
            data = msg if isinstance(msg, bytes) else serialize_message(msg)
            pub.publish(data)
            rec.write(topic, data, self.sim.now_ns)
        else:
            pub.publish(msg)

    def _wanted(self, pub, record: bool) -> bool:
        """Build and send a volatile data topic only for the recording or a matched reader: a sample
        nobody holds is lost anyway (a reader that matches later gets the next one), and converting a
        message costs more than sending it (a run with LOS and F-ORCA nodes reads no joint_states,
        nobody reads /clock unless use_sim_time)."""
        return (record and self.recorder is not None) or pub.get_subscription_count() > 0

    def publish_observation(self, record: bool = True) -> None:
        sim = self.sim
        w = sim.world
        o = w.obs
        stamp = cv.stamp_from_ns(sim.now_ns)
        sec, nsec = stamp.sec, stamp.nanosec
        eta, nu, rudder, rate = w.vessels.eta[0], w.vessels.nu[0], w.vessels.rudder[0], sim.rudder_rate
        wanted = self._wanted
        if wanted(self.pub_clock, record):
            self._send(self.pub_clock, cv.clock_msg(stamp, out=self.m_clock), self.t_clock, record)
        # the goal first: leader_node joins it with the leader's odom and scan, so sent last it held
        # the leader's answer back until every other message was out; sent first, the leader acts
        # while the followers' messages go out
        self._send(self.pub_goal, self.w_goal.write(sec, nsec, w.goal[0]), self.t_goal, record)
        lscan, fscan = o["leader_scan"][0], o.get("follower_scan")
        for i, v in enumerate(self.vessels):
            if wanted(self.pub_odom[i], record):
                self._send(self.pub_odom[i], self.w_odom[i].write(sec, nsec, eta[i], nu[i]), self.t_odom[i],
                                 record)
            if wanted(self.pub_scan[i], record):
                ranges = lscan if i == 0 else fscan[0, i - 1]
                self._send(self.pub_scan[i], self.w_scan[i].write(sec, nsec, ranges), self.t_scan[i], record)
            if wanted(self.pub_joint[i], record):
                self._send(self.pub_joint[i], self.w_joint[i].write(sec, nsec, rudder[i], rate[i]),
                                 self.t_joint[i], record)
        if w.n_followers and wanted(self.pub_expected, record):
            self._send(self.pub_expected, cv.expected_msg(stamp, o["expected"][0], float(o["chi"][0]),
                                                          out=self.m_expected), self.t_expected, record)
        # moving markers every step, but only for a recording or a subscriber: nobody else needs them,
        # and building + converting the MarkerArray is the costliest message of a step. A viewer that
        # subscribes later gets the latched sample, then this step's on the next one
        if self.has_motion and sim.k > 0 and ((record and self.recorder is not None)
                                               or self.pub_markers.get_subscription_count() > 0):
            cv.update_markers(self.m_markers, stamp, w)
            self._send(self.pub_markers, self.m_markers, self.t_markers, record)
        self.m_status.data = json.dumps(sim.status(), separators=(",", ":"))
        self._send(self.pub_status, self.m_status, self.t_status, record)

    def publish_markers(self) -> None:
        self.m_markers = cv.markers_msg(cv.stamp_from_ns(self.sim.now_ns), self.sim.world)
        self._send(self.pub_markers, self.m_markers, self.t_markers)

    def announce_episode(self, info: dict) -> None:
        """``sim/episode`` before the episode's first observation; wait (at most ``announce_wait_s``)
        until every subscriber has it. Acknowledged means its reader holds the sample, queued for
        its executor ahead of anything that arrives later (the observation), so no policy node
        answers an episode's first observation with the previous episode's memory."""
        self.m_episode.data = json.dumps(info, separators=(",", ":"))
        self._send(self.pub_episode, self.m_episode, self.t_episode)
        if self.pub_episode.get_subscription_count() == 0:
            return
        try:
            acked = self.pub_episode.wait_for_all_acked(Duration(nanoseconds=int(self.announce_wait_s * 1e9)))
        except Exception:  # pragma: no cover - best effort; the observation goes out regardless
            acked = False
        if not acked:
            self.get_logger().warning(
                f"sim/episode {info['episode']} not acknowledged by every subscriber within "
                f"{self.announce_wait_s:g} s (an agent slow or gone): it may answer the episode's first "
                "observation before it knows of the new episode", throttle_duration_sec=10.0)

    def rearm_timer(self) -> None:
        self.timer.reset()

    def stop_timers(self) -> None:
        self.timer.cancel()
        for t in (self.poll_timer, self.pace_timer):
            if t is not None:
                t.cancel()

    def log(self, level: str, text: str) -> None:
        if level == "warning":  # one call site per severity: rclpy refuses a site that changes it
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    # ------------------------------------------------------------------ callbacks
    def _on_cmd(self, i: int, data: bytes) -> None:
        if self.sim.done:
            return
        if self.recorder is not None:
            self.recorder.write(self.t_cmd[i], data, self.sim.now_ns)
        reading = self.w_cmd.read(data)
        self.sim.command(i, reading.key, reading.command)

    def _on_reset(self, request, response):
        response.success, response.message = self.sim.reset()
        return response

    # ------------------------------------------------------------------ shutdown
    def linger(self, timeout_s: float = 1.0) -> None:
        """Give subscribers a moment to receive the last (latched) status before the node goes."""
        try:
            self.pub_status.wait_for_all_acked(Duration(seconds=timeout_s))
        except Exception:  # pragma: no cover - best effort
            pass

    def close(self) -> None:
        """Stop the timers and close the recording (idempotent)."""
        self.sim.done = True
        try:
            self.stop_timers()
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
    # The flag is seen after the spin_once that is running (at most SPIN_TIMEOUT_S while idle).
    single_numba_thread()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    old = _stop.install()
    node = executor = None
    code = 0
    try:
        executor_name()
        node = SimNode()
        executor = make_executor(node.context)
        executor.add_node(node)
        spin_until(executor, lambda: node.done or _stop.requested)
        if node.done and node.exit_reason:
            node.linger()
    except (SimConfigError, ParameterError) as exc:
        print(f"sim_node: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
        _stop.restore(old)
    return code


if __name__ == "__main__":
    sys.exit(main())
