"""Steering and guidance laws: line of sight (LOS) for the leader, velocity tracking (F-ORCA's law).

Commands are in the action space: rudder angle (rad, within +-20 deg) and commanded speed
(m/s, within [0, 5]). These are laws, not decision makers: the policies of
:mod:`usv_formation.policies` (``los``, ``forca``, ``fapf``, ``apf``, ``dwa``) call them on a
vessel's senses. LOS also drives the formation task's virtual leader by default
(:class:`LOSLeader`), so that the engine's environments are complete without the policy layer.

The control laws are pure functions of one vessel's state (they broadcast over leading
axes, so the same code serves one ROS node and a batch of environments) and need no
:class:`World`:

- :func:`los_waypoint_index` and :func:`los_command`: pure line-of-sight guidance to the
  current waypoint (switching at an acceptance radius) with a PD law on the heading error,
  slowing down with the remaining distance and stopping inside the goal radius. No
  collision avoidance: it is a path follower.
- :func:`forca_command`: the paper's F-ORCA follower law, which tracks the ORCA velocity
  ``v_new`` (eqs. 19-20; the preferred velocity points to the expected position, eqs. 2-3,
  ``v_pref = v_leader + k (p_expected - p)``) with heading and speed commands, and holds
  the formation's direction ``chi`` when ``v_new`` is (nearly) zero.
- :func:`heading_rudder`: the shared PD rudder law.

:class:`LOSGuidance` is the LOS leader on :class:`~usv_formation.core.senses.LeaderSenses`
(the ``los`` policy of the nodes and of ``usv-formation evaluate``); :class:`LOSLeader` runs it
on a :class:`World`'s leader senses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .senses import LeaderSenses, leader_senses
from .vessel import body_to_world
from .world import World


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class SteeringParams:
    """Gains and limits of the classical control laws.

    ``heading_gain`` (rudder rad per rad of heading error) and ``yaw_rate_gain`` (rudder rad
    per rad/s of yaw rate) come from ``params/formation.yaml`` (``guidance``), the limits
    ``rudder_max`` (rad) and ``max_speed`` (m/s) from the action space in ``params/vessel.yaml``.
    """

    heading_gain: float
    yaw_rate_gain: float
    rudder_max: float
    max_speed: float

    @classmethod
    def from_params(cls, formation_params, vessel_params) -> "SteeringParams":
        return cls(float(formation_params.heading_gain), float(formation_params.yaw_rate_gain),
                   float(vessel_params.action_rudder_max), float(vessel_params.action_speed_max))

    @classmethod
    def from_world(cls, world: World) -> "SteeringParams":
        return cls.from_params(world.fp, world.vp)


def heading_rudder(psi, yaw_rate, psi_desired, steering: SteeringParams):
    """PD rudder law on the heading error, saturated at the action limit.

    Returns ``(rudder, heading_error)``; positive rudder turns to port (counter-clockwise).
    """
    err = wrap_angle(psi_desired - np.asarray(psi))
    lim = steering.rudder_max
    return np.clip(steering.heading_gain * err - steering.yaw_rate_gain * np.asarray(yaw_rate), -lim, lim), err


def heading_command(world: World, psi_desired, vessel_slice) -> tuple[np.ndarray, np.ndarray]:
    """:func:`heading_rudder` for the vessels ``vessel_slice`` of a world."""
    eta, nu = world.vessels.eta[:, vessel_slice], world.vessels.nu[:, vessel_slice]
    return heading_rudder(eta[..., 2], nu[..., 2], psi_desired, SteeringParams.from_world(world))


def los_waypoint_index(position, waypoints, index, acceptance_radius: float):
    """Index of the waypoint to steer for: ``index`` (clamped to the last waypoint), moved on by
    one when the vessel is within ``acceptance_radius`` of it and it is not the last.

    ``position`` (..., 2), ``waypoints`` (..., W, 2), ``index`` (...) integers.
    """
    pos = np.asarray(position, dtype=float)
    wps = np.asarray(waypoints, dtype=float)
    last = wps.shape[-2] - 1
    i = np.minimum(np.asarray(index), last)
    wp = np.take_along_axis(wps, np.broadcast_to(i, pos.shape[:-1])[..., None, None].astype(np.intp), axis=-2)[..., 0, :]
    d = wp - pos
    close = np.hypot(d[..., 0], d[..., 1]) < acceptance_radius
    return np.where((i < last) & close, i + 1, i)


def los_command(eta, nu, target_xy, goal_xy, cruise_speed, goal_radius, steering: SteeringParams,
                slow_down_distance: float = 30.0):
    """Line-of-sight command toward ``target_xy`` (the current waypoint), stopping at ``goal_xy``.

    ``eta`` (..., 3) = [x, y, psi] in the map frame, ``nu`` (..., 3) = [u, v, r] in the body
    frame. The heading sought is the bearing of the target; the speed is ``cruise_speed``,
    reduced linearly within ``slow_down_distance`` of the goal and by the cosine of the heading
    error (at least 30 %), and zero (with zero rudder) inside ``goal_radius``.
    Returns ``(rudder, speed)`` with the shape of ``eta[..., 0]``.
    """
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    pos = eta[..., :2]
    d = np.asarray(target_xy, dtype=float) - pos
    psi_d = np.arctan2(d[..., 1], d[..., 0])
    rudder, err = heading_rudder(eta[..., 2], nu[..., 2], psi_d, steering)
    g = np.asarray(goal_xy, dtype=float) - pos
    dist_goal = np.hypot(g[..., 0], g[..., 1])
    speed = cruise_speed * np.clip(dist_goal / slow_down_distance, 0.0, 1.0) * np.maximum(0.3, np.cos(err))
    at_goal = dist_goal < goal_radius
    speed = np.where(at_goal, 0.0, np.clip(speed, 0.0, steering.max_speed))
    rudder = np.where(at_goal | (np.hypot(d[..., 0], d[..., 1]) < 1e-6), 0.0, rudder)
    return rudder, speed


def forca_command(eta, nu, v_new, chi, steering: SteeringParams, stop_speed: float = 0.15,
                  turn_speed_fraction: float = 0.4):
    """F-ORCA follower command: track the ORCA velocity ``v_new`` (map frame, m/s).

    The heading sought is the direction of ``v_new``, or the formation's path direction
    ``chi`` when ``|v_new| <= stop_speed`` (nearly at rest: align with the formation instead
    of chasing noise); the speed is ``|v_new|`` times the cosine of the heading error, but not
    below ``turn_speed_fraction`` x ``|v_new|``, or 0 when at rest. The floor is there because
    an underactuated hull turns only while it makes way: with the plain cosine (floored at 0) a
    follower whose target lay more than 90 deg off its bow stopped, and a stopped hull's rudder
    does nothing, so it stayed stopped (measured: learned followers imitating that were run
    down by crossing obstacles while stopped 40-75 m from their places).
    Returns ``(rudder, speed)`` with the shape of ``eta[..., 0]``.
    """
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    v_new = np.asarray(v_new, dtype=float)
    speed = np.hypot(v_new[..., 0], v_new[..., 1])
    psi_d = np.where(speed > stop_speed, np.arctan2(v_new[..., 1], v_new[..., 0]), chi)
    rudder, err = heading_rudder(eta[..., 2], nu[..., 2], psi_d, steering)
    cmd_speed = np.where(speed > stop_speed, speed * np.maximum(turn_speed_fraction, np.cos(err)), 0.0)
    return rudder, np.clip(cmd_speed, 0.0, steering.max_speed)


class LOSGuidance:
    """Line-of-sight waypoint guidance for ``E`` leaders from their senses (own odometry, goal).

    Waypoints: the scenario's path when it ends at the sensed goal, else the goal alone (a
    random arena, or a goal that was moved). The waypoint index is the memory, cleared by
    :meth:`reset`."""

    def __init__(self, steering: SteeringParams, scenario=None, n: int = 1, cruise_speed: float | None = None,
                 goal_radius: float | None = None, acceptance_radius: float = 15.0, slow_down_distance: float = 30.0):
        self.steering = steering
        self.path = None
        if scenario is not None and scenario.random is None:
            self.path = np.asarray(scenario.leader_waypoints, dtype=float)
        self.cruise_speed = float(cruise_speed if cruise_speed is not None
                                  else (scenario.cruise_speed if scenario is not None else 4.0))
        self.goal_radius = float(goal_radius if goal_radius is not None
                                 else (scenario.goal_radius if scenario is not None else 10.0))
        self.acceptance_radius = float(acceptance_radius)
        self.slow_down_distance = float(slow_down_distance)
        self.wp_index = np.zeros(int(n), dtype=np.int64)

    def reset(self, env_mask=None) -> None:
        self.wp_index[slice(None) if env_mask is None else np.asarray(env_mask, dtype=bool)] = 0

    def waypoints(self, goal: np.ndarray) -> np.ndarray:
        """(E, W, 2): the path where it ends at the goal, else the goal alone (W = 1 then for all)."""
        goal = np.asarray(goal, dtype=float)
        if self.path is not None and np.allclose(self.path[-1], goal, atol=1e-3):
            return np.broadcast_to(self.path, (goal.shape[0],) + self.path.shape)
        return goal[:, None, :]

    def act(self, s: LeaderSenses) -> np.ndarray:
        wps = self.waypoints(s.goal)
        if self.wp_index.shape[0] != s.n:
            raise ValueError(f"LOS guidance was built for {self.wp_index.shape[0]} vessels, got senses of {s.n}")
        self.wp_index = i = los_waypoint_index(s.eta[:, :2], wps, np.minimum(self.wp_index, wps.shape[1] - 1),
                                               self.acceptance_radius)
        target = wps[np.arange(s.n), i]
        rudder, speed = los_command(s.eta, s.nu, target, s.goal, self.cruise_speed, self.goal_radius, self.steering,
                                    self.slow_down_distance)
        return np.stack([rudder, speed], axis=-1)


class LOSLeader:
    """:class:`LOSGuidance` as a formation task's ``leader_controller``: ``controller(world)``."""

    def __init__(self, world: World, acceptance_radius: float = 15.0, slow_down_distance: float = 30.0):
        self.world = world
        self.guidance = LOSGuidance(SteeringParams.from_world(world), world.scenario, world.n_envs,
                                    acceptance_radius=acceptance_radius, slow_down_distance=slow_down_distance)

    @property
    def wp_index(self) -> np.ndarray:
        return self.guidance.wp_index

    def reset(self, env_mask=None) -> None:
        self.guidance.reset(env_mask)

    def __call__(self, world: World | None = None) -> np.ndarray:
        return self.guidance.act(leader_senses(world or self.world))


