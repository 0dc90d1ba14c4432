"""``follower_node``: one follower's decision maker as a ROS 2 node (decentralised execution).

A follower sees only what a real vessel could::

    subscribes  follower_<i>/odom  (nav_msgs/Odometry)      own pose (map), body velocity
                follower_<i>/scan  (sensor_msgs/LaserScan)  own lidar, 24 beams, 60 m
                leader/odom        (nav_msgs/Odometry)      the virtual leader's state, broadcast
                follower_<i>/joint_states (sensor_msgs/JointState) own actual rudder angle;
                                                             only for the learned policies
    publishes   follower_<i>/cmd   (sensor_msgs/JointState) [rudder, surge], stamped with the
                                                             stamp of the observation it answers

An observation is the three messages (four with ``joint_states``) with the same
``header.stamp``, gathered in whatever order DDS delivers them; it is answered once (a
repeated one gets the same command again). Once a ``sim/status`` (``status_topic``) has been
seen, the status of the same stamp is joined too: it is not a sense but the experiment's
episode counter, and the policy is reset when the episode number changes (``sim_node`` keeps
its clock running over episodes) or when the stamps go backwards (a replayed or restarted
stream). F-ORCA keeps no state; the learned policies' GRU memory is carried from step to
step and cleared there.

F-ORCA from the vessel's own senses (``policy:=forca``, :func:`forca_from_senses`):

1. path direction ``chi`` of the leader (:func:`usv_formation.core.formation.path_direction`,
   course over ground, or heading below ``min_course_speed``) and the expected position
   ``p_exp = p_leader + d_i [cos(chi + theta_i), sin(chi + theta_i)]`` (eqs. 2-3);
2. ``v_pref = v_leader + pref_gain (p_exp - p)``, capped at the maximum speed, exactly as the
   engine's ``World._orca``;
3. ORCA (eqs. 19-20) with neighbours built from the lidar: every beam with a return
   (``range < range_max``) gives a static disc of radius ``scan_point_radius`` at the hit
   point, with responsibility 1.0 (the vessel takes the whole avoidance). **Unlike the engine,
   the node cannot know other vessels' velocities** (a lidar return carries none, and there is
   no channel between followers), so other followers and moving obstacles are treated as static
   obstacles, and obstacles are known only where a beam hits them (the engine uses the true
   discs, velocities, reciprocal 0.5 between followers, and the static polygons as ORCA
   obstacles);
4. deadlock tie-break (``deadlock_bias_deg``, default 20; 0 is the plain method): when lidar
   returns hold the vessel to less than half of ``|v_pref|``, ORCA is solved again with
   ``v_pref`` turned by the bias to starboard and to port, and the faster result that makes no
   less progress along ``v_pref`` is kept if it is faster than the plain one (starboard on a tie). A single
   return dead ahead on the way to the expected position is symmetric, and plain ORCA then just
   slows down in front of it, for good (RVO2's examples perturb ``v_pref`` for the same reason);
   the engine's true discs rarely are symmetric. It never acts in open water;
5. :func:`usv_formation.core.guidance.forca_command` turns ``v_new`` into rudder and speed.

With nothing in lidar range the result equals the engine's F-ORCA for the same state.
In-process comparison (engine world and lidar, LOS leader, these followers instead of the
engine's F-ORCA, calm water): ``hexagon`` forms up as with the engine (final errors <= 1.5 m);
``triangle_static`` passes the obstacle only with the tie-break (without it follower 2 stops
in front of the obstacle for good); ``six_dynamic`` ends in a collision with a target ship
that the engine's F-ORCA avoids, since a lidar return has no velocity.

Parameters:

- ``follower_id`` (int >= 1, default 1): which follower this node drives.
- ``policy`` (string, ``mha_mappo``: the shipped model for the scenario's follower count): from :data:`FOLLOWER_POLICIES`: ``forca`` (above),
  ``mha_mappo`` or ``mappo``: the trained followers' shared actor
  (:class:`LearnedFollowerPolicy`: the 36 training features, with the expected position and
  ORCA's v_new from the own lidar as in step 3 above, tie-break off); ``fapf``: the F-APF
  baseline (eqs. 24-25, :func:`fapf_from_senses`: consensus toward the expected position plus
  repulsion from the own lidar returns; the engine's law for the same state). Another policy plugs in
  by subclassing :class:`FollowerPolicy` and registering it.
- ``baseline_params`` (``fapf``; file, default the shipped ``params/baselines.yaml``).
- ``model`` (``mha_mappo`` / ``mappo``; default the shipped
  ``usv_formation/models/<policy>_<F>_followers.pt`` for the scenario's F followers): the
  checkpoint with its JSON sidecar; a missing file stops the node (exit status 2) with the
  path and how to train it (``usv-formation train followers --followers F``).
- ``spacing`` (m, the scenario's), ``emergency_distance`` (m, the model's training value):
  normaliser of the position features and distance of the emergency flag (learned policies).
- ``scenario`` (string): scenario name or file; gives the formation layout and spacing, hence
  this follower's offset (d_i, theta_i), and the control period. Or give the offset directly:
  ``offset_distance`` (m) and ``offset_angle_deg`` (deg, counter-clockwise from the leader's
  path direction), which override the scenario's.
- ``control_period`` (s, the scenario's or 0.5): ORCA's time step for overlapping discs.
- ``scan_point_radius`` (m, 0.5): radius of the disc around each lidar return.
- ``deadlock_bias_deg`` (deg, 20.0; 0 disables): the tie-break of step 4.
- ``formation_params``, ``vessel_params`` (files, default the shipped ones).

- ``status_topic`` (string, ``sim/status``; empty: none).

QoS: reliable, volatile, keep-last 10 for odometry, scans and commands; the status
subscription is transient-local like the sim's latched publisher.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rclpy.node import Node

from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan

from ..core import formation as fm
from ..core.guidance import SteeringParams, forca_command
from ..core.fapf import FAPFParams, fapf_command
from ..core.orca import orca_velocity
from ..core.params import ParameterError
from ..core.scenario import Scenario
from ..core.vessel import body_to_world
from ..core.world import FormationParams
from . import convert
from std_msgs.msg import String

from .leader_node import (
    CMD_QOS,
    LATCHED_QOS,
    OBS_QOS,
    EpisodeTracker,
    ObservationMatcher,
    PolicyRegistry,
    _baseline_params,
    declare,
    join_sensed,
    load_common_params,
    load_scenario_param,
    parse_status,
    run_node,
)

__all__ = [
    "FOLLOWER_POLICIES",
    "FollowerObservation",
    "FollowerPolicy",
    "FORCAPolicy",
    "FAPFPolicy",
    "LearnedFollowerPolicy",
    "MHAMAPPOFollowerPolicy",
    "MAPPOFollowerPolicy",
    "FollowerNode",
    "forca_from_senses",
    "fapf_from_senses",
    "follower_offset",
    "make_follower_policy",
    "register_follower_policy",
    "main",
]


@dataclass
class FollowerObservation:
    """What a follower senses at one step (SI; poses in map, velocities in the body frames)."""

    t: float
    eta: np.ndarray  # (3,) own x, y, psi
    nu: np.ndarray  # (3,) own u, v, r
    ranges: np.ndarray  # (n_beams,) own lidar, m
    beam_angles: np.ndarray  # (n_beams,) rad in the body frame, counter-clockwise from the bow
    range_max: float
    leader_eta: np.ndarray  # (3,)
    leader_nu: np.ndarray  # (3,)
    rudder: float = math.nan  # rad, own actual rudder angle (follower_<i>/joint_states) if the policy asks for it
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_msgs(cls, odom, scan, leader_odom, joint_states=None) -> "FollowerObservation":
        """What ``follower_node`` builds from one step's messages (``joint_states`` optional;
        :class:`ValueError` if it has no finite rudder angle)."""
        eta, nu = convert.odom_to_state(odom)
        l_eta, l_nu = convert.odom_to_state(leader_odom)
        ranges = np.asarray(convert.scan_to_ranges(scan), dtype=float)
        angles = float(scan.angle_min) + float(scan.angle_increment) * np.arange(len(ranges))
        obs = cls(convert.seconds_from_stamp(odom.header.stamp), np.asarray(eta, dtype=float),
                  np.asarray(nu, dtype=float), ranges, angles, float(scan.range_max), np.asarray(l_eta, dtype=float),
                  np.asarray(l_nu, dtype=float))
        if joint_states is not None:
            obs.rudder = convert.rudder_from_joint_state(joint_states)
        return obs


class FollowerPolicy:
    """Base class of follower decision makers: :meth:`reset` at a new episode, :meth:`act` per observation.

    Constructors take keyword arguments ``follower_id``, ``offset`` ``(d, theta)``,
    ``formation_params``, ``vessel_params``, ``steering``, ``control_period``,
    ``scan_point_radius``, ``scenario``, ``node``, and ignore what they do not need.

    A policy that observes its actual rudder angle sets ``needs_rudder = True``: the node then
    also waits for ``follower_<i>/joint_states`` of the observation's stamp.
    """

    name = ""
    needs_rudder = False

    def reset(self) -> None:
        pass

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        raise NotImplementedError


FOLLOWER_POLICIES = PolicyRegistry("follower")
register_follower_policy = FOLLOWER_POLICIES.register


def make_follower_policy(name: str, **kwargs) -> FollowerPolicy:
    return FOLLOWER_POLICIES.make(name, **kwargs)


def place_from_leader(leader_eta, leader_nu, offset_d: float, offset_theta: float,
                      fp: FormationParams) -> tuple[float, np.ndarray, np.ndarray]:
    """What a follower knows of its place from the leader's odometry: the path direction chi
    (eqs. 2-3), its expected position (eqs. 4-5) for the offset (d_i, theta_i), and the
    leader's velocity in the map frame. Shared by the F-ORCA and F-APF node policies."""
    leader_eta = np.asarray(leader_eta, dtype=float)
    leader_nu = np.asarray(leader_nu, dtype=float)
    chi = float(fm.path_direction(leader_eta, leader_nu, fp.min_course_speed))
    expected = fm.expected_positions(leader_eta[:2], np.asarray(chi), np.array([offset_d]),
                                     np.array([offset_theta]))[0]
    return chi, expected, body_to_world(leader_eta[2], leader_nu[:2])


