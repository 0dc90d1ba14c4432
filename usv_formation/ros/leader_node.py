"""``leader_node``: the virtual leader's decision maker as a ROS 2 node (decentralised).

It sees what the leader itself senses and answers every observation with a command::

    subscribes  leader/odom  (nav_msgs/Odometry)       own pose (map) and body velocity
                leader/scan  (sensor_msgs/LaserScan)   own lidar, 24 beams
                leader/goal  (geometry_msgs/PoseStamped)
                leader/joint_states (sensor_msgs/JointState)  actual rudder angle; only for
                                                        policies that observe it (learned ones)
    publishes   leader/cmd   (sensor_msgs/JointState)  [rudder, surge], stamped with the
                                                        stamp of the observation it answers

    optional    sim/status   (std_msgs/String, JSON)   the sim's episode number and step stamp

An observation is the ``odom`` and ``scan`` (and, for ``gppo``, the ``joint_states``) with the
same ``header.stamp`` (the sim stamps all observations of step k with t_k; in lockstep it
waits for the ``cmd`` stamped t_k). DDS does not order messages across topics, so they are
gathered by stamp (:class:`ObservationMatcher`) in whatever order they arrive. Once a
``sim/status`` has been seen (``sim_node`` publishes odom, scan, goal and status for every
observation, the status carrying the stamp as ``stamp_ns``), the goal and the status of the
same stamp are joined too, so that the answer to the first observation of an episode already
knows that episode's goal and number. Without a status (a trainer, a test) the latest goal
counts. Each observation is answered once; a repeated one (the sim republishes while it waits)
gets the same command again without stepping the policy.

The policy is reset (a new episode) when the sim's episode number changes (``sim_node`` keeps
its clock running over episodes), when the stamps go backwards (a replayed or restarted
stream) or when a goal at a new position arrives.

Parameters:

- ``policy`` (string, ``gppo``: the shipped G-PPO leader): the decision maker, from :data:`LEADER_POLICIES`:
  ``los``: line-of-sight waypoint guidance (:func:`usv_formation.core.guidance.los_command`);
  ``apf``, ``dwa``: the classical collision-avoidance baselines, artificial potential field and
  dynamic window approach (:func:`usv_formation.core.apf.apf_command`,
  :func:`usv_formation.core.dwa.dwa_command`, the engine's laws on the node's own odometry, scan
  and goal; they steer for the goal, not along a waypoint path; parameters from the file in
  ``baseline_params``, default the shipped ``params/baselines.yaml``; ``dwa`` also reads
  ``control_period``, s, default the scenario's or 0.5);
  ``gppo``: the trained G-PPO leader (:class:`GPPOPolicy`), which behaves as
  :class:`usv_formation.policies.checkpoints.GPPOLeaderController` does in-process: GRU memory
  carried between steps and cleared at a new episode, speed range [0, ``speed_limit``], slowing
  down within ``slow_down_distance`` of the goal, and a hold (rudder 0, speed 0) once within
  ``goal_radius`` of it.
  ``sac``, ``ddpg``: the SAC / DDPG leaders trained with stable-baselines3 (shipped
  ``usv_formation/models/sac_leader.zip``, ``ddpg_leader.zip``), driven as ``gppo`` is (same
  observation, speed range, slow-down and hold).
  Another policy plugs in by subclassing :class:`LeaderPolicy` and registering it with
  :func:`register_leader_policy`; an unknown name is refused, listing the known ones.
- ``model`` (learned policies only; default the shipped ``usv_formation/models/gppo_leader.pt``,
  ``sac_leader.zip`` or ``ddpg_leader.zip``): the
  checkpoint, with its JSON sidecar beside it; a missing file stops the node (exit status 2,
  naming the parameter and the path).
- ``speed_limit`` (learned policies only; m/s, default ``cruise_speed``): top of the speed range.
- ``scenario`` (string, optional): scenario name or file; gives the leader's waypoint path,
  its goal until a ``leader/goal`` arrives, and the defaults of ``cruise_speed``,
  ``goal_radius``. Without it the leader steers straight for the goal. If a goal arrives that
  is not the scenario's, the path is dropped and the leader steers straight for that goal.
- ``cruise_speed`` (m/s, scenario's or 4.0), ``goal_radius`` (m, scenario's or 10.0),
  ``acceptance_radius`` (m, 15.0), ``slow_down_distance`` (m, 30.0).
- ``vessel_params``, ``formation_params`` (file paths, default the shipped
  ``params/vessel.yaml`` and ``params/formation.yaml``): action limits and steering gains.
- ``status_topic`` (string, ``sim/status``; empty: none): where the sim's status comes from.

QoS: observations and commands are reliable, volatile, keep-last 10 (lockstep must not
lose a command); goal and status subscriptions are reliable and transient-local (keep-last
10), matching the sim's latched publishers, so that a goal published once before this node
started still arrives.

Run: ``leader_node --ros-args -p scenario:=triangle_static`` (or ``ros2 run usv_formation
leader_node ...``); a namespace (``-r __ns:=/world1``) prefixes every topic.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import ParameterDescriptor

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import String

from ..core.apf import APFParams, apf_command
from ..core.guidance import SteeringParams, los_command, los_waypoint_index
from ..core.dwa import DWAParams, dwa_command
from ..core.route import RouteTracker, scenario_route
from ..core.params import ParameterError
from ..core.scenario import Scenario, load_scenario
from ..core.vessel import VesselParams
from ..core.world import FormationParams
from . import convert

__all__ = [
    "LEADER_POLICIES",
    "LeaderObservation",
    "LeaderPolicy",
    "LOSPolicy",
    "APFPolicy",
    "DWAPolicy",
    "GPPOPolicy",
    "SACPolicy",
    "DDPGPolicy",
    "LeaderNode",
    "EpisodeTracker",
    "ObservationMatcher",
    "join_sensed",
    "parse_status",
    "PolicyRegistry",
    "declare",
    "make_leader_policy",
    "register_leader_policy",
    "run_node",
    "main",
]

OBS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
CMD_QOS = OBS_QOS
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


# ---------------------------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------------------------

class PolicyRegistry:
    """Named policy classes of one role; :meth:`make` refuses unknown names, listing the known ones."""

    def __init__(self, role: str):
        self.role = role
        self._classes: dict[str, type] = {}

    def register(self, name: str) -> Callable[[type], type]:
        def deco(cls: type) -> type:
            self._classes[name] = cls
            cls.name = name
            return cls
        return deco

    def names(self) -> list[str]:
        return sorted(self._classes)

    def __contains__(self, name: str) -> bool:
        return name in self._classes

    def make(self, name: str, **kwargs):
        if name not in self._classes:
            raise ParameterError(f"parameter 'policy': unknown {self.role} policy {name!r}; allowed: {self.names()}")
        return self._classes[name](**kwargs)


@dataclass
class LeaderObservation:
    """What the leader senses at one step (SI, map frame ENU; body velocity)."""

    t: float  # s, sim time of the observation
    eta: np.ndarray  # (3,) x, y, psi
    nu: np.ndarray  # (3,) u, v, r
    ranges: np.ndarray  # (n_beams,) m, counter-clockwise from the bow
    goal: np.ndarray  # (2,) x, y
    range_max: float = 60.0
    rudder: float = math.nan  # rad, actual rudder angle (leader/joint_states) if the policy asks for it
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_msgs(cls, odom, scan, goal_xy, joint_states=None) -> "LeaderObservation":
        """What ``leader_node`` builds from one step's messages (``joint_states`` optional;
        :class:`ValueError` if it has no finite rudder angle)."""
        eta, nu = convert.odom_to_state(odom)
        obs = cls(t=convert.seconds_from_stamp(odom.header.stamp), eta=np.asarray(eta, dtype=float),
                  nu=np.asarray(nu, dtype=float), ranges=np.asarray(convert.scan_to_ranges(scan), dtype=float),
                  goal=np.array(goal_xy, dtype=float), range_max=float(scan.range_max))
        if joint_states is not None:
            obs.rudder = convert.rudder_from_joint_state(joint_states)
        return obs


class LeaderPolicy:
    """Base class of leader decision makers: :meth:`reset` at a new episode, :meth:`act` per observation.

    Constructors take keyword arguments: ``scenario`` (Scenario or None), ``steering``
    (:class:`SteeringParams`), ``cruise_speed``, ``goal_radius``, ``acceptance_radius``,
    ``slow_down_distance`` and ``node`` (the ROS node, for extra parameters), and should accept
    and ignore the ones they do not need (``**kwargs``).

    A policy that observes the actual rudder angle sets ``needs_rudder = True``: the node then
    also waits for ``leader/joint_states`` of the observation's stamp and fills
    :attr:`LeaderObservation.rudder`.
    """

    name = ""
    needs_rudder = False

    def reset(self) -> None:
        """Forget the episode's state (waypoint index, recurrent state, ...)."""

    def act(self, obs: LeaderObservation) -> tuple[float, float]:
        """``(rudder_rad, speed_mps)`` within the action space."""
        raise NotImplementedError


