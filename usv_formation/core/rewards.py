"""Rewards of the virtual leader (eq. 17 and its companions) and of the followers (eqs. 18-23).

All functions are vectorised over any leading shape. Distances in metres, speeds in m/s.
Values default to the paper's Table 1 (loaded from ``params/training.yaml``).

The equations are implemented as printed. Two of them read oddly and are kept literal on
purpose, with the choice exposed as a parameter (``safety_form``, ``proximity_form``):

- eq. (17) gives ``-lambda_s1 * d_m`` between S_1 and the lidar range and ``+lambda_s2 * d_m``
  inside S_1, i.e. it *pays* the leader for being near (but not too near) an obstacle;
  ``safety_form: paper`` keeps that, ``shaped`` uses ``-lambda_s2 * (S_1 - d_m)`` inside S_1
  and 0 outside, a penalty that grows as the obstacle closes in.
- eq. (22) gives ``-lambda_c * d_m`` for 0 < d_m < S_2, a penalty that *shrinks* as the
  obstacle gets closer, while the text says it grows; ``proximity_form: paper`` keeps the
  formula, ``shaped`` uses ``-lambda_c * (S_2 - d_m)``.

Boundary cases the paper leaves open are closed as follows (and tested): eq. 17 takes
``d_m >= R_lidar -> 0`` and ``S_1 <= d_m < R_lidar -> -lambda_s1 d_m``; eq. 18 takes
``e_f >= d_e^2 -> -10``; eq. 21's band is closed, ``v_v^1 <= v_new <= v_v^2 -> +1``, with
``v_v^{1,2} = v -+ speed_band`` around the follower's actual speed v; eqs. 18 and 21 are
active when ``d_m >= S_2``.

The leader's distance, yaw and collision rewards are not printed in the paper (it cites
Cui et al. 2023). Ours: distance ``w_d * (d_{t-1} - d_t)`` (progress toward the goal) plus
``goal_reward`` on arrival; yaw ``w_psi * cos(bearing to goal - psi)``; collision
``collision_reward`` (-1000, as eq. 22 for followers).

The leader's *berth* term is ours and off by default: ``-berth_weight * (berth_distance - d_m)``
while d_m < ``berth_distance``, 0 beyond. Eq. 17 measures the clearance to the leader's own
hull; a leader followed by a formation passes an obstacle at 20 m with the ring's followers
(20 m out) in it (docs/followers.md, "The leader passes everything on port"). ``berth_distance``
is the formation's half-width plus a margin, so that the penalty acts only on those passes
and not, as a larger eq. 17 weight does, on everything within S_1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from .geometry import closest_approach
from .params import ParameterError, get_float, get_section, get_str, load_ros_params, params_dir


@dataclass(frozen=True)
class LeaderRewardParams:
    lidar_range: float = 60.0  # R_radar / R_lidar
    safe_distance: float = 50.4  # S_1
    lambda_s1: float = 1.04
    lambda_s2: float = 1.62
    safety_form: str = "paper"
    distance_weight: float = 2.0
    yaw_weight: float = 0.5
    goal_reward: float = 200.0
    collision_reward: float = -1000.0
    safety_weight: float = 1.0
    berth_distance: float = 0.0  # ours (module docstring): m, 0 = off
    berth_weight: float = 0.0


@dataclass(frozen=True)
class FollowerRewardParams:
    emergency_distance: float = 20.7  # S_2
    lambda_e: float = 1.88
    tolerance_error: float = 0.5  # d_e^1
    max_error: float = 2.0  # d_e^2
    in_tolerance_reward: float = 3.0
    beyond_max_error_reward: float = -10.0
    speed_band: float = 0.5
    in_band_reward: float = 1.0
    lambda_v1: float = 0.77
    lambda_v2: float = 1.25
    lambda_c: float = 1.04
    proximity_form: str = "paper"
    collision_reward: float = -1000.0
    # ours, not the paper's (0 there): paid to every follower in the step the formation succeeds
    # (the leader home, every follower within d_e^2). Eqs. 18-23 reward each follower on its own;
    # nothing pays for the joint end, and the success that ends the episode also ends the
    # in-place followers' +4 a step (docs/followers.md, "A longer horizon and a reward for the end")
    success_reward: float = 0.0
    # ours, off (0): a penalty for being on a collision course with an obstacle circle, from the
    # true states (a reward may use them; the actor does not see them). The followers' hits under
    # way are crossers that had been on a collision course for 10 s while the follower held its
    # place at 4 m/s and slowed only 4-5 s before the hit, too late (docs/followers.md, "The hits
    # under way: how they happen"); eq. 22 acts only inside S_2, this one as soon as the course
    # leads to a hit within collision_course_horizon s
    collision_course_weight: float = 0.0
    collision_course_horizon: float = 10.0  # s
    collision_course_margin: float = 1.0  # m beyond the hull radius
    # ours, off (0): a penalty for a hull within fellow_clearance m (rim to rim) of another vessel of
    # the formation. Eq. 22 counts obstacles only (d_m is not to the fellows), so nothing but the
    # collision itself keeps a follower off its fellows; every try that made stopped followers move
    # again traded their timeouts for follower-follower collisions (docs/followers.md)
    fellow_clearance: float = 0.0  # m
    fellow_weight: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.collision_course_horizon) and self.collision_course_horizon > 0.0):
            raise ParameterError(f"collision_course_horizon must be a finite number > 0 s, got "
                                 f"{self.collision_course_horizon!r}")
        for name in ("fellow_clearance", "fellow_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.fellow_weight > 0.0 and not self.fellow_clearance > 0.0:
            raise ParameterError(f"fellow_weight {self.fellow_weight!r} needs fellow_clearance > 0 m")
        if not (math.isfinite(self.collision_course_weight) and self.collision_course_weight >= 0.0):
            raise ParameterError(f"collision_course_weight must be a finite number >= 0, got "
                                 f"{self.collision_course_weight!r}")


_FORMS = ("paper", "shaped")


def _from_mapping(cls, sec: Mapping[str, Any], where: str):
    kwargs = {}
    for f in fields(cls):
        if f.name.endswith("_form"):
            kwargs[f.name] = get_str(sec, f.name, where=where, choices=_FORMS, default=f.default)
        elif f.name.endswith("reward"):
            kwargs[f.name] = get_float(sec, f.name, where=where, default=f.default)
        else:
            kwargs[f.name] = get_float(sec, f.name, where=where, low=0.0, default=f.default)
    unknown = set(sec) - {f.name for f in fields(cls)}
    if unknown:
        raise ParameterError(f"unknown parameter(s) {sorted(where + u for u in unknown)}; allowed: "
                             f"{[f.name for f in fields(cls)]}")
    return cls(**kwargs)


def load_reward_params(path=None) -> tuple[LeaderRewardParams, FollowerRewardParams]:
    """Read ``rewards.leader`` and ``rewards.follower`` from a training parameter file."""
    params = load_ros_params(path or params_dir() / "training.yaml")
    rew = get_section(params, "rewards")
    lp = _from_mapping(LeaderRewardParams, get_section(rew, "leader", "rewards."), "rewards.leader.")
    fp = _from_mapping(FollowerRewardParams, get_section(rew, "follower", "rewards."), "rewards.follower.")
    if not lp.safe_distance < lp.lidar_range:
        raise ParameterError(f"rewards.leader.safe_distance ({lp.safe_distance}) must be < lidar_range ({lp.lidar_range})")
    if not fp.tolerance_error < fp.max_error:
        raise ParameterError(f"rewards.follower.tolerance_error ({fp.tolerance_error}) must be < max_error ({fp.max_error})")
    return lp, fp


# ---------------------------------------------------------------- leader


def leader_safety_reward(d_m, p: LeaderRewardParams) -> np.ndarray:
    """Eq. (17), R_S^V, from the nearest lidar distance d_m."""
    d_m = np.asarray(d_m, dtype=float)
    if p.safety_form == "paper":
        return np.where(d_m >= p.lidar_range, 0.0,
                        np.where(d_m >= p.safe_distance, -p.lambda_s1 * d_m, p.lambda_s2 * d_m))
    return np.where(d_m >= p.safe_distance, 0.0, -p.lambda_s2 * (p.safe_distance - d_m))


def leader_berth_reward(d_m, p: LeaderRewardParams) -> np.ndarray:
    """Ours (module docstring): ``-berth_weight * max(0, berth_distance - d_m)``."""
    d_m = np.asarray(d_m, dtype=float)
    return -p.berth_weight * np.maximum(0.0, p.berth_distance - d_m)


def leader_reward(d_goal_prev, d_goal, heading_error, d_m, collided, reached, p: LeaderRewardParams):
    """Compound leader reward; returns ``(total, components)``.

    ``heading_error`` is bearing-to-goal minus heading (rad). On collision only the
    collision reward is paid; on arrival the goal reward is added to the shaping terms.
    """
    d_goal_prev = np.asarray(d_goal_prev, dtype=float)
    collided = np.asarray(collided, dtype=bool)
    reached = np.asarray(reached, dtype=bool)
    distance = p.distance_weight * (d_goal_prev - np.asarray(d_goal, dtype=float)) + np.where(reached, p.goal_reward, 0.0)
    yaw = p.yaw_weight * np.cos(np.asarray(heading_error, dtype=float))
    safety = p.safety_weight * leader_safety_reward(d_m, p)
    berth = leader_berth_reward(d_m, p)
    collision = np.where(collided, p.collision_reward, 0.0)
    shaped = distance + yaw + safety + berth
    total = np.where(collided, collision, shaped)
    return total, {"distance": distance, "yaw": yaw, "safety": safety, "berth": berth, "collision": collision}


# ---------------------------------------------------------------- followers


def formation_error_reward(e_f, d_m, p: FollowerRewardParams) -> np.ndarray:
    """Eq. (18), R_e^F, from the follower's own formation error e_f and nearest distance d_m."""
    e_f = np.asarray(e_f, dtype=float)
    d_m = np.asarray(d_m, dtype=float)
    r = np.where(e_f <= p.tolerance_error, p.in_tolerance_reward,
                 np.where(e_f < p.max_error, -p.lambda_e * e_f, p.beyond_max_error_reward))
    return np.where(d_m < p.emergency_distance, 0.0, r)