def forca_from_senses(eta, nu, ranges, beam_angles, range_max: float, leader_eta, leader_nu, offset_d: float,
                      offset_theta: float, fp: FormationParams, steering: SteeringParams, control_period: float,
                      scan_point_radius: float = 0.5, stop_speed: float = 0.15,
                      deadlock_bias_deg: float = 0.0) -> dict[str, Any]:
    """F-ORCA for one follower from its own odometry and lidar and the leader's odometry.

    Returns a dict with ``rudder``, ``speed`` (the command), ``v_new``, ``v_pref``, ``expected``,
    ``chi``, ``feasible``, ``n_neighbors`` (lidar returns used) and ``biased`` (the deadlock
    tie-break chose ``v_new``; ``deadlock_bias_deg = 0`` switches it off).
    """
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    chi, expected, leader_velocity = place_from_leader(leader_eta, leader_nu, offset_d, offset_theta, fp)
    pos = eta[:2]
    vel = body_to_world(eta[2], nu[:2])
    max_speed = steering.max_speed
    pref = leader_velocity + fp.pref_gain * (expected - pos)
    sp = math.hypot(pref[0], pref[1])
    pref = pref * min(1.0, max_speed / max(sp, 1e-12))
    r = np.asarray(ranges, dtype=float)
    ang = eta[2] + np.asarray(beam_angles, dtype=float)
    hit = np.isfinite(r) & (r < range_max - 1e-6) & (r >= 0.0)
    nb_pos = pos + r[hit, None] * np.stack([np.cos(ang[hit]), np.sin(ang[hit])], axis=-1)
    k = int(hit.sum())
    r_self = fp.vessel_radius + fp.radius_margin
    def solve(v_pref):
        return orca_velocity(
            pos, vel, v_pref, r_self, max_speed, nb_pos.reshape(k, 2), np.zeros((k, 2)), scan_point_radius, 1.0, None,
            None, time_horizon=fp.time_horizon, time_horizon_obst=fp.time_horizon_obst, time_step=control_period,
            neighbor_dist=fp.neighbor_dist)

    v_new, feasible = solve(pref)
    biased = False
    sp_pref = math.hypot(pref[0], pref[1])
    if deadlock_bias_deg and k and sp_pref > stop_speed and math.hypot(v_new[0], v_new[1]) < 0.5 * sp_pref:
        # blocked: the returns lie (nearly) symmetrically across the way to the expected position, ORCA's
        # classic deadlock. Try v_pref turned by the bias to either side; keep the faster result that loses
        # no progress along v_pref (starboard on a tie), if it is faster than the plain one.
        u = pref / sp_pref
        progress = float(v_new @ u)
        best = math.hypot(v_new[0], v_new[1])
        for sign in (-1.0, 1.0):
            a = sign * math.radians(abs(deadlock_bias_deg))
            rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            v2, f2 = solve(rot @ pref)
            sp2 = math.hypot(v2[0], v2[1])
            if float(v2 @ u) >= progress - 1e-9 and sp2 > best + 1e-9:
                v_new, feasible, biased, best = v2, f2, True, sp2
    rudder, speed = forca_command(eta, nu, v_new, chi, steering, stop_speed)
    return {"rudder": float(rudder), "speed": float(speed), "v_new": v_new, "v_pref": pref, "expected": expected,
            "chi": chi, "feasible": bool(feasible), "n_neighbors": k, "biased": biased}