LEADER_POLICIES = PolicyRegistry("leader")
register_leader_policy = LEADER_POLICIES.register


def make_leader_policy(name: str, **kwargs) -> LeaderPolicy:
    return LEADER_POLICIES.make(name, **kwargs)


@register_leader_policy("los")
class LOSPolicy(LeaderPolicy):
    """Line-of-sight guidance along the scenario's waypoint path (or straight to the goal)."""

    def __init__(self, *, steering: SteeringParams, scenario: Scenario | None = None, cruise_speed: float = 4.0,
                 goal_radius: float = 10.0, acceptance_radius: float = 15.0, slow_down_distance: float = 30.0,
                 **_ignored: Any):
        self.steering = steering
        self.path = None
        if scenario is not None and scenario.random is None:
            self.path = np.asarray(scenario.leader_waypoints, dtype=float)
        self.cruise_speed = float(cruise_speed)
        self.goal_radius = float(goal_radius)
        self.acceptance_radius = float(acceptance_radius)
        self.slow_down_distance = float(slow_down_distance)
        self.wp_index = 0

    def reset(self) -> None:
        self.wp_index = 0

    def waypoints(self, goal: np.ndarray) -> np.ndarray:
        """The path if it ends at ``goal``, else the goal alone."""
        if self.path is not None and np.allclose(self.path[-1], goal, atol=1e-3):
            return self.path
        return np.asarray(goal, dtype=float)[None]

    def act(self, obs: LeaderObservation) -> tuple[float, float]:
        wps = self.waypoints(obs.goal)
        self.wp_index = int(los_waypoint_index(obs.eta[:2], wps, self.wp_index, self.acceptance_radius))
        rudder, speed = los_command(obs.eta, obs.nu, wps[self.wp_index], obs.goal, self.cruise_speed,
                                    self.goal_radius, self.steering, self.slow_down_distance)
        return float(rudder), float(speed)


