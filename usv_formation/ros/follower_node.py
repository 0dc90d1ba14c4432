"""``follower_node``: one follower's decision maker as a ROS 2 node (decentralised execution).

A thin adapter: messages in, senses out (:mod:`usv_formation.ros.senses`), the policy of
:mod:`usv_formation.policies` called for this one vessel, the command published. The policy is
the same class that ``usv-formation evaluate`` runs on the engine; the senses are the ones the
engine hands it (:mod:`usv_formation.core.senses`)::

    subscribes  follower_<i>/odom  (nav_msgs/Odometry)      own pose (map), body velocity
                follower_<i>/scan  (sensor_msgs/LaserScan)  own lidar, 24 beams, 60 m
                leader/odom        (nav_msgs/Odometry)      the virtual leader's state, broadcast
                follower_<i>/joint_states (sensor_msgs/JointState) own actual rudder angle;
                                                             for the policies that observe it
                follower_<j>/odom, j != i (nav_msgs/Odometry) the other followers' shared
                                                             states; for the policies that use
                                                             them (``needs_fellows``: ``mpc``)
    publishes   follower_<i>/cmd   (sensor_msgs/JointState) [rudder, surge], stamped with the
                                                             stamp of the observation it answers

An observation is the three messages (four with ``joint_states``, and the fellows'
odometry where the policy uses it) with the same ``header.stamp``, gathered in whatever order DDS delivers them; it is answered once (a
repeated one gets the same command again). The experiment's episode counter is not a sense:
it comes from the sim's ``sim/episode`` announcements (``episode_topic``; latched, one per
episode, acknowledged by this node before the episode's first observation is sent), and the
policy is reset when the episode an observation belongs to changes or when the stamps go
backwards (a replayed or restarted stream). With ``status_topic`` set (e.g. ``sim/status``,
for a sim that only publishes a per-step status) the status of the same stamp is joined as
well, as before announcements existed.

Parameters:

- ``follower_id`` (int >= 1, default 1): which follower this node drives.
- ``policy`` (``mha_mappo``): one of the registered follower policies, ``forca`` (F-ORCA on the
  own lidar, :mod:`usv_formation.policies.forca`), ``fapf`` (eqs. 24-25), ``mha_mappo`` /
  ``mappo`` (the trained shared actor, :mod:`usv_formation.policies.followers`).
- ``scenario`` (string): scenario name or file; gives this follower's offset (d_i, theta_i),
  the spacing and the control period. Or ``offset_distance`` (m) and ``offset_angle_deg`` (deg,
  counter-clockwise from the leader's path direction), which override the scenario's.
- ``control_period`` (s, the scenario's or 0.5): ORCA's time step for overlapping discs.
- ``scan_point_radius`` (m, 0.5): radius of the disc around each lidar return.
- the chosen policy's options (its class's ``options``): ``forca``: ``deadlock_bias_deg`` (deg,
  20; 0 disables the tie-break); ``fapf``: ``baseline_params`` (file); ``mha_mappo`` / ``mappo``:
  ``model`` (default the shipped ``usv_formation/models/<policy>_<F>_followers.pt`` for the
  scenario's F followers; a missing file stops the node with exit status 2 and how to train
  it), ``spacing`` (m), ``emergency_distance`` (m; default the model's training value).
- ``formation_params``, ``vessel_params`` (files, default the shipped ones); ``episode_topic``
  (string, ``sim/episode``; empty: none); ``status_topic`` (string, ``''``: none; a per-step
  JSON status to join by stamp, e.g. ``sim/status``).

QoS: reliable, volatile, keep-last 10 for odometry, scans and commands; the episode and
status subscriptions are transient-local like the sim's latched publishers. The per-step
messages are taken and sent as their CDR bytes (``raw``; :mod:`usv_formation.ros.wire` reads
and writes them): the same messages on the wire, without rclpy's Python message objects.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from rclpy.node import Node

from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import String

from ..core.params import ParameterError
from ..core.scenario import Scenario
from ..core.senses import FollowerSenses
from ..policies import FOLLOWER_POLICIES, FollowerContext, FollowerPolicy
from . import convert
from .node_common import (CMD_QOS, LATCHED_QOS, OBS_QOS, EpisodeAnnouncements, EpisodeTracker, ObservationMatcher,
                          declare, join_sensed, load_common_params, load_scenario_param, make_policy, parse_status,
                          run_node)
from .senses import follower_senses_from_readings
from .wire import CmdWire, OdomWire, RudderWire, ScanWire

__all__ = ["FollowerNode", "follower_offset", "make_follower_policy", "main"]


def follower_offset(scenario: Scenario | None, follower_id: int, offset_distance: float = math.nan,
                    offset_angle_deg: float = math.nan) -> tuple[float, float]:
    """(d_i, theta_i) of follower ``follower_id``: explicit values if given, else the scenario's layout."""
    explicit = [not math.isnan(offset_distance), not math.isnan(offset_angle_deg)]
    if any(explicit):
        if not all(explicit):
            missing = "offset_angle_deg" if explicit[0] else "offset_distance"
            raise ParameterError(f"parameter {missing!r} is needed too: give both offset_distance and "
                                 "offset_angle_deg, or neither (then the scenario's layout counts)")
        if not (math.isfinite(offset_distance) and offset_distance >= 0):
            raise ParameterError(f"parameter 'offset_distance' must be a finite number >= 0 m, got {offset_distance}")
        if not math.isfinite(offset_angle_deg):
            raise ParameterError(f"parameter 'offset_angle_deg' must be finite, got {offset_angle_deg}")
        return float(offset_distance), math.radians(offset_angle_deg)
    if scenario is None:
        raise ParameterError("parameter 'scenario' (or 'offset_distance' and 'offset_angle_deg') is needed "
                             "to know this follower's place in the formation")
    if follower_id > scenario.n_followers:
        raise ParameterError(f"parameter 'follower_id' = {follower_id} exceeds the {scenario.n_followers} "
                             f"followers of scenario {scenario.name!r}")
    return float(scenario.offsets_d[follower_id - 1]), float(scenario.offsets_theta[follower_id - 1])