@register_follower_policy("forca")
class FORCAPolicy(FollowerPolicy):
    """The paper's F-ORCA baseline, from the follower's own senses (:func:`forca_from_senses`)."""

    def __init__(self, *, offset: tuple[float, float], formation_params: FormationParams, steering: SteeringParams,
                 control_period: float = 0.5, scan_point_radius: float = 0.5, stop_speed: float = 0.15,
                 deadlock_bias_deg: float = 20.0, **_ignored: Any):
        self.offset = (float(offset[0]), float(offset[1]))
        self.fp = formation_params
        self.steering = steering
        self.control_period = float(control_period)
        self.scan_point_radius = float(scan_point_radius)
        self.stop_speed = float(stop_speed)
        self.deadlock_bias_deg = float(deadlock_bias_deg)
        self.last: dict[str, Any] | None = None

    def reset(self) -> None:
        self.last = None

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        self.last = forca_from_senses(obs.eta, obs.nu, obs.ranges, obs.beam_angles, obs.range_max, obs.leader_eta,
                                      obs.leader_nu, self.offset[0], self.offset[1], self.fp, self.steering,
                                      self.control_period, self.scan_point_radius, self.stop_speed,
                                      self.deadlock_bias_deg)
        return self.last["rudder"], self.last["speed"]


