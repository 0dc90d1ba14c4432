"""``trainer_node``: G-PPO / (MHA-)MAPPO training on rollouts collected over ROS 2 topics.

A thin adapter around :class:`usv_formation.learn.topic_rollouts.TopicRollouts` (learners, rewards, episodes,
checkpoints, parameters: its docstring, and ``msg_docs/topics.md``, "trainer_node"). Per sim namespace it
subscribes ``sim/status``, ``leader/goal``, each vessel's ``odom``, ``scan``, ``joint_states`` (and
``formation/expected`` for the followers' algorithms), joins them by stamp, turns them into senses
(:mod:`usv_formation.ros.senses`), answers with one ``<vessel>/cmd`` per vessel stamped like the observation and
calls the sim's ``reset`` service. It publishes ``trainer/checkpoint`` after each save; ``record``: a rosbag2
MCAP bag of every message received and sent (wall-clock stamps), closed on exit, SIGINT and SIGTERM. A bad
parameter: exit status 2. Run: ``trainer_node --ros-args -p algorithm:=gppo -p "namespaces:=[/w1,/w2]" -p out:=x.pt``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..core.params import ParameterError
from ..core.scenario import load_scenario
from ..core.vessel import VesselParams
from ..core.world import FormationParams
from ..learn.topic_rollouts import (PARAMETERS, SimRollout, Step, TopicRollouts, TrainerConfigError, check_config,
                                    stack_followers)
from . import convert
from .node_common import (CHECKPOINT_QOS, CMD_QOS, LATCHED_QOS, OBS_QOS, ObservationMatcher, declare, executor_name,
                          make_executor, parse_status, spin_until, stamp_key)
from .senses import follower_senses_from_readings, leader_senses_from_readings
from .wire import CmdWire, GoalWire, OdomWire, RudderWire, ScanWire
from .shutdown import StopRequest, single_numba_thread

CHECKPOINT_TOPIC = "trainer/checkpoint"
RESEND_AFTER_S = 3.0  # a repeated observation is answered again this long after the answer went out


class _Link:
    """One sim's ROS side: the stamp matcher, topics, command publishers, reset client."""

    def __init__(self, ns: str):
        self.prefix = "" if ns == "/" else ns
        self.matcher: ObservationMatcher | None = None
        self.topics: dict[str, str] = {}  # matcher source -> topic
        self.cmd_pubs: dict = {}
        self.reset_client = None
        self.joint_seen: set[str] = set()
        self.warned_no_joint = False
        self.last_sent = 0.0
        self.sent_unmatched = True  # an answer may have gone out before the sim's subscription was matched

    def topic(self, name: str) -> str:
        return f"{self.prefix}/{name}"


class TrainerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("trainer_node", **kwargs)
        raw = {name: declare(self, name, default, kind, text) for name, default, kind, text in PARAMETERS}
        self.cfg = cfg = check_config(raw)
        self.pub_ckpt = self.create_publisher(String, CHECKPOINT_TOPIC, CHECKPOINT_QOS)
        self.t_ckpt = self.pub_ckpt.topic_name
        self.recorder = None
        self.cmd_wire = CmdWire()
        self._record_topics: dict = {}
        self.ro = TopicRollouts(cfg, self, VesselParams.from_file(), FormationParams.from_file())
        self.links = [_Link(s.ns) for s in self.ro.sims]
        if cfg["_scenario"] is not None:  # the learner first (seconds of loading), then the topics: no backlog
            for sim in self.ro.sims:
                self.links[sim.index].matcher = ObservationMatcher(self.ro.describe(sim, cfg["_scenario"]))
            self.ro.make_learner()
            for sim in self.ro.sims:
                self._connect(sim)
            self._open_recorder()
        for sim, link in zip(self.ro.sims, self.links):
            self.create_subscription(String, link.topic("sim/status"), lambda m, s=sim: self._on_status(s, m),
                                     LATCHED_QOS)
        self.get_logger().info(
            f"trainer_node: {cfg['algorithm']} over {len(self.ro.sims)} sim(s) {cfg['namespaces']}, rollout "
            f"{cfg['rollout_steps']} steps per sim, total_steps {cfg['total_steps'] or 'unlimited'}, seed {cfg['seed']}, "
            f"checkpoint {self.ro.out}" + (f", recording to {cfg['record']}" if cfg["record"] else "") + (
                "" if cfg["_scenario"] is not None else "; waiting for each sim's sim/status to learn its scenario"))

    def _connect(self, sim: SimRollout) -> None:
        """Subscriptions, command publishers and the reset client of one sim."""
        link = self.links[sim.index]
        t = link.topic
        self._record_topics[t("sim/status")] = String
        # the per-step messages raw, read by usv_formation.ros.wire (None: typed)
        subs = [(PoseStamped, "goal", t("leader/goal"), LATCHED_QOS, GoalWire())]
        if sim.n_followers:
            subs.append((PoseArray, "expected", t("formation/expected"), OBS_QOS, None))
        for v in sim.vessels:
            subs += [(mtype, f"{src}:{v}", t(f"{v}/{kind}"), OBS_QOS, reader) for kind, src, mtype, reader in
                     (("odom", "odom", Odometry, OdomWire(v)), ("scan", "scan", LaserScan, ScanWire(v)),
                      ("joint_states", "joint", JointState, RudderWire(v)))]
            link.cmd_pubs[v] = self.create_publisher(JointState, t(f"{v}/cmd"), CMD_QOS)
            self._record_topics[link.cmd_pubs[v].topic_name] = JointState
        for mtype, src, topic, qos, reader in subs:
            link.topics[src] = topic
            self._record_topics[topic] = mtype
            if reader is None:
                self.create_subscription(mtype, topic, lambda m, s=sim, src=src: self._on_msg(
                    s, src, m, m, stamp_key(m.header.stamp)), qos)
            else:
                self.create_subscription(mtype, topic, lambda data, s=sim, src=src, r=reader: self._on_raw(
                    s, src, data, r), qos, raw=True)
        link.reset_client = self.create_client(Trigger, t("reset"))
        self.get_logger().info(f"{sim.ns}: scenario {sim.scenario.name!r}, vessels {sim.vessels}")

    def _open_recorder(self) -> None:
        if not self.cfg["record"]:
            return
        from .bag_writer import BagRecorder  # noqa: PLC0415 - rosbags only when recording

        topics = dict(self._record_topics, **{self.t_ckpt: String})
        latched = [t for t in topics if t.endswith("/sim/status") or t.endswith("/leader/goal") or t == self.t_ckpt]
        try:
            self.recorder = BagRecorder(Path(self.cfg["record"]).expanduser(), topics, latched=latched)
        except Exception as exc:
            raise TrainerConfigError(f"parameter 'record' = {self.cfg['record']!r}: {exc}") from None

    def _rudder(self, sim: SimRollout, msgs: dict, vessel: str) -> float:
        m, link = msgs.get(f"joint:{vessel}"), self.links[sim.index]
        if m is None and not link.warned_no_joint:
            link.warned_no_joint = True
            self.log("warning", f"{sim.ns}: no {vessel}/joint_states for this observation: the rudder feature reads "
                                "0 until the sim publishes it")
        if m is None:
            return 0.0
        if m.error is not None:
            self.log("warning", f"{sim.ns}: {vessel}/joint_states: {m.error}; rudder read as 0", 5.0)
            return 0.0
        return float(m.rudder)

    def _step(self, sim: SimRollout, key: int, msgs: dict) -> Step:
        lead = msgs["odom:leader"]
        ls = leader_senses_from_readings(lead, msgs["scan:leader"], msgs["goal"].xy, None)
        ls.rudder[0] = self._rudder(sim, msgs, "leader")
        fs = None
        if sim.n_followers:
            fs = stack_followers([follower_senses_from_readings(msgs[f"odom:{v}"], msgs[f"scan:{v}"], lead, None)
                                  for v in sim.vessels[1:]])
            fs.rudder[0] = [self._rudder(sim, msgs, v) for v in sim.vessels[1:]]
        expected = convert.expected_to_array(msgs["expected"])[:sim.n_followers] if "expected" in msgs else None
        # the leader's odometry reading stands for the stamp: publish() writes its sec, nanosec
        return Step(key, lead, msgs["status"], ls, fs, expected)

    def _record(self, topic: str, msg) -> None:
        """Record a message object or its bytes."""
        if self.recorder is not None and topic in self.recorder.topics:
            self.recorder.write(topic, msg if isinstance(msg, bytes) else serialize_message(msg), time.time_ns())

    def _on_status(self, sim: SimRollout, msg: String) -> None:
        if self.ro.done:
            return
        self._record(self.links[sim.index].topic("sim/status"), msg)
        parsed = parse_status(msg)
        if parsed is None:
            return
        key, info = parsed
        if sim.scenario is None:
            name, sc = info.get("scenario"), None
            try:
                sc = load_scenario(name)
                self.links[sim.index].matcher = ObservationMatcher(self.ro.describe(sim, sc))
                self._connect(sim)
                if all(s.scenario is not None for s in self.ro.sims):
                    self.ro.make_learner()
                    self._open_recorder()
            except Exception as exc:
                self.log("error", f"cannot train on the sims' scenario: {exc}" if sc is not None else
                         f"{sim.ns}: cannot load the scenario {name!r} that sim/status names ({exc}); give parameter "
                         "'scenario'")
                return self.ro.finish("bad scenario", 1)
        self._add(sim, "status", key, info)

    def _on_raw(self, sim: SimRollout, source: str, data: bytes, reader) -> None:
        if self.ro.done:
            return
        reading = reader.read(data)
        self._on_msg(sim, source, data, reading, reading.key)

    def _on_msg(self, sim: SimRollout, source: str, received, msg, key: int) -> None:
        """``received``: what came (bytes or a message), recorded as it is; ``msg``: what the step reads."""
        if self.ro.done:
            return
        link = self.links[sim.index]
        self._record(link.topics[source], received)
        if source.startswith("joint:") and source not in link.joint_seen:
            link.joint_seen.add(source)
            link.matcher.require(source)
        self._add(sim, source, key, msg)

    def _add(self, sim: SimRollout, source: str, key: int, msg) -> None:
        matcher = self.links[sim.index].matcher
        done = None if matcher is None else matcher.add(source, key, msg)
        if done is None or self.ro.learner is None:
            return
        try:
            step = self._step(sim, *done)
        except ValueError as exc:  # unanswered: the sim counts a miss
            self.log("warning", f"{sim.ns}: observation not used: {exc}", 5.0)
            return
        self.ro.observe(sim, step)

    # ------------------------------------------------------------------ what the rollouts ask of the node
    def publish(self, sim: SimRollout, stamp, cmds: dict) -> None:
        link = self.links[sim.index]
        if link.sent_unmatched:  # until every command publisher has met the sim's subscriber
            link.sent_unmatched = any(link.cmd_pubs[v].get_subscription_count() == 0 for v in cmds)
        for v, (rudder, speed) in cmds.items():
            data = self.cmd_wire.write(stamp.sec, stamp.nanosec, float(rudder), float(speed))
            link.cmd_pubs[v].publish(data)
            self._record(link.cmd_pubs[v].topic_name, data)
            sim.commands += 1
        link.last_sent = time.monotonic()

    def resend(self, sim: SimRollout, stamp, cmds: dict) -> None:
        """Only if the answer may not have reached the sim (no subscriber yet, or long ago), else it counts it stale."""
        link = self.links[sim.index]
        if link.sent_unmatched or time.monotonic() - link.last_sent >= RESEND_AFTER_S:
            self.publish(sim, stamp, cmds)

    def request_reset(self, sim: SimRollout) -> bool:
        client = self.links[sim.index].reset_client
        if not client.service_is_ready():
            return False
        client.call_async(Trigger.Request()).add_done_callback(lambda fut, s=sim: self._on_reset_done(s, fut))
        return True

    def _on_reset_done(self, sim: SimRollout, fut) -> None:
        try:
            res = fut.result()
            if not res.success:
                self.ro.reset_failed(sim, res.message)
        except Exception as exc:  # pragma: no cover - service gone
            self.ro.reset_failed(sim, str(exc))

    def checkpoint_saved(self, info: dict) -> None:
        m = String(data=json.dumps(info))
        self.pub_ckpt.publish(m)
        self._record(self.t_ckpt, m)
        self.get_logger().info(f"checkpoint saved: {info['path']} ({info['steps']} steps); published on {self.t_ckpt}")

    def log(self, level: str, text: str, throttle: float = 0.0) -> None:
        # one call site per severity: rclpy refuses a call site whose severity changes between calls
        kw = {"throttle_duration_sec": throttle} if throttle else {}
        if level == "warning":
            self.get_logger().warning(text, **kw)
        else:
            self.get_logger().info(text, **kw)

    def close(self) -> None:
        """Save what was learned, write the summary, close the recording (idempotent)."""
        try:
            self.ro.close()
        finally:
            try:
                self.pub_ckpt.wait_for_all_acked(Duration(seconds=1.0))
            except Exception:  # pragma: no cover - best effort
                pass
            if self.recorder is not None:
                self.recorder.close()
                self.get_logger().info(f"recording closed: {self.recorder.path} "
                                       f"({sum(self.recorder.counts.values())} messages)")
                self.recorder = None


_stop = StopRequest()


def main(args=None) -> int:
    """Console script ``trainer_node``; returns the exit status (0 clean, 2 bad parameters)."""
    single_numba_thread()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    old = _stop.install()
    node, code, executor = None, 0, None
    try:
        executor_name()
        node = TrainerNode()
        executor = make_executor(node.context)
        executor.add_node(node)
        spin_until(executor, lambda: node.ro.done or _stop.requested, after_each=node.ro.poll)
        if _stop.requested and not node.ro.exit_reason:
            node.ro.exit_reason = "signal"
        code = node.ro.exit_code
    except ParameterError as exc:
        print(f"trainer_node: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            try:
                node.close()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
        _stop.restore(old)
    return code


if __name__ == "__main__":
    sys.exit(main())