@dataclass(frozen=True)
class PlaceKeeping:
    """Gains of :func:`place_command` (the model-predictive follower's nominal law)."""

    lookahead_m: float = 12.0       # LOS lookahead along a line
    heading_gain: float = 4.0       # rudder per rad of heading error (stiffer than the shared
    yaw_rate_gain: float = 0.3      # law: a place is reached within a metre only on a settled line)
    along_gain: float = 0.4         # 1/s; speed per metre of along-track lag
    moving_speed: float = 0.3       # m/s; a leader slower than this is stopped (its place fixed)
    turn_radius_m: float = 20.8     # the hull's turning circle at full rudder (measured, any speed)
    approach_speed: float = 4.0     # m/s; most speed towards a fixed place, and while turning to it
    clear_speed: float = 3.0        # m/s; straight on while the place is inside the turning circle
    brake_decel: float = 0.6        # m/s^2; the speed profile that stops the hull at the place
    creep_speed: float = 0.3        # m/s; least speed towards a fixed place not yet reached
    park_m: float = 0.6             # m; this close to a fixed place: stop
    overshoot_m: float = 0.7        # m; a fixed place behind and this close: stop (no loop)
    steady_m: float = 1.5           # m; the last metres to a fixed place: hold the heading (at
                                    # creeping speed the rudder only swings the bow about)
    hold_m: float = 1.6             # m; a hull already stopped this close to a fixed place it cannot
    still_speed: float = 0.5        # creep to stays stopped (m/s: "stopped"): the place drifts a few
                                    # cm as the leader's heading settles, and leaving would mean a
                                    # 40-50 m loop; d_e^2 (2 m) is the tolerance of a formed place