def speed_reward(v_new, v, d_m, p: FollowerRewardParams) -> np.ndarray:
    """Eq. (21), R_v^F: ORCA's speed |v_new| (eq. 20) against the actual speed v."""
    v_new = np.asarray(v_new, dtype=float)
    v = np.asarray(v, dtype=float)
    diff = np.abs(v_new - v)
    r = np.where(v_new > v + p.speed_band, -p.lambda_v1 * diff,
                 np.where(v_new < v - p.speed_band, -p.lambda_v2 * diff, p.in_band_reward))
    return np.where(np.asarray(d_m, dtype=float) < p.emergency_distance, 0.0, r)


def collision_avoidance_reward(d_m, collided, p: FollowerRewardParams) -> np.ndarray:
    """Eq. (22), R_c^F."""
    d_m = np.asarray(d_m, dtype=float)
    near = (d_m > 0) & (d_m < p.emergency_distance)
    if p.proximity_form == "paper":
        prox = -p.lambda_c * d_m
    else:
        prox = -p.lambda_c * (p.emergency_distance - d_m)
    return np.where(np.asarray(collided, dtype=bool), p.collision_reward, np.where(near, prox, 0.0))


def collision_course_penalty(rel_pos, rel_vel, radius, hull_radius: float, p: FollowerRewardParams):
    """Ours (off unless ``p.collision_course_weight`` > 0): ``-w * max_c (1 - t_c / T) * s_c``
    over the circles c, with, for straight runs of both at their present velocities,
    t_c the time of closest approach in [0, T] (T = ``collision_course_horizon``) and
    ``s_c = clip((r_hull + r_c + margin - d_c) / (r_hull + r_c + margin), 0, 1)`` from the closest
    centre distance d_c. A course that touches a circle's rim plus ``margin`` within T costs, the
    more the nearer and the sooner.

    ``rel_pos`` / ``rel_vel`` (..., C, 2): each circle's centre and velocity relative to the
    follower; ``radius`` (..., C): the circles' radii (0: no circle, never costs). Returns (...)."""
    radius = np.asarray(radius, float)
    T = float(p.collision_course_horizon)
    t, closest = closest_approach(rel_pos, rel_vel, T)
    d = np.hypot(closest[..., 0], closest[..., 1])
    reach = hull_radius + radius + p.collision_course_margin
    severity = np.clip((reach - d) / reach, 0.0, 1.0) * (1.0 - t / T)
    severity = np.where(radius > 0.0, severity, 0.0)
    return -p.collision_course_weight * severity.max(axis=-1, initial=0.0)