def fapf_from_senses(eta, nu, ranges, beam_angles, range_max: float, leader_eta, leader_nu, offset_d: float,
                     offset_theta: float, fp: FormationParams, steering: SteeringParams, params) -> dict[str, Any]:
    """F-APF (eqs. 24-25, :func:`usv_formation.core.fapf.fapf_command`) for one follower from its
    own odometry and lidar and the leader's odometry.

    The expected position and the path direction ``chi`` come from the leader's odometry as in
    :func:`forca_from_senses` (eqs. 2-3); the leader's velocity is its body velocity turned into
    the map frame; the repulsion is from the own lidar returns, exactly the engine's input (its
    ``follower_scan``), so for the same state this equals the engine's
    :class:`~usv_formation.core.fapf.FAPFFollowers`, obstacles in range or not. Returns ``rudder``,
    ``speed``, ``velocity`` (the eq. 25 velocity after the speed limit), ``expected``, ``chi``.
    """
    chi, expected, lead_v = place_from_leader(leader_eta, leader_nu, offset_d, offset_theta, fp)
    rudder, speed, v = fapf_command(np.asarray(eta, dtype=float), np.asarray(nu, dtype=float),
                                    np.asarray(ranges, dtype=float), expected, lead_v, chi, params, steering,
                                    range_max, np.asarray(beam_angles, dtype=float))
    return {"rudder": float(rudder), "speed": float(speed), "velocity": v, "expected": expected, "chi": chi}


@register_follower_policy("fapf")
class FAPFPolicy(FollowerPolicy):
    """The paper's F-APF baseline (eqs. 24-25) from the follower's own senses (:func:`fapf_from_senses`).

    Node parameter ``baseline_params`` (file; default the shipped ``params/baselines.yaml``,
    section ``fapf``). Knows no other follower's position: they are seen, and repelled, by the
    lidar only (as in the engine's F-APF)."""

    def __init__(self, *, offset: tuple[float, float], formation_params: FormationParams, steering: SteeringParams,
                 node: Node | None = None, params_file: str | None = None, **_ignored: Any):
        self.params = _baseline_params(node, params_file, FAPFParams)
        self.offset = (float(offset[0]), float(offset[1]))
        self.fp = formation_params
        self.steering = steering
        self.last: dict[str, Any] | None = None

    def reset(self) -> None:
        self.last = None

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        self.last = fapf_from_senses(obs.eta, obs.nu, obs.ranges, obs.beam_angles, obs.range_max, obs.leader_eta,
                                     obs.leader_nu, self.offset[0], self.offset[1], self.fp, self.steering,
                                     self.params)
        return self.last["rudder"], self.last["speed"]


