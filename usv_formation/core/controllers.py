"""Classical controllers: a line-of-sight (LOS) guidance leader and F-ORCA followers.

They drive the engine until learned policies exist, and stay as the paper's comparison
baselines. Both are batched over environments and return commands in the action space:
rudder angle (rad, within +-20 deg) and commanded speed (m/s, within [0, 5]).

- :class:`LOSLeader` steers toward the next waypoint of the scenario's leader path
  (pure line-of-sight to the waypoint, switching at an acceptance radius) with a PD law
  on the heading error, slows down with the remaining distance and stops inside the goal
  radius. It has no collision avoidance: it is a path follower.
- :class:`FORCAFollowers` is the paper's F-ORCA: leader-follower formation keeping in which
  the preferred velocity points to the expected position (eqs. 2-3, ``v_pref = v_leader +
  k (p_expected - p)``) and the velocity actually sought is ORCA's ``v_new`` (eqs. 19-20),
  computed by the world; heading and speed commands then track ``v_new``.
"""

from __future__ import annotations

import math

import numpy as np

from .world import World


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def heading_command(world: World, psi_desired, vessel_slice) -> np.ndarray:
    """PD rudder law on the heading error, saturated at the action limit."""
    eta, nu = world.vessels.eta[:, vessel_slice], world.vessels.nu[:, vessel_slice]
    err = wrap_angle(psi_desired - eta[..., 2])
    lim = world.vp.action_rudder_max
    return np.clip(world.fp.heading_gain * err - world.fp.yaw_rate_gain * nu[..., 2], -lim, lim), err


class LOSLeader:
    """Line-of-sight waypoint guidance for the virtual leader."""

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
        pos = w.vessels.eta[:, 0, :2]
        wps = self.waypoints()
        rows = np.arange(w.n_envs)
        last = wps.shape[1] - 1
        i = np.minimum(self.wp_index, last)
        close = np.hypot(*(wps[rows, i] - pos).T) < self.acceptance_radius
        i = np.where((i < last) & close, i + 1, i)
        self.wp_index = i
        target = wps[rows, i]
        d = target - pos
        psi_d = np.arctan2(d[:, 1], d[:, 0])
        rudder, err = heading_command(w, psi_d, 0)
        dist_goal = np.hypot(*(w.goal - pos).T)
        cruise = w.scenario.cruise_speed
        speed = cruise * np.clip(dist_goal / self.slow_down_distance, 0.0, 1.0) * np.maximum(0.3, np.cos(err))
        at_goal = dist_goal < w.scenario.goal_radius
        speed = np.where(at_goal, 0.0, np.clip(speed, 0.0, w.max_speed))
        rudder = np.where(at_goal | (np.hypot(*d.T) < 1e-6), 0.0, rudder)
        return np.stack([rudder, speed], axis=-1)


class FORCAFollowers:
    """F-ORCA: formation keeping with ORCA speed selection (the paper's follower baseline)."""

    def __init__(self, world: World, stop_speed: float = 0.15):
        self.world = world
        self.stop_speed = stop_speed

    def __call__(self, world: World | None = None) -> np.ndarray:
        w = world or self.world
        v_new = w.obs["orca_velocity"]
        speed = np.hypot(v_new[..., 0], v_new[..., 1])
        # nearly at rest: align with the formation's direction instead of chasing noise
        psi_d = np.where(speed > self.stop_speed, np.arctan2(v_new[..., 1], v_new[..., 0]), w.obs["chi"][:, None])
        rudder, err = heading_command(w, psi_d, slice(1, None))
        cmd_speed = np.where(speed > self.stop_speed, speed * np.maximum(0.0, np.cos(err)), 0.0)
        return np.stack([rudder, np.clip(cmd_speed, 0.0, w.max_speed)], axis=-1)