def fellow_proximity_penalty(positions, hull_radius: float, p: FollowerRewardParams) -> np.ndarray:
    """Ours (off unless ``p.fellow_weight`` > 0): ``-w * clip((c - g) / c, 0, 1)`` per follower, with
    g the rim gap of its hull to the nearest other vessel of the formation (leader or fellow) and c
    ``fellow_clearance``. ``positions`` (..., V, 2): the vessels, the leader first. Returns (..., V - 1)."""
    pos = np.asarray(positions, dtype=float)
    V = pos.shape[-2]
    d = np.linalg.norm(pos[..., 1:, None, :] - pos[..., None, :, :], axis=-1) - 2.0 * hull_radius  # (..., F, V)
    d[..., np.arange(V - 1), np.arange(1, V)] = np.inf  # not to itself
    gap = d.min(axis=-1)
    c = float(p.fellow_clearance)
    return -p.fellow_weight * np.clip((c - gap) / c, 0.0, 1.0)


def follower_reward(e_f, v_new, v, d_m, collided, p: FollowerRewardParams):
    """Eq. (23): R^F = R_e^F + R_v^F + R_c^F; returns ``(total, components)``."""
    re = formation_error_reward(e_f, d_m, p)
    rv = speed_reward(v_new, v, d_m, p)
    rc = collision_avoidance_reward(d_m, collided, p)
    return re + rv + rc, {"formation": re, "speed": rv, "collision": rc}