class LearnedFollowerPolicy(FollowerPolicy):
    """The followers' shared MHA-MAPPO / MAPPO actor (GRU, deterministic: the Gaussian's mean)
    driving this one follower (decentralised execution: the centralised critic is not needed).

    Observation: ``FormationTask``'s 36 features
    (:func:`usv_formation.ros.observations.follower_observation_from_state`) from the own
    odometry, lidar and actual rudder angle and the leader's odometry. The expected position
    and ORCA's ``v_new`` come from :func:`forca_from_senses` on the follower's own lidar, with
    the deadlock tie-break off (the engine's v_new, which the policy was trained on, has none);
    that ORCA treats lidar returns as static discs and so differs from the engine's, which
    knows the neighbours' true velocities. The GRU memory is carried from step to step and
    cleared by :meth:`reset` (a new episode). Actions map to rudder +-20 deg, speed [0, 5] m/s.

    Node parameters: ``model`` (default the shipped
    ``usv_formation/models/<algorithm>_<F>_followers.pt`` for the scenario's F followers),
    ``spacing`` (m, the scenario's; the normaliser of the position features) and
    ``emergency_distance`` (m, S_2 of the reward the model was trained with: its sidecar's
    reward overrides, else ``params/training.yaml``).
    """

    algorithm = "mha_mappo"
    needs_rudder = True

    def __init__(self, *, offset: tuple[float, float], formation_params: FormationParams, steering: SteeringParams,
                 vessel_params=None, control_period: float = 0.5, scan_point_radius: float = 0.5,
                 scenario: Scenario | None = None, node: Node | None = None, model: str | None = None,
                 spacing: float | None = None, emergency_distance: float | None = None, **_ignored: Any):
        from ..core.rewards import load_reward_params  # noqa: PLC0415
        from ..core.vessel import VesselParams  # noqa: PLC0415
        from ..policies.checkpoints import FollowerActorNet as LearnedActor  # noqa: PLC0415 - torch only when used
        from ..policies.checkpoints import read_sidecar, shipped_follower_model  # noqa: PLC0415
        from .leader_node import _check_model_file  # noqa: PLC0415

        vp = vessel_params or VesselParams.from_file()
        default = str(shipped_follower_model(scenario.n_followers, self.algorithm)) if scenario is not None else ""
        if node is not None:
            model = declare(node, "model", default, str,
                            f"{self.algorithm} checkpoint (.pt with its .json sidecar); default the shipped one "
                            "for the scenario's number of followers")
        model = model or default
        if not model:
            raise ParameterError(f"parameter 'model' is needed: without a 'scenario' there is no default "
                                 f"{self.algorithm} model (the shipped ones are per number of followers)")
        n = scenario.n_followers if scenario is not None else "N"
        algo = "" if self.algorithm == "mha_mappo" else f" --algorithm {self.algorithm}"
        hint = (f"; train one with `usv-formation train followers --followers {n}{algo} --out {model}`"
                if Path(model).expanduser() == Path(default) else "")
        path = _check_model_file(model, self.algorithm, hint)
        meta = read_sidecar(path)
        rp = load_reward_params()[1]
        overrides = (meta.get("config") or {}).get("reward_overrides") or {}
        ed_default = float(overrides.get("emergency_distance", rp.emergency_distance))
        sp_default = float(scenario.spacing) if scenario is not None else math.nan
        if node is not None:
            spacing = declare(node, "spacing", sp_default, float,
                              "m; formation spacing, normaliser of the position features")
            emergency_distance = declare(node, "emergency_distance", ed_default, float,
                                         "m; S_2, the emergency flag's distance")
            import torch  # noqa: PLC0415

            torch.set_num_threads(1)  # one small GRU per step: threads only add latency
        self.spacing = float(sp_default if spacing is None else spacing)
        self.emergency_distance = float(ed_default if emergency_distance is None else emergency_distance)
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise ParameterError(f"parameter 'spacing' must be a number > 0 m (needed without a 'scenario'), "
                                 f"got {self.spacing}")
        if not (math.isfinite(self.emergency_distance) and self.emergency_distance >= 0):
            raise ParameterError("parameter 'emergency_distance' must be a number >= 0 m, "
                                 f"got {self.emergency_distance}")
        want = "MHA-MAPPO" if self.algorithm == "mha_mappo" else "MAPPO"
        if meta.get("algorithm") != want and node is not None:
            node.get_logger().warning(f"policy {self.algorithm!r} with a model trained as {meta.get('algorithm')!r} "
                                      f"({path}); the actor is the same network, so it runs")
        try:
            self.net = LearnedActor(path, n_envs=1, n_followers=1)
        except Exception as exc:  # a wrong or corrupt checkpoint
            raise ParameterError(f"parameter 'model': cannot load {self.algorithm} model {str(path)!r}: "
                                 f"{exc}") from None
        self.model_path = path
        self.meta = meta
        self.offset = (float(offset[0]), float(offset[1]))
        self.fp = formation_params
        self.steering = steering
        self.control_period = float(control_period)
        self.scan_point_radius = float(scan_point_radius)
        self.rudder_limit = float(vp.action_rudder_max)
        self.speed_limit = float(vp.action_speed_max)
        self.rudder_norm = float(vp.rudder_max)
        self.last: dict[str, Any] | None = None
        self.steps = 0  # observations acted on since the last reset

    def reset(self) -> None:
        self.net.reset()
        self.last = None
        self.steps = 0

    def observation(self, obs: FollowerObservation) -> np.ndarray:
        """The 36 features of ``obs`` (ORCA from the own lidar); keeps ORCA's result in :attr:`last`."""
        from .observations import follower_observation_from_state  # noqa: PLC0415

        if not math.isfinite(obs.rudder):
            raise ValueError("the learned follower needs its actual rudder angle (follower_<i>/joint_states)")
        self.last = r = forca_from_senses(
            obs.eta, obs.nu, obs.ranges, obs.beam_angles, obs.range_max, obs.leader_eta, obs.leader_nu,
            self.offset[0], self.offset[1], self.fp, self.steering, self.control_period, self.scan_point_radius,
            deadlock_bias_deg=0.0)
        return follower_observation_from_state(obs.eta, obs.nu, obs.ranges, obs.leader_eta, obs.leader_nu,
                                               r["expected"], self.spacing, obs.rudder, r["v_new"],
                                               self.emergency_distance, rudder_max=self.rudder_norm)

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        from ..core.gym_env import unit_to_command  # noqa: PLC0415

        x = self.observation(obs)
        if not np.all(np.isfinite(x)):  # a NaN would poison the GRU memory for good
            raise ValueError(f"non-finite follower observation {x.tolist()}")
        a = self.net.act_unit(x[None, None])[0]
        self.steps += 1
        cmd = unit_to_command(a, self.rudder_limit, self.speed_limit)[0]
        return float(cmd[0]), float(cmd[1])