def make_follower_policy(name: str, ctx: FollowerContext, node: Node | None = None, **options) -> FollowerPolicy:
    """The registered follower policy ``name`` for one follower (``ctx`` of that follower alone),
    as :func:`usv_formation.ros.node_common.make_policy` builds it."""
    return make_policy(FOLLOWER_POLICIES, name, ctx, node, **options)


class FollowerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("follower_node", **kwargs)
        fid = declare(self, "follower_id", 1, int, "follower index, 1..F")
        if fid < 1:
            raise ParameterError(f"parameter 'follower_id' must be an integer >= 1, got {fid}")
        policy_name = declare(self, "policy", "mha_mappo", str, f"follower policy, one of {FOLLOWER_POLICIES.names()}")
        if policy_name not in FOLLOWER_POLICIES:  # before loading anything else: fail fast and clearly
            make_follower_policy(policy_name, None)
        sc = load_scenario_param(self)
        od = declare(self, "offset_distance", math.nan, float, "m; with offset_angle_deg overrides the scenario")
        oa = declare(self, "offset_angle_deg", math.nan, float, "deg, counter-clockwise from the path direction")
        offset = follower_offset(sc, fid, od, oa)
        dt = declare(self, "control_period", float(sc.control_period) if sc else 0.5, float, "s")
        if not (math.isfinite(dt) and dt > 0):
            raise ParameterError(f"parameter 'control_period' must be a number > 0 s, got {dt}")
        spr = declare(self, "scan_point_radius", 0.5, float, "m, disc around each lidar return")
        if not (math.isfinite(spr) and spr >= 0):
            raise ParameterError(f"parameter 'scan_point_radius' must be a number >= 0 m, got {spr}")
        vp, fp = load_common_params(self)
        ctx = FollowerContext(np.array([offset[0]]), np.array([offset[1]]), float(sc.spacing) if sc else math.nan,
                              fp, vp, float(dt), float(spr), sc)
        self.follower_id = fid
        self.vessel = v = f"follower_{fid}"
        self.offset = offset
        self.policy = make_follower_policy(policy_name, ctx, self)
        if policy_name in ("mha_mappo", "mappo"):
            import torch  # noqa: PLC0415

            torch.set_num_threads(1)  # one small GRU per step: threads only add latency
        self.policy_name = policy_name
        self._warm_up()
        episode_topic = declare(self, "episode_topic", "sim/episode", str,
                                "the sim's episode announcements (JSON: episode, stamp_ns); empty: not used")
        status_topic = declare(self, "status_topic", "", str,
                               "a per-step JSON status (episode number, stamp_ns) to join by stamp; empty: not used")
        # the formation's shared states: the other followers' odometry (the scenario says how many)
        self.fellow_ids = []
        if getattr(self.policy, "needs_fellows", False):
            if sc is None:
                raise ParameterError(f"parameter 'scenario' is needed for policy {policy_name!r}: it uses the "
                                     "other followers' odometry, and the scenario says how many followers there are")
            self.fellow_ids = [j for j in range(1, sc.n_followers + 1) if j != fid]
        self.matcher = ObservationMatcher(["odom", "scan", "leader"]
                                          + (["joint_states"] if self.policy.needs_rudder else [])
                                          + [f"fellow_{j}" for j in self.fellow_ids])
        self.episodes = EpisodeTracker()
        self.announced = EpisodeAnnouncements()
        self._received: dict[str, int] = {}  # messages per source
        self.last_answer: tuple[int, float, float] | None = None
        self.last_senses: FollowerSenses | None = None
        self.n_answered = 0
        self.cmd_pub = self.create_publisher(JointState, f"{v}/cmd", CMD_QOS)
        self.cmd_wire = CmdWire()
        if episode_topic:  # first: a SingleThreadedExecutor serves subscriptions in creation order
            self.create_subscription(String, episode_topic, self.announced.add, LATCHED_QOS)
        if status_topic:
            self.create_subscription(String, status_topic, self._on_status, LATCHED_QOS)
        # the per-step messages as their bytes (raw), read by usv_formation.ros.wire: rclpy's
        # conversion to Python objects was the largest part of a node's CPU per step
        sensed = [("odom", Odometry, f"{v}/odom", OdomWire(v)), ("scan", LaserScan, f"{v}/scan", ScanWire(v)),
                  ("leader", Odometry, "leader/odom", OdomWire("leader"))]
        if self.policy.needs_rudder:
            sensed.append(("joint_states", JointState, f"{v}/joint_states", RudderWire(v)))
        sensed += [(f"fellow_{j}", Odometry, f"follower_{j}/odom", OdomWire(f"follower_{j}")) for j in self.fellow_ids]
        for source, mtype, topic, reader in sensed:
            self.create_subscription(mtype, topic, lambda data, s=source, r=reader: self._on_obs(s, r.read(data)),
                                     OBS_QOS, raw=True)
        self.get_logger().info(
            f"follower_node {v}: policy {policy_name!r}, offset d = {offset[0]:.2f} m, "
            f"theta = {math.degrees(offset[1]):.1f} deg, scenario {sc.name if sc else None!r}")

    def _warm_up(self) -> None:
        """One call on made-up senses, so that the first real one is not slowed by JIT loading."""
        z = np.zeros((1, 3))
        ranges = np.r_[20.0, np.full(convert.N_BEAMS - 1, 60.0)][None, None]
        self.policy.act(FollowerSenses(np.zeros(1), np.array([[[-10.0, 0.0, 0.0]]]), z[None], np.zeros((1, 1)),
                                       ranges, z, z))
        self.policy.reset()

    def _on_status(self, msg) -> None:
        parsed = parse_status(msg)
        if parsed is None:
            return
        self.matcher.require("status")  # the sim publishes one per observation: join it
        done = self.matcher.add("status", *parsed)
        if done is not None:
            self._answer(*done)

    def _on_obs(self, source: str, reading) -> None:
        done = join_sensed(self, source, reading, self.vessel)
        if done is not None:
            self._answer(*done)

    def _answer(self, key: int, msgs: dict) -> None:
        odom = msgs["odom"]
        if self.last_answer is not None and self.last_answer[0] == key:
            self._publish(odom, *self.last_answer[1:])
            return
        t = odom.t
        why = self.episodes.update(t, self.announced.at(key) if self.announced else msgs.get("status"))
        if why is not None:
            self.policy.reset()
            self.get_logger().info(f"new episode ({why}): policy reset")
        try:
            fellows = [msgs[f"fellow_{j}"] for j in self.fellow_ids] if self.fellow_ids else None
            self.last_senses = senses = follower_senses_from_readings(odom, msgs["scan"], msgs["leader"],
                                                                      msgs.get("joint_states"), fellows)
            rudder, speed = (float(x) for x in self.policy.act(senses)[0, 0])
        except ValueError as exc:  # unanswered: the sim counts a miss and applies its fallback
            self.get_logger().warning(f"observation at t = {t:.3f} s not answered: {exc}", throttle_duration_sec=2.0)
            return
        self.last_answer = (key, rudder, speed)
        self._publish(odom, rudder, speed)

    def _publish(self, odom, rudder: float, speed: float) -> None:
        """The command answering the observation of ``odom``'s stamp."""
        self.cmd_pub.publish(self.cmd_wire.write(odom.sec, odom.nanosec, float(rudder), float(speed)))
        self.n_answered += 1


def main(args=None) -> None:
    sys.exit(run_node(FollowerNode, "follower_node", args))


if __name__ == "__main__":
    main()