def place_command(eta, nu, place, chi, lead_vel, steering: SteeringParams, pk: PlaceKeeping = PlaceKeeping()):
    """Desired heading and speed that bring an under-actuated hull to its place and keep it there.

    ``eta`` (..., 3) own pose, ``nu`` (..., 3) body velocity; ``place`` (..., 2) the expected
    position; ``chi`` (...) the formation's direction; ``lead_vel`` (..., 2) the leader's map
    velocity. The place's *track* is the line through it along ``chi``; ``a`` is the distance
    to the place along it (> 0: the place ahead), ``c`` the own offset to its left.

    * **Leader under way** (at least ``moving_speed``): line-of-sight onto the track,
      ``lookahead_m`` ahead; speed the leader's plus ``along_gain`` times ``a``, in [0, max].
    * **Leader stopped, the place fixed**: a hull turns on a ~20 m circle and cannot crab or go
      astern, and only the position counts, so the place is approached as a point. If it lies
      outside the turning circle on its side, the hull turns to it and runs in on a speed
      profile that stops it there (``sqrt(2 brake_decel d)``, at most ``approach_speed``, at
      least ``creep_speed``); if inside, the hull holds its heading at ``clear_speed`` until the
      place is outside, and then turns to it (a loop instead of an orbit). Within ``park_m``,
      or with the place behind and within ``overshoot_m``, it stops; over the last ``steady_m``
      it holds its heading. A hull already stopped (surge below ``still_speed``) within ``hold_m``
      of a place it cannot creep to (behind it, or inside the turning circle) stays stopped.

    Returns ``(psi_desired, speed)``.
    """
    eta = np.asarray(eta, dtype=float)
    psi = eta[..., 2]
    pos = eta[..., :2]
    chi = np.asarray(chi, dtype=float)
    place = np.asarray(place, dtype=float)
    lead_vel = np.asarray(lead_vel, dtype=float)
    v_lead = np.hypot(lead_vel[..., 0], lead_vel[..., 1])
    rel = place - pos
    # leader under way: LOS onto the track
    t = np.stack([np.cos(chi), np.sin(chi)], axis=-1)
    n = np.stack([-t[..., 1], t[..., 0]], axis=-1)
    a = (rel * t).sum(axis=-1)
    c = -(rel * n).sum(axis=-1)
    psi_track = chi - np.arctan2(c, pk.lookahead_m)
    v_track = np.clip(v_lead + pk.along_gain * a, 0.0, steering.max_speed)
    # the place fixed: a point, reached by turning to it where the turning circle allows
    d = np.hypot(rel[..., 0], rel[..., 1])
    rel_body = body_to_world(-psi, rel)  # the place in the own body frame
    xb, yb = rel_body[..., 0], rel_body[..., 1]
    R = pk.turn_radius_m
    side = np.where(yb >= 0, 1.0, -1.0)
    # 5 % margin: a point on the circle itself is reached only by an exact full-rudder turn
    inside = np.hypot(xb, yb - side * R) < 1.05 * R
    bearing = np.arctan2(yb, xb)
    u = np.asarray(nu, dtype=float)[..., 0]
    stop = (d < pk.park_m) | ((xb < 0) & (d < pk.overshoot_m)) \
        | ((u < pk.still_speed) & (d < pk.hold_m) & ((xb < 0) | inside))
    psi_fix = np.where(stop | inside | (d < pk.steady_m), psi, psi + bearing)
    v_fix = np.minimum(np.sqrt(2.0 * pk.brake_decel * np.maximum(d - pk.park_m / 2, 0.0)),
                       np.where(inside, pk.clear_speed, pk.approach_speed))
    v_fix = np.where(stop, 0.0, np.maximum(v_fix, pk.creep_speed))
    moving = v_lead >= pk.moving_speed
    return (np.where(moving, psi_track, psi_fix),
            np.clip(np.where(moving, v_track, v_fix), 0.0, steering.max_speed))
