"""Bare rclpy lockstep: the transport floor under ``sim_node`` in lockstep mode.

Two roles, each run as its own process by ``bench/ros_lockstep.py`` (or by hand):

    python bench/bare_lockstep_agents.py sim    --vessels 7 --rounds 2000 --executor single
    python bench/bare_lockstep_agents.py agents --vessels 7 --ids 0 1 2 3 4 5 6 --executor single

*sim*: per round k and per vessel it publishes a ``sensor_msgs/LaserScan`` (24 ranges) and a
``nav_msgs/Odometry``, both stamped with round k's time (k x 0.5 s), on ``<vessel>/scan`` and
``<vessel>/odom``, then waits until every vessel answered on ``<vessel>/cmd`` with a
``sensor_msgs/JointState`` (``name: [rudder, surge]``) whose ``header.stamp`` equals round
k's stamp; then it publishes round k+1. No physics, no lidar, no conversion beyond setting
stamps: what is left is rclpy, the executor and Fast DDS. After ``--warmup`` rounds it times
``--rounds`` rounds and prints one line ``RESULT {json}``.

*agents*: one node per vessel id given (one process for all of them, or one process per
vessel); a node answers as soon as it holds both the scan and the odom of the same stamp.

``--topology ours`` (both roles) gives the lockstep the topics of ours: the sim also publishes a
``geometry_msgs/PoseStamped`` on ``leader/goal`` per round, before the rest; the leader waits for
its goal, scan and odom of one stamp, and each follower also takes ``leader/odom`` and waits for
its scan, its odom and the leader's odom of one stamp. That is 21 deliveries a round against
the plain 14 (ours has 22: the benchmark's observer takes ``sim/status``), with the same trivial
answer: the floor of our nodes' topic design, without their work.

Vessel names follow the topic contract: id 0 is ``leader``, id i >= 1 is ``follower_<i>``.
QoS on every topic: reliable, keep-last depth 10, volatile (the project nodes' sensor/command
QoS). The sim resends a round that got no complete answer within ``--timeout`` s and counts
it as a miss (a lost message under reliable QoS would otherwise stall the lockstep).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import JointState, LaserScan  # noqa: E402

from _ros_procs import make_executor  # noqa: E402

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
CONTROL_PERIOD = 0.5
N_BEAMS = 24


def vessel_name(i: int) -> str:
    return "leader" if i == 0 else f"follower_{i}"


def stamp_of(k: int):
    from builtin_interfaces.msg import Time

    ns = int(round(k * CONTROL_PERIOD * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class BareSim(Node):
    def __init__(self, n_vessels: int, rounds: int, warmup: int, timeout: float, topology: str = "bare"):
        super().__init__("bare_sim")
        self.goal_pub = self.create_publisher(PoseStamped, "leader/goal", QOS) if topology == "ours" else None
        self.goal = PoseStamped()
        self.goal.header.frame_id = "map"
        self.goal.pose.position.x = 200.0
        self.goal.pose.orientation.w = 1.0
        self.names = [vessel_name(i) for i in range(n_vessels)]
        self.n = n_vessels
        self.rounds, self.warmup, self.timeout = rounds, warmup, timeout
        self.scan_pubs = [self.create_publisher(LaserScan, f"{v}/scan", QOS) for v in self.names]
        self.odom_pubs = [self.create_publisher(Odometry, f"{v}/odom", QOS) for v in self.names]
        self.cmd_subs = [self.create_subscription(JointState, f"{v}/cmd", self._make_cb(i), QOS)
                         for i, v in enumerate(self.names)]
        self.scans, self.odoms = [], []
        for i, v in enumerate(self.names):
            s = LaserScan()
            s.header.frame_id = f"{v}/base_link"
            s.angle_min, s.angle_increment = 0.0, 2 * math.pi / N_BEAMS
            s.angle_max = s.angle_min + (N_BEAMS - 1) * s.angle_increment
            s.range_min, s.range_max = 0.0, 60.0
            s.ranges = [60.0] * N_BEAMS
            self.scans.append(s)
            o = Odometry()
            o.header.frame_id = "map"
            o.child_frame_id = f"{v}/base_link"
            o.pose.pose.position.x = 20.0 * i
            o.pose.pose.orientation.w = 1.0
            o.twist.twist.linear.x = 3.0
            self.odoms.append(o)
        self.k = -1
        self.stamp = None
        self.answered = [False] * n_vessels
        self.n_answered = 0
        self.misses = 0
        self.stale = 0
        self.done = False
        self.t_start = None
        self.t_end = None
        self.t_round = None
        self.round_s: list[float] = []
        self.last_progress = time.monotonic()
        self.watchdog = self.create_timer(max(0.05, timeout / 4), self._watchdog)

    def ready(self) -> bool:
        # with --topology ours the leader's odom has the leader and every follower as readers
        odom_readers = [self.n if (self.goal_pub is not None and i == 0) else 1 for i in range(self.n)]
        return (all(p.get_subscription_count() > 0 for p in self.scan_pubs)
                and all(p.get_subscription_count() >= m for p, m in zip(self.odom_pubs, odom_readers))
                and (self.goal_pub is None or self.goal_pub.get_subscription_count() > 0)
                and all(s.get_publisher_count() > 0 for s in self.cmd_subs))

    def _publish_round(self) -> None:
        stamp = self.stamp
        if self.goal_pub is not None:  # first, as our sim sends it
            self.goal.header.stamp = stamp
            self.goal_pub.publish(self.goal)
        for i in range(self.n):
            s, o = self.scans[i], self.odoms[i]
            s.header.stamp = stamp
            o.header.stamp = stamp
            self.scan_pubs[i].publish(s)
            self.odom_pubs[i].publish(o)

    def start_round(self, k: int) -> None:
        self.k = k
        self.stamp = stamp_of(k)
        self.answered = [False] * self.n
        self.n_answered = 0
        now = time.perf_counter()
        if k == self.warmup:
            self.t_start = now
            print("TIMED", flush=True)  # bench/ros_lockstep.py takes its CPU baseline here
        elif k > self.warmup:
            self.round_s.append(now - self.t_round)
        self.t_round = now
        if k == self.warmup + self.rounds:
            self.t_end = now
            self.done = True
            return
        self.last_progress = time.monotonic()
        self._publish_round()

    def _make_cb(self, i: int):
        def cb(msg: JointState) -> None:
            st = msg.header.stamp
            if self.stamp is None or st.sec != self.stamp.sec or st.nanosec != self.stamp.nanosec:
                self.stale += 1
                return
            if self.answered[i]:
                return
            self.answered[i] = True
            self.n_answered += 1
            if self.n_answered == self.n and not self.done:
                self.start_round(self.k + 1)
        return cb

    def _watchdog(self) -> None:
        if self.done or self.stamp is None:
            return
        if time.monotonic() - self.last_progress > self.timeout:
            self.misses += 1
            self.last_progress = time.monotonic()
            self._publish_round()

    def result(self) -> dict:
        secs = self.t_end - self.t_start
        rs = sorted(self.round_s)

        def q(p):
            return rs[min(len(rs) - 1, int(p * len(rs)))] * 1e3 if rs else None
        return {"rounds": self.rounds, "seconds": secs, "rounds_per_s": self.rounds / secs,
                "round_ms_p50": q(0.5), "round_ms_p99": q(0.99), "round_ms_max": rs[-1] * 1e3 if rs else None,
                "misses": self.misses, "stale_answers": self.stale, "vessels": self.n}


class BareAgent(Node):
    def __init__(self, i: int, topology: str = "bare"):
        super().__init__(f"bare_agent_{i}")
        v = vessel_name(i)
        self.pub = self.create_publisher(JointState, f"{v}/cmd", QOS)
        self.create_subscription(LaserScan, f"{v}/scan", self._on_scan, QOS)
        self.create_subscription(Odometry, f"{v}/odom", self._on_odom, QOS)
        self.scan_stamp = None
        self.odom_stamp = None
        # the third message of --topology ours: the leader's goal, or a follower's leader/odom
        self.third_stamp = None
        if topology == "ours":
            if i == 0:
                self.create_subscription(PoseStamped, "leader/goal", self._on_third, QOS)
            else:
                self.create_subscription(Odometry, "leader/odom", self._on_third, QOS)
        self.needs_third = topology == "ours"
        self.answered = None
        self.cmd = JointState()
        self.cmd.name = ["rudder", "surge"]
        self.cmd.position = [0.05, 0.0]
        self.cmd.velocity = [0.0, 3.0]
        self.cmd.effort = []

    @staticmethod
    def _key(st):
        return (st.sec, st.nanosec)

    def _on_scan(self, msg: LaserScan) -> None:
        self.scan_stamp = self._key(msg.header.stamp)
        self._maybe_answer(msg.header.stamp)

    def _on_odom(self, msg: Odometry) -> None:
        self.odom_stamp = self._key(msg.header.stamp)
        self._maybe_answer(msg.header.stamp)

    def _on_third(self, msg) -> None:
        self.third_stamp = self._key(msg.header.stamp)
        self._maybe_answer(msg.header.stamp)

    def _maybe_answer(self, stamp) -> None:
        if (self.scan_stamp == self.odom_stamp and self.scan_stamp != self.answered
                and (not self.needs_third or self.third_stamp == self.scan_stamp)):
            # "policy": a trivial function of the observation, as cheap as possible
            self.cmd.header.stamp = stamp
            self.pub.publish(self.cmd)
            self.answered = self.scan_stamp


def run_sim(args) -> int:
    rclpy.init()
    node = BareSim(args.vessels, args.rounds, args.warmup, args.timeout, args.topology)
    ex = make_executor(args.executor)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + args.discovery_timeout
        while not node.ready():
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                print("RESULT " + json.dumps({"error": "agents not discovered"}), flush=True)
                return 2
        # every match seen from the sim's side; give the reverse direction a moment too
        t_settle = time.monotonic() + 0.5
        while time.monotonic() < t_settle:
            ex.spin_once(timeout_sec=0.05)
        node.start_round(0)
        deadline = time.monotonic() + args.run_timeout
        while not node.done:
            ex.spin_once(timeout_sec=0.1)
            if time.monotonic() > deadline:
                print("RESULT " + json.dumps({"error": f"run timeout at round {node.k}"}), flush=True)
                return 3
        res = node.result()
        res["executor"] = args.executor
        print("RESULT " + json.dumps(res), flush=True)
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        try:
            ex.shutdown()
        except Exception:  # noqa: BLE001
            pass
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def run_agents(args) -> int:
    rclpy.init()
    nodes = [BareAgent(i, args.topology) for i in args.ids]
    ex = make_executor(args.executor)
    for n in nodes:
        ex.add_node(n)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.5)
    except KeyboardInterrupt:
        pass
    except Exception as e:  # noqa: BLE001 - ExternalShutdownException on SIGINT
        if type(e).__name__ != "ExternalShutdownException":
            raise
    finally:
        try:
            ex.shutdown()
        except Exception:  # noqa: BLE001
            pass
        for n in nodes:
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="role", required=True)
    s = sub.add_parser("sim")
    s.add_argument("--vessels", type=int, default=7)
    s.add_argument("--rounds", type=int, default=2000)
    s.add_argument("--warmup", type=int, default=100)
    s.add_argument("--timeout", type=float, default=1.0, help="resend a round after this many seconds (a miss)")
    s.add_argument("--discovery-timeout", type=float, default=30.0)
    s.add_argument("--run-timeout", type=float, default=300.0)
    s.add_argument("--executor", choices=("single", "events"), default="single")
    s.add_argument("--topology", choices=("bare", "ours"), default="bare",
                    help="bare: scan and odom per vessel; ours: plus leader/goal and every follower taking leader/odom")
    a = sub.add_parser("agents")
    a.add_argument("--ids", type=int, nargs="+", required=True)
    a.add_argument("--executor", choices=("single", "events"), default="single")
    a.add_argument("--topology", choices=("bare", "ours"), default="bare",
                    help="bare: scan and odom per vessel; ours: plus leader/goal and every follower taking leader/odom")
    args = ap.parse_args(argv)
    return run_sim(args) if args.role == "sim" else run_agents(args)


if __name__ == "__main__":
    sys.exit(main())