def _baseline_params(node: Node | None, params_file: str | None, cls):
    """The classical baseline's parameters from the node parameter ``baseline_params`` (a file;
    default the shipped ``params/baselines.yaml``), or from ``params_file`` without a node."""
    if node is not None:
        params_file = declare(node, "baseline_params", "", str,
                              "classical baselines' parameter file (default: shipped params/baselines.yaml)")
    try:
        return cls.from_file(params_file or None)
    except ParameterError as e:
        raise ParameterError(f"parameter 'baseline_params': {e}") from None


@register_leader_policy("apf")
class APFPolicy(LeaderPolicy):
    """Artificial potential field (:func:`usv_formation.core.apf.apf_command`), the engine's
    :class:`~usv_formation.core.apf.APFLeader` law on the node's own odometry, scan and goal.

    Steers for the goal (a scenario's waypoint path is not followed: the method's attraction is
    to the goal). Parameters: section ``apf`` of the file in node parameter ``baseline_params``;
    ``cruise_speed`` and ``goal_radius`` are the node's (default the scenario's, as the engine)."""

    def __init__(self, *, steering: SteeringParams, node: Node | None = None, params_file: str | None = None,
                 cruise_speed: float = 4.0, goal_radius: float = 10.0, **_ignored: Any):
        self.params = _baseline_params(node, params_file, APFParams)
        self.steering = steering
        self.cruise_speed = float(cruise_speed)
        self.goal_radius = float(goal_radius)

    def act(self, obs: LeaderObservation) -> tuple[float, float]:
        rudder, speed = apf_command(obs.eta, obs.nu, obs.ranges, obs.goal, self.cruise_speed, self.goal_radius,
                                    self.params, self.steering, obs.range_max)
        return float(rudder), float(speed)