@register_follower_policy("mha_mappo")
class MHAMAPPOFollowerPolicy(LearnedFollowerPolicy):
    """MHA-MAPPO's actor (:class:`LearnedFollowerPolicy`); default model ``mha_mappo_<F>_followers.pt``."""

    algorithm = "mha_mappo"


@register_follower_policy("mappo")
class MAPPOFollowerPolicy(LearnedFollowerPolicy):
    """MAPPO's actor, the ablation without attention (:class:`LearnedFollowerPolicy`); default
    model ``mappo_<F>_followers.pt``."""

    algorithm = "mappo"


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


class FollowerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("follower_node", **kwargs)
        fid = declare(self, "follower_id", 1, int, "follower index, 1..F")
        if fid < 1:
            raise ParameterError(f"parameter 'follower_id' must be an integer >= 1, got {fid}")
        policy_name = declare(self, "policy", "mha_mappo", str, f"follower policy, one of {FOLLOWER_POLICIES.names()}")
        if policy_name not in FOLLOWER_POLICIES:
            FOLLOWER_POLICIES.make(policy_name)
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
        bias = declare(self, "deadlock_bias_deg", 20.0, float, "deg; ORCA deadlock tie-break, 0: off")
        if not (math.isfinite(bias) and 0.0 <= bias <= 90.0):
            raise ParameterError(f"parameter 'deadlock_bias_deg' must be in [0, 90] deg, got {bias}")
        vp, fp = load_common_params(self)
        self.follower_id = fid
        self.vessel = f"follower_{fid}"
        self.offset = offset
        self.steering = SteeringParams.from_params(fp, vp)
        self.policy: FollowerPolicy = make_follower_policy(
            policy_name, follower_id=fid, offset=offset, formation_params=fp, vessel_params=vp,
            steering=self.steering, control_period=dt, scan_point_radius=spr, deadlock_bias_deg=bias, scenario=sc,
            node=self)
        self.policy_name = policy_name
        self._warm_up()
        status_topic = declare(self, "status_topic", "sim/status", str,
                               "the sim's JSON status (episode number, stamp); empty: not used")
        self.matcher = ObservationMatcher(["odom", "scan", "leader"]
                                          + (["joint_states"] if self.policy.needs_rudder else []))
        self.episodes = EpisodeTracker()
        self._received: dict[str, int] = {}  # messages per source
        self.last_answer: tuple[int, float, float] | None = None
        self.n_answered = 0
        v = self.vessel
        self.cmd_pub = self.create_publisher(JointState, f"{v}/cmd", CMD_QOS)
        if status_topic:
            self.create_subscription(String, status_topic, self._on_status, LATCHED_QOS)
        self.create_subscription(Odometry, f"{v}/odom", lambda m: self._on_obs("odom", m), OBS_QOS)
        self.create_subscription(LaserScan, f"{v}/scan", lambda m: self._on_obs("scan", m), OBS_QOS)
        self.create_subscription(Odometry, "leader/odom", lambda m: self._on_obs("leader", m), OBS_QOS)
        if self.policy.needs_rudder:
            self.create_subscription(JointState, f"{v}/joint_states", lambda m: self._on_obs("joint_states", m),
                                     OBS_QOS)
        self.get_logger().info(
            f"follower_node {v}: policy {policy_name!r}, offset d = {offset[0]:.2f} m, "
            f"theta = {math.degrees(offset[1]):.1f} deg, scenario {sc.name if sc else None!r}")

    def _warm_up(self) -> None:
        """One call on a made-up observation, so that the first real one is not slowed by JIT loading."""
        z = np.zeros(3)
        n = convert.N_BEAMS
        obs = FollowerObservation(0.0, np.array([-10.0, 0.0, 0.0]), z, np.r_[20.0, np.full(n - 1, 60.0)],
                                  np.arange(n) * convert.ANGLE_INCREMENT, 60.0, z, z, rudder=0.0)
        self.policy.act(obs)
        self.policy.reset()

    def _on_status(self, msg) -> None:
        parsed = parse_status(msg)
        if parsed is None:
            return
        self.matcher.require("status")  # the sim publishes one per observation: join it
        done = self.matcher.add("status", *parsed)
        if done is not None:
            self._answer(*done)

    def _on_obs(self, source: str, msg) -> None:
        done = join_sensed(self, source, msg, self.vessel)
        if done is not None:
            self._answer(*done)

    def _answer(self, key: int, msgs: dict) -> None:
        odom, scan, lead = msgs["odom"], msgs["scan"], msgs["leader"]
        if self.last_answer is not None and self.last_answer[0] == key:
            self._publish(odom.header.stamp, *self.last_answer[1:])
            return
        t = convert.seconds_from_stamp(odom.header.stamp)
        why = self.episodes.update(t, msgs.get("status"))
        if why is not None:
            self.policy.reset()
            self.get_logger().info(f"new episode ({why}): policy reset")
        try:
            obs = FollowerObservation.from_msgs(odom, scan, lead, msgs.get("joint_states"))
            rudder, speed = self.policy.act(obs)
        except ValueError as exc:  # unanswered: the sim counts a miss and applies its fallback
            self.get_logger().warning(f"observation at t = {t:.3f} s not answered: {exc}", throttle_duration_sec=2.0)
            return
        self.last_answer = (key, rudder, speed)
        self._publish(odom.header.stamp, rudder, speed)

    def _publish(self, stamp, rudder: float, speed: float) -> None:
        self.cmd_pub.publish(convert.cmd_msg(stamp, float(rudder), float(speed)))
        self.n_answered += 1


def main(args=None) -> None:
    sys.exit(run_node(FollowerNode, "follower_node", args))


if __name__ == "__main__":
    main()
