"""Classical controllers: a line-of-sight (LOS) guidance leader and F-ORCA followers.

They drive the engine until learned policies exist, and stay as the paper's comparison
baselines. Commands are in the action space: rudder angle (rad, within +-20 deg) and
commanded speed (m/s, within [0, 5]).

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

:class:`LOSLeader` and :class:`FORCAFollowers` are thin batched wrappers over them that
read the state from a :class:`World` (the followers' ``v_new`` is computed by the world).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


class LOSLeader:
    """Line-of-sight waypoint guidance for the virtual leader (batched over a world's environments)."""

    def __init__(self, world: World, acceptance_radius: float = 15.0, slow_down_distance: float = 30.0):
        self.world = world
        self.acceptance_radius = acceptance_radius
        self.slow_down_distance = slow_down_distance
        self.wp_index = np.zeros(world.n_envs, dtype=np.int64)

    def waypoints(self) -> np.ndarray:
        """Waypoints per environment, (E, W, 2): the scenario's path, or just the goal of a random arena."""
        w = self.world
        if w.scenario.random is not None:
            return w.goal[:, None, :]
        return np.broadcast_to(w.scenario.leader_waypoints, (w.n_envs,) + w.scenario.leader_waypoints.shape)

    def reset(self, env_mask=None) -> None:
        mask = slice(None) if env_mask is None else np.asarray(env_mask, dtype=bool)
        self.wp_index[mask] = 0

    def __call__(self, world: World | None = None) -> np.ndarray:
        w = world or self.world
        eta, nu = w.vessels.eta[:, 0], w.vessels.nu[:, 0]
        wps = self.waypoints()
        self.wp_index = i = los_waypoint_index(eta[:, :2], wps, self.wp_index, self.acceptance_radius)
        target = wps[np.arange(w.n_envs), i]
        rudder, speed = los_command(eta, nu, target, w.goal, w.scenario.cruise_speed, w.scenario.goal_radius,
                                    SteeringParams.from_world(w), self.slow_down_distance)
        return np.stack([rudder, speed], axis=-1)


class FORCAFollowers:
    """F-ORCA: formation keeping with ORCA speed selection (the paper's follower baseline)."""

    def __init__(self, world: World, stop_speed: float = 0.15):
        self.world = world
        self.stop_speed = stop_speed

    def __call__(self, world: World | None = None) -> np.ndarray:
        w = world or self.world
        rudder, speed = forca_command(w.vessels.eta[:, 1:], w.vessels.nu[:, 1:], w.obs["orca_velocity"],
                                      w.obs["chi"][:, None], SteeringParams.from_world(w), self.stop_speed)
        return np.stack([rudder, speed], axis=-1)