@register_leader_policy("dwa")
class DWAPolicy(LeaderPolicy):
    """Dynamic window approach (:func:`usv_formation.core.dwa.dwa_command`), the engine's
    :class:`~usv_formation.core.dwa.DWALeader` law on the node's own odometry, scan and goal.

    Steers for the goal (no waypoint path). Parameters: section ``dwa`` of the file in node
    parameter ``baseline_params``, and ``control_period`` (s; default the scenario's, or 0.5): the
    time over which the dynamic window is reachable, the sim's step."""

    def __init__(self, *, steering: SteeringParams, node: Node | None = None, params_file: str | None = None,
                 cruise_speed: float = 4.0, goal_radius: float = 10.0, scenario: Scenario | None = None,
                 control_period: float | None = None, **_ignored: Any):
        self.params = _baseline_params(node, params_file, DWAParams)
        dt = control_period if control_period is not None else (scenario.control_period if scenario else 0.5)
        if node is not None:
            dt = declare(node, "control_period", float(dt), float, "s; DWA's dynamic window spans one period")
        if not (math.isfinite(dt) and dt > 0):
            raise ParameterError(f"parameter 'control_period' must be a number > 0 s, got {dt}")
        if not (math.isfinite(cruise_speed) and cruise_speed > 0):
            raise ParameterError(f"parameter 'cruise_speed' must be > 0 m/s for DWA, got {cruise_speed}")
        self.control_period = float(dt)
        self.steering = steering
        self.cruise_speed = float(cruise_speed)
        self.goal_radius = float(goal_radius)
        self.last_plan: dict | None = None

    def act(self, obs: LeaderObservation) -> tuple[float, float]:
        rudder, speed, self.last_plan = dwa_command(obs.eta, obs.nu, obs.ranges, obs.goal, self.cruise_speed,
                                                    self.goal_radius, self.params, self.steering,
                                                    self.control_period, obs.range_max)
        return float(rudder[0]), float(speed[0])


