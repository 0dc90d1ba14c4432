"""``leader_node``: the virtual leader's decision maker as a ROS 2 node (decentralised).

A thin adapter: messages in (as :mod:`usv_formation.ros.wire` readings), senses out
(:func:`usv_formation.ros.senses.leader_senses_from_readings`),
the leader policy of :mod:`usv_formation.policies.leaders` called for this one vessel, the
command published. The policy is the same class that ``usv-formation evaluate`` and the
formation task run on the engine, on the same senses (:mod:`usv_formation.core.senses`)::

    subscribes  leader/odom  (nav_msgs/Odometry)       own pose (map) and body velocity
                leader/scan  (sensor_msgs/LaserScan)   own lidar, 24 beams
                leader/goal  (geometry_msgs/PoseStamped)
                leader/joint_states (sensor_msgs/JointState)  actual rudder angle; only for
                                                        policies that observe it (learned ones)
    publishes   leader/cmd   (sensor_msgs/JointState)  [rudder, surge], stamped with the
                                                        stamp of the observation it answers
    optional    sim/episode  (std_msgs/String, JSON)   the sim's episode announcements
                sim/status   (std_msgs/String, JSON)   a per-step status (only with status_topic)

An observation is the ``odom`` and ``scan`` (and, for the learned policies, the ``joint_states``)
with the same ``header.stamp`` (the sim stamps all observations of step k with t_k; in lockstep
it waits for the ``cmd`` stamped t_k), gathered by stamp in whatever order DDS delivers them.
Once a ``sim/episode`` announcement has been seen (``sim_node`` announces each episode, and
waits until this node has the announcement, before the episode's first observation; it
publishes odom, scan and goal stamped t_k for every observation), the goal of the same stamp is
joined too, so that the answer to the first observation of an episode already knows that
episode's goal, and its number from the announcement. With ``status_topic`` set, a per-step
status of the same stamp is joined as well (a sim that has no announcements). Without either
(a trainer, a test) the latest goal counts. Each observation is answered once; a repeated one (the sim republishes while it
waits) gets the same command again without stepping the policy. The policy is reset (a new
episode) when the sim's episode number changes, when the stamps go backwards (a replayed or
restarted stream) or when a goal at a new position arrives.

Parameters:

- ``policy`` (string, ``gppo``): from :data:`usv_formation.policies.LEADER_POLICIES`: ``los``
  (line-of-sight waypoint guidance), ``apf``, ``dwa`` (the classical collision-avoidance
  baselines; they steer for the goal, not along a waypoint path), ``gppo`` (the trained G-PPO
  leader: GRU memory carried between steps and cleared at a new episode, speed range
  [0, ``speed_limit``], slowing down within ``slow_down_distance`` of the goal, a hold (rudder
  0, the speed ramped down to 0 at ``hold_decel``) once within ``goal_radius`` of it), ``sac``, ``ddpg`` (the stable-baselines3
  leaders, driven as ``gppo`` is). An unknown name is refused, listing the known ones.
- the policy's options (its class's ``options``): ``model`` (learned policies; default the
  shipped ``usv_formation/models/gppo_leader.pt``, ``sac_leader.zip`` or ``ddpg_leader.zip``;
  a missing file or sidecar stops the node, exit status 2, naming the parameter and the path),
  ``speed_limit`` (learned policies; m/s, default ``cruise_speed``), ``hold_decel`` (learned
  policies; m/s^2, default 0.3, ``inf`` stops at once), ``baseline_params``
  (``apf``, ``dwa``: parameter file, default the shipped ``params/baselines.yaml``).
- ``scenario`` (string, optional): scenario name or file; gives the leader's waypoint path,
  its goal until a ``leader/goal`` arrives, and the defaults of ``cruise_speed``,
  ``goal_radius``, ``control_period``. Without it the leader steers straight for the goal; a
  goal that is not the scenario's drops the path too.
- ``cruise_speed`` (m/s, scenario's or 4.0), ``goal_radius`` (m, scenario's or 10.0),
  ``acceptance_radius`` (m, 15.0), ``slow_down_distance`` (m, 30.0), ``control_period`` (s,
  scenario's or 0.5; DWA's dynamic window spans one period).
- ``vessel_params``, ``formation_params`` (files, default the shipped ``params/vessel.yaml``
  and ``params/formation.yaml``): action limits and steering gains.
- ``episode_topic`` (string, ``sim/episode``; empty: none): the sim's episode announcements.
- ``status_topic`` (string, ``''``: none): a per-step JSON status (``stamp_ns``, ``episode``) to
  join by stamp, e.g. ``sim/status``.

QoS: observations and commands are reliable, volatile, keep-last 10 (lockstep must not
lose a command); goal, episode and status subscriptions are reliable and transient-local (keep-last
10), matching the sim's latched publishers, so that a goal published once before this node
started still arrives. Odometry, scan, rudder state, goal and command are taken and sent as
their CDR bytes (``raw``; :mod:`usv_formation.ros.wire` reads and writes them): the same
messages on the wire, without rclpy's Python message objects.

Run: ``leader_node --ros-args -p scenario:=triangle_static`` (or ``ros2 run usv_formation
leader_node ...``); a namespace (``-r __ns:=/world1``) prefixes every topic.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from rclpy.node import Node

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import String

from ..core.params import ParameterError
from ..core.senses import LeaderSenses
from ..policies import LEADER_POLICIES, LeaderContext, LeaderPolicy
from .node_common import (CMD_QOS, LATCHED_QOS, OBS_QOS, EpisodeAnnouncements, EpisodeTracker, ObservationMatcher,
                          declare, join_sensed, load_common_params, load_scenario_param, make_policy, parse_status,
                          run_node)
from .senses import leader_senses_from_readings
from .wire import CmdWire, GoalWire, OdomWire, RudderWire, ScanWire

__all__ = ["LeaderNode", "make_leader_policy", "main"]


def make_leader_policy(name: str, ctx: LeaderContext | None, node: Node | None = None, **options) -> LeaderPolicy:
    """The registered leader policy ``name`` for one vessel, as
    :func:`usv_formation.ros.node_common.make_policy` builds it."""
    return make_policy(LEADER_POLICIES, name, ctx, node, **options)


def _same_goal(a, b) -> bool:
    """``np.allclose(a, b, atol=1e-6)`` on two (x, y) goals with plain floats: numpy's version costs
    more per step than the LOS policy itself."""
    return all(abs(float(x) - float(y)) <= 1e-6 + 1e-5 * abs(float(y)) for x, y in zip(a, b))


class LeaderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("leader_node", **kwargs)
        policy_name = declare(self, "policy", "gppo", str, f"leader policy, one of {LEADER_POLICIES.names()}")
        if policy_name not in LEADER_POLICIES:  # before loading anything else: fail fast and clearly
            make_leader_policy(policy_name, None)
        self.scenario = sc = load_scenario_param(self)
        vp, fp = load_common_params(self)
        cruise = declare(self, "cruise_speed", float(sc.cruise_speed) if sc else 4.0, float, "m/s")
        goal_radius = declare(self, "goal_radius", float(sc.goal_radius) if sc else 10.0, float, "m")
        acceptance = declare(self, "acceptance_radius", 15.0, float, "m; waypoint switching")
        slow = declare(self, "slow_down_distance", 30.0, float, "m; speed falls off within it of the goal")
        dt = declare(self, "control_period", float(sc.control_period) if sc else 0.5, float,
                     "s; the sim's step (DWA's dynamic window spans one period)")
        if not 0.0 <= cruise <= vp.action_speed_max:
            raise ParameterError(f"parameter 'cruise_speed' must be in [0, {vp.action_speed_max}] m/s, got {cruise}")
        for pname, val in (("goal_radius", goal_radius), ("acceptance_radius", acceptance),
                           ("slow_down_distance", slow), ("control_period", dt)):
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"parameter {pname!r} must be a number > 0, got {val}")
        if getattr(LEADER_POLICIES.get(policy_name), "model_file", ""):  # a learned policy
            import torch  # noqa: PLC0415

            torch.set_num_threads(1)  # one small network per step: threads only add latency
        self.policy = make_leader_policy(policy_name, LeaderContext(fp, vp, float(dt), sc), self, cruise_speed=cruise,
                                         goal_radius=goal_radius, acceptance_radius=acceptance,
                                         slow_down_distance=slow)
        self.policy_name = policy_name
        episode_topic = declare(self, "episode_topic", "sim/episode", str,
                                "the sim's episode announcements (JSON: episode, stamp_ns); empty: not used")
        status_topic = declare(self, "status_topic", "", str,
                               "a per-step JSON status (episode number, stamp_ns) to join by stamp; empty: not used")
        self.goal: np.ndarray | None = np.asarray(sc.leader_goal, dtype=float).copy() if sc and sc.random is None else None
        self.latest_goal: np.ndarray | None = None
        self.matcher = ObservationMatcher(["odom", "scan"] + (["joint_states"] if self.policy.needs_rudder else []))
        self.episodes = EpisodeTracker()
        self.announced = EpisodeAnnouncements()
        self._received: dict[str, int] = {}  # messages per source
        self.last_answer: tuple[int, float, float] | None = None
        self.last_senses: LeaderSenses | None = None
        self.n_answered = 0
        self.n_resets = 0
        self._waiting: tuple[int, dict] | None = None  # a complete observation waiting for a goal

        self.cmd_pub = self.create_publisher(JointState, "leader/cmd", CMD_QOS)
        self.cmd_wire = CmdWire()
        if episode_topic:  # first: a SingleThreadedExecutor serves subscriptions in creation order
            self.create_subscription(String, episode_topic, self._on_episode, LATCHED_QOS)
        goal_wire = GoalWire()
        self.create_subscription(PoseStamped, "leader/goal", lambda data: self._on_goal(goal_wire.read(data)),
                                 LATCHED_QOS, raw=True)
        if status_topic:
            self.create_subscription(String, status_topic, self._on_status, LATCHED_QOS)
        # the per-step messages as their bytes (raw), read by usv_formation.ros.wire: rclpy's
        # conversion to Python objects was the largest part of a node's CPU per step
        sensed = [("odom", Odometry, "leader/odom", OdomWire("leader")), ("scan", LaserScan, "leader/scan",
                                                                           ScanWire("leader"))]
        if self.policy.needs_rudder:
            sensed.append(("joint_states", JointState, "leader/joint_states", RudderWire("leader")))
        for source, mtype, topic, reader in sensed:
            self.create_subscription(mtype, topic, lambda data, s=source, r=reader: self._on_obs(s, r.read(data)),
                                     OBS_QOS, raw=True)
        self.get_logger().info(
            f"leader_node: policy {policy_name!r}, scenario {sc.name if sc else None!r}, "
            f"cruise {cruise} m/s, goal radius {goal_radius} m"
            + ("" if self.goal is None else f", goal {self.goal.tolist()} (until leader/goal says otherwise)"))

    # -------------------------------------------------------------- callbacks
    def _reset(self, why: str) -> None:
        self.policy.reset()
        self.last_answer = None
        self.n_resets += 1
        self.get_logger().info(f"new episode ({why}): policy reset")

    def _on_goal(self, goal) -> None:
        xy = goal.xy
        if not np.all(np.isfinite(xy)):
            self.get_logger().warning(f"ignoring a non-finite goal {xy.tolist()}")
            return
        self.latest_goal = xy
        done = self.matcher.add("goal", goal.key, xy)
        if done is not None:
            self._answer(*done)
        elif self._waiting is not None:
            key, obs = self._waiting
            self._waiting = None
            self._answer(key, obs)

    def _on_episode(self, msg) -> None:
        if self.announced.add(msg) is not None:
            # this sim publishes, per observation, odom, scan and goal with one stamp: join the goal
            self.matcher.require("goal")

    def _on_status(self, msg) -> None:
        parsed = parse_status(msg)
        if parsed is None:
            return
        if "status" not in self.matcher.required:
            # this sim publishes, per observation, odom, scan, goal and status with one stamp: join all
            self.matcher.require("status")
            self.matcher.require("goal")
        done = self.matcher.add("status", *parsed)
        if done is not None:
            self._answer(*done)

    def _on_obs(self, source: str, reading) -> None:
        done = join_sensed(self, source, reading, "leader")
        if done is not None:
            self._answer(*done)

    def _answer(self, key: int, msgs: dict) -> None:
        odom, scan = msgs["odom"], msgs["scan"]
        if self.last_answer is not None and self.last_answer[0] == key:  # a repeated observation
            self._publish(odom, self.last_answer[1], self.last_answer[2])
            return
        goal = msgs.get("goal", self.latest_goal)
        if goal is None and self.goal is None:
            self._waiting = (key, msgs)
            self.get_logger().warning("observation without a goal yet (no scenario, no leader/goal): waiting",
                                      throttle_duration_sec=5.0)
            return
        t = odom.t
        why = self.episodes.update(t, self.announced.at(key) if self.announced else msgs.get("status"))
        if goal is not None:
            if self.goal is not None and why is None and not _same_goal(self.goal, goal):
                why = f"new goal {np.round(goal, 3).tolist()}"
            self.goal = np.asarray(goal, dtype=float)
        if why is not None:
            self._reset(why)
        try:
            self.last_senses = senses = leader_senses_from_readings(odom, scan, self.goal, msgs.get("joint_states"))
            rudder, speed = (float(x) for x in self.policy.act(senses)[0])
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
    sys.exit(run_node(LeaderNode, "leader_node", args))


if __name__ == "__main__":
    main()