def _check_model_file(path: str, what: str, hint: str = "") -> Path:
    """The ``model`` parameter's file and its JSON sidecar must exist: else a ParameterError naming both."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise ParameterError(f"parameter 'model': {what} model file {str(p)!r} does not exist{hint}")
    if not p.with_suffix(".json").is_file():
        raise ParameterError(f"parameter 'model': {what} model {str(p)!r} has no JSON sidecar "
                             f"{str(p.with_suffix('.json'))!r} (written next to it by training)")
    return p


@register_leader_policy("gppo")
class GPPOPolicy(LeaderPolicy):
    """The trained G-PPO leader (GRU actor, deterministic: the Gaussian's mean), as
    :class:`usv_formation.policies.checkpoints.GPPOLeaderController` drives it in-process.

    Observation: the leader task's 31 features from odometry, lidar, goal and the *actual*
    rudder angle (:func:`usv_formation.ros.observations.leader_observation_from_state`). The
    GRU memory is carried from one observation to the next and cleared by :meth:`reset` (a new
    episode). The speed range is scaled to [0, ``speed_limit``] (the trained leader at the
    followers' top speed leaves them nothing to catch up with); near the goal the speed is at
    most ``speed_limit * distance / slow_down_distance`` (as the LOS leader slows down), and
    once the leader has come within ``goal_radius`` of the goal it holds (rudder 0, speed 0)
    until the episode ends.

    Node parameters: ``model`` (default the shipped ``usv_formation/models/gppo_leader.pt``;
    its JSON sidecar must lie next to it) and ``speed_limit`` (m/s, default ``cruise_speed``,
    itself the scenario's leader cruise speed; in (0, 5]).
    """

    needs_rudder = True
    what = "G-PPO leader"  # in parameter descriptions and errors
    model_file = "gppo_leader.pt"  # the shipped model in usv_formation/models

    @staticmethod
    def _load_net(path: Path):
        from ..policies.checkpoints import GPPOLeaderNet  # noqa: PLC0415 - torch only when used

        return GPPOLeaderNet(path, n_envs=1)

    def __init__(self, *, node: Node | None = None, model: str | None = None, speed_limit: float | None = None,
                 cruise_speed: float = 4.0, goal_radius: float = 10.0, slow_down_distance: float = 30.0,
                 vessel_params: VesselParams | None = None, scenario: Scenario | None = None,
                 route_lookahead: float = 150.0, **_ignored: Any):
        from ..policies.checkpoints import shipped_model  # noqa: PLC0415 - torch only when used

        vp = vessel_params or VesselParams.from_file()
        default = str(shipped_model(self.model_file))
        if node is not None:
            model = declare(node, "model", default, str,
                            f"{self.what} checkpoint ({Path(self.model_file).suffix} with its .json sidecar)")
            speed_limit = declare(node, "speed_limit", float(cruise_speed), float,
                                  "m/s; the policy's speed range is scaled to [0, speed_limit]")
        path = _check_model_file(model or default, self.what)
        self.speed_limit = float(cruise_speed if speed_limit is None else speed_limit)
        # 0 is allowed: a leader that keeps still (Fig. 10's hexagon forms around a stationary leader)
        if not (math.isfinite(self.speed_limit) and 0.0 <= self.speed_limit <= vp.action_speed_max):
            raise ParameterError(f"parameter 'speed_limit' must be in [0, {vp.action_speed_max}] m/s, "
                                 f"got {self.speed_limit}")
        if node is not None:
            import torch  # noqa: PLC0415

            torch.set_num_threads(1)  # one small GRU per step: threads only add latency
        try:
            self.net = self._load_net(path)
        except Exception as exc:  # a wrong or corrupt checkpoint
            raise ParameterError(f"parameter 'model': cannot load {self.what} model {str(path)!r}: {exc}") from None
        self.model_path = path
        self.goal_scale = float(self.net.meta.get("goal_scale", 250.0))
        self.goal_radius = float(goal_radius)
        self.slow_down_distance = float(slow_down_distance)
        self.rudder_limit = float(vp.action_rudder_max)
        self.rudder_norm = float(vp.rudder_max)
        self.arrived = False
        self.steps = 0  # observations acted on since the last reset
        route = scenario_route(scenario) if scenario is not None else None
        self.route = None if route is None else RouteTracker(route, 1, route_lookahead)
        # warm-up: the first real observation should not pay for torch's lazy initialisation
        self.net.act_unit(np.zeros((1, 31), dtype=np.float32))
        self.reset()

    def reset(self) -> None:
        self.net.reset()
        self.arrived = False
        self.steps = 0
        if self.route is not None:
            self.route.reset()

    def observed_goal(self, obs: LeaderObservation) -> np.ndarray:
        """The goal the policy is shown: the route's pure-pursuit point when the scenario gives a
        waypoint path ending at this goal (as :class:`GPPOLeaderController` does), else the goal."""
        if self.route is not None and np.allclose(self.route.points[-1], obs.goal, atol=1e-3):
            return self.route.target(np.asarray(obs.eta[:2], dtype=float)[None])[0]
        return obs.goal

    def observation(self, obs: LeaderObservation) -> np.ndarray:
        from .observations import leader_observation_from_state  # noqa: PLC0415

        if not math.isfinite(obs.rudder):
            raise ValueError(f"the {self.what} needs the actual rudder angle (leader/joint_states)")
        return leader_observation_from_state(obs.eta, obs.nu, obs.ranges, self.observed_goal(obs), obs.rudder,
                                             self.goal_scale, rudder_max=self.rudder_norm)

    def act(self, obs: LeaderObservation) -> tuple[float, float]:
        from ..core.gym_env import unit_to_command  # noqa: PLC0415

        x = self.observation(obs)
        if not np.all(np.isfinite(x)):  # a NaN would poison the GRU memory for good
            raise ValueError(f"non-finite leader observation {x.tolist()}")
        d = obs.goal - obs.eta[:2]
        dist = float(np.hypot(d[0], d[1]))
        self.arrived |= dist < self.goal_radius
        a = self.net.act_unit(x[None])
        self.steps += 1
        if self.arrived or self.speed_limit == 0.0:  # at the goal, or told to keep still: hold
            return 0.0, 0.0
        cmd = unit_to_command(a, self.rudder_limit, self.speed_limit)[0]
        speed = float(cmd[1])
        if self.slow_down_distance > 0:
            speed = min(speed, self.speed_limit * min(max(dist / self.slow_down_distance, 0.0), 1.0))
        return float(cmd[0]), speed


class _SB3Policy(GPPOPolicy):
    """A SAC / DDPG leader trained with stable-baselines3 (:class:`usv_formation.policies.checkpoints.SB3LeaderNet`).

    For parity with the ``gppo`` node policy it is driven exactly as that one is: the same 31
    features (hence it too needs ``leader/joint_states``), the speed range scaled to
    [0, ``speed_limit``] (default ``cruise_speed``), the slow-down near the goal and the hold
    once there; only the network differs (a feed-forward MLP: :meth:`reset` has no memory to
    clear). Node parameters ``model`` (default the shipped ``usv_formation/models/<name>_leader.zip``,
    its JSON sidecar next to it) and ``speed_limit``, as for ``gppo``.
    """

    @staticmethod
    def _load_net(path: Path):
        from ..policies.checkpoints import SB3LeaderNet  # noqa: PLC0415 - stable-baselines3 only when used

        return SB3LeaderNet(path, n_envs=1)


@register_leader_policy("sac")
class SACPolicy(_SB3Policy):
    what = "SAC leader"
    model_file = "sac_leader.zip"


@register_leader_policy("ddpg")
class DDPGPolicy(_SB3Policy):
    what = "DDPG leader"
    model_file = "ddpg_leader.zip"


# ---------------------------------------------------------------------------------------------
# node helpers (shared with follower_node)
# ---------------------------------------------------------------------------------------------

def declare(node: Node, name: str, default, kind: type, description: str = ""):
    """Declare a parameter that accepts ``kind`` or a compatible literal (``-p x:=20`` for a float,
    ``-p b:=true``), validate the type and return the value; a wrong type raises
    :class:`ParameterError` naming the parameter."""
    desc = ParameterDescriptor(description=description, dynamic_typing=True)
    value = node.declare_parameter(name, default, desc).value
    try:
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError
            return float(value)
        if kind is int:
            if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
                raise TypeError
            return int(value)
        if kind is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
            raise TypeError
        if kind is str:
            if not isinstance(value, str):
                raise TypeError
            return value
    except TypeError:
        raise ParameterError(f"parameter {name!r} must be of type {kind.__name__}, got {value!r}") from None
    return value


def stamp_key(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class ObservationMatcher:
    """Joins messages of several sources by stamp (integer nanoseconds).

    :meth:`add` stores a message under its source and stamp and returns ``(stamp, {source: msg})``
    once every *required* source has one for that stamp (the set is then removed; messages of
    other sources that came for the same stamp are in it too). Sets older than the newest
    complete one are dropped, and at most ``keep`` stamps are held. A stamp older than the last
    complete one means the stream was rewound (a new run): what is pending is dropped.
    :meth:`require` adds a required source (e.g. once a sim shows that it publishes one).
    """

    def __init__(self, required: list[str], keep: int = 64):
        self.required = set(required)
        self.keep = keep
        self.pending: dict[int, dict[str, Any]] = {}
        self.last_complete: int | None = None

    def require(self, source: str) -> None:
        self.required.add(source)

    def clear(self) -> None:
        self.pending.clear()
        self.last_complete = None

    def add(self, source: str, key: int, msg) -> tuple[int, dict[str, Any]] | None:
        if self.last_complete is not None and key < self.last_complete:
            self.pending = {k: v for k, v in self.pending.items() if k <= key}
            self.last_complete = None
        slot = self.pending.setdefault(key, {})
        slot[source] = msg
        if self.required <= slot.keys():
            # complete; incomplete sets of earlier stamps will not be answered any more
            self.pending = {k: v for k, v in self.pending.items() if k > key}
            self.last_complete = key
            return key, slot
        if len(self.pending) > self.keep:
            for k in sorted(self.pending)[: len(self.pending) - self.keep]:
                del self.pending[k]
        return None


def parse_status(msg) -> tuple[int, dict] | None:
    """``(stamp_ns, info)`` of a ``sim/status`` message (JSON with ``stamp_ns`` and ``episode``), or None."""
    try:
        info = json.loads(msg.data)
        return int(info["stamp_ns"]), info
    except (ValueError, TypeError, KeyError):
        return None


def join_sensed(node, source: str, msg, vessel: str):
    """Add a sensor message of ``vessel`` to ``node.matcher`` (joined by stamp); returns the
    completed observation ``(key, msgs)`` or None. Counts messages per source in
    ``node._received`` to warn, rate-limited, when odometry keeps coming but the
    ``joint_states`` that the node's policy needs never does."""
    n = node._received[source] = node._received.get(source, 0) + 1
    if source == "odom" and n % 20 == 0 and "joint_states" in node.matcher.required \
            and not node._received.get("joint_states"):
        node.get_logger().warning(f"{n} odometry messages but no {vessel}/joint_states yet: policy "
                                  f"{node.policy_name!r} needs the actual rudder angle (sim_node publishes it) "
                                  "and waits for it",
                                  throttle_duration_sec=10.0)
    return node.matcher.add(source, stamp_key(msg.header.stamp), msg)


class EpisodeTracker:
    """Tells when a new episode starts: the sim's episode number changes (``sim/status``), or the
    observation time goes backwards (a rewound stream: a replayed bag, a restarted trainer)."""

    def __init__(self):
        self.episode = None
        self.last_t: float | None = None

    def update(self, t: float, status: dict | None) -> str | None:
        why = None
        ep = status.get("episode") if status else None
        if ep is not None:
            if self.episode is not None and ep != self.episode:
                why = f"episode {ep}"
            self.episode = ep
        if why is None and self.last_t is not None and t < self.last_t:
            why = f"time went back from {self.last_t:.3f} s to {t:.3f} s"
        self.last_t = t
        return why


def load_common_params(node: Node):
    """``vessel_params`` / ``formation_params`` files -> (VesselParams, FormationParams)."""
    vpath = declare(node, "vessel_params", "", str, "vessel parameter file (default: shipped params/vessel.yaml)")
    fpath = declare(node, "formation_params", "", str, "formation parameter file (default: params/formation.yaml)")
    vp = VesselParams.from_file(vpath) if vpath else VesselParams.from_file()
    fp = FormationParams.from_file(fpath) if fpath else FormationParams.from_file()
    return vp, fp


def load_scenario_param(node: Node) -> Scenario | None:
    name = declare(node, "scenario", "", str, "scenario name or file (optional)")
    if not name:
        return None
    try:
        return load_scenario(name)
    except ParameterError as e:
        raise ParameterError(f"parameter 'scenario': {e}") from None


# ---------------------------------------------------------------------------------------------
# the node
# ---------------------------------------------------------------------------------------------

class LeaderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("leader_node", **kwargs)
        policy_name = declare(self, "policy", "gppo", str, f"leader policy, one of {LEADER_POLICIES.names()}")
        if policy_name not in LEADER_POLICIES:  # before loading anything else: fail fast and clearly
            LEADER_POLICIES.make(policy_name)
        self.scenario = load_scenario_param(self)
        sc = self.scenario
        vp, fp = load_common_params(self)
        cruise = declare(self, "cruise_speed", float(sc.cruise_speed) if sc else 4.0, float, "m/s")
        goal_radius = declare(self, "goal_radius", float(sc.goal_radius) if sc else 10.0, float, "m")
        acceptance = declare(self, "acceptance_radius", 15.0, float, "m; waypoint switching")
        slow = declare(self, "slow_down_distance", 30.0, float, "m; speed falls off within it of the goal")
        if not 0.0 <= cruise <= vp.action_speed_max:
            raise ParameterError(f"parameter 'cruise_speed' must be in [0, {vp.action_speed_max}] m/s, got {cruise}")
        for pname, val in (("goal_radius", goal_radius), ("acceptance_radius", acceptance),
                           ("slow_down_distance", slow)):
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"parameter {pname!r} must be a number > 0, got {val}")
        self.steering = SteeringParams.from_params(fp, vp)
        self.policy: LeaderPolicy = make_leader_policy(
            policy_name, steering=self.steering, scenario=sc, cruise_speed=cruise, goal_radius=goal_radius,
            acceptance_radius=acceptance, slow_down_distance=slow, node=self, vessel_params=vp,
            formation_params=fp)
        self.policy_name = policy_name
        status_topic = declare(self, "status_topic", "sim/status", str,
                               "the sim's JSON status (episode number, stamp); empty: not used")
        self.goal: np.ndarray | None = np.asarray(sc.leader_goal, dtype=float).copy() if sc and sc.random is None else None
        self.latest_goal: np.ndarray | None = None
        self.matcher = ObservationMatcher(["odom", "scan"] + (["joint_states"] if self.policy.needs_rudder else []))
        self.episodes = EpisodeTracker()
        self._received: dict[str, int] = {}  # messages per source
        self.last_answer: tuple[int, float, float] | None = None
        self.n_answered = 0
        self.n_resets = 0
        self._waiting: tuple[int, dict] | None = None  # a complete observation waiting for a goal

        self.cmd_pub = self.create_publisher(JointState, "leader/cmd", CMD_QOS)
        self.create_subscription(PoseStamped, "leader/goal", self._on_goal, LATCHED_QOS)
        if status_topic:
            self.create_subscription(String, status_topic, self._on_status, LATCHED_QOS)
        self.create_subscription(Odometry, "leader/odom", lambda m: self._on_obs("odom", m), OBS_QOS)
        self.create_subscription(LaserScan, "leader/scan", lambda m: self._on_obs("scan", m), OBS_QOS)
        if self.policy.needs_rudder:
            self.create_subscription(JointState, "leader/joint_states", lambda m: self._on_obs("joint_states", m),
                                     OBS_QOS)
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

    def _on_goal(self, msg: PoseStamped) -> None:
        xy = np.array([msg.pose.position.x, msg.pose.position.y], dtype=float)
        if not np.all(np.isfinite(xy)):
            self.get_logger().warning(f"ignoring a non-finite goal {xy.tolist()}")
            return
        self.latest_goal = xy
        done = self.matcher.add("goal", stamp_key(msg.header.stamp), xy)
        if done is not None:
            self._answer(*done)
        elif self._waiting is not None:
            key, obs = self._waiting
            self._waiting = None
            self._answer(key, obs)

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

    def _on_obs(self, source: str, msg) -> None:
        done = join_sensed(self, source, msg, "leader")
        if done is not None:
            self._answer(*done)

    def _answer(self, key: int, msgs: dict) -> None:
        odom, scan = msgs["odom"], msgs["scan"]
        if self.last_answer is not None and self.last_answer[0] == key:  # a repeated observation
            self._publish(odom.header.stamp, self.last_answer[1], self.last_answer[2])
            return
        goal = msgs.get("goal", self.latest_goal)
        if goal is None and self.goal is None:
            self._waiting = (key, msgs)
            self.get_logger().warning("observation without a goal yet (no scenario, no leader/goal): waiting",
                                      throttle_duration_sec=5.0)
            return
        t = convert.seconds_from_stamp(odom.header.stamp)
        why = self.episodes.update(t, msgs.get("status"))
        if goal is not None:
            if self.goal is not None and not np.allclose(self.goal, goal, atol=1e-6) and why is None:
                why = f"new goal {np.round(goal, 3).tolist()}"
            self.goal = np.asarray(goal, dtype=float)
        if why is not None:
            self._reset(why)
        try:
            obs = LeaderObservation.from_msgs(odom, scan, self.goal, msgs.get("joint_states"))
            rudder, speed = self.policy.act(obs)
        except ValueError as exc:  # unanswered: the sim counts a miss and applies its fallback
            self.get_logger().warning(f"observation at t = {t:.3f} s not answered: {exc}", throttle_duration_sec=2.0)
            return
        self.last_answer = (key, rudder, speed)
        self._publish(odom.header.stamp, rudder, speed)

    def _publish(self, stamp, rudder: float, speed: float) -> None:
        self.cmd_pub.publish(convert.cmd_msg(stamp, float(rudder), float(speed)))
        self.n_answered += 1


def run_node(node_factory: Callable[[], Node], name: str, args=None) -> int:
    """Init rclpy, build the node, spin until Ctrl-C / shutdown; a :class:`ParameterError` while
    building it is reported on stderr, naming the parameter, and gives exit status 2."""
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = node_factory()
        except ParameterError as e:
            print(f"{name}: {e}", file=sys.stderr, flush=True)
            return 2
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(args=None) -> None:
    sys.exit(run_node(LeaderNode, "leader_node", args))


if __name__ == "__main__":
    main()
