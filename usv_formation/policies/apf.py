"""Artificial potential field (APF) leader: the paper's classical collision-avoidance baseline.

The law (Khatib's potential field, with a conic attractive well):

- attraction to the goal, of constant magnitude ``attraction_gain`` (dimensionless; the
  force is in units of it): ``F_att = attraction_gain (g - p) / |g - p|``. The quadratic well
  ``k (g - p)`` grows with the distance, and 250 m from the goal it would drown any repulsion;
  the conic well (gradient of ``k |g - p|``) keeps the balance the same all the way;
- repulsion from every lidar return within the influence distance ``rho_0``
  (``influence_distance``): a beam k with range ``rho_k < rho_0`` pushes away from its hit
  point, along minus the beam's direction, with the classic gradient of
  ``U_rep = eta_rep / 2 (1/rho - 1/rho_0)^2``, i.e.
  ``|F_rep,k| = eta_rep (1/rho_k - 1/rho_0) / rho_k^2`` (``repulsion_gain`` = eta_rep, m^2).
  A beam reading the lidar's maximum range (no return) or beyond ``rho_0`` pushes nothing.
  ``rho_k`` is floored at ``min_range`` (0.5 m): a range of 0 means the lidar is inside a
  hull (a collision, the episode is over), where the gradient is infinite;
- ``F = F_att + sum_k F_rep,k``; the heading sought is the direction of ``F``, turned into a
  rudder angle by :func:`usv_formation.core.guidance.heading_rudder`;
- speed ``cruise_speed * min(1, |F| / attraction_gain) * max(turn_speed_fraction, cos(e))``
  (``e`` the heading error), times ``min(1, goal distance / slow_down_distance)``, and 0 (with
  rudder 0) inside ``goal_radius``: the vessel slows down where the repulsion cancels the
  attraction (in front of an obstacle) and while it turns, but keeps ``turn_speed_fraction``
  of the speed so that its rudder keeps working (an underactuated hull at rest cannot turn;
  the reason of ``forca_command``'s floor). The ``min(1, .)`` is a saturation at the cruise
  speed, not a silent clip: a push larger than the attraction steers harder, it does not
  make the vessel faster than its cruise speed.

What it knows: only what the learned leader knows, its own pose and velocity, its 24-beam
lidar and the goal. Obstacles are points where beams hit them; moving obstacles are treated
as static (a lidar return carries no velocity). So it is a purely reactive method, with the
local minima ("zero potential points") the paper ascribes to it.

:func:`apf_command` is the pure law (one vessel or any leading batch axes), :class:`APFPolicy`
the leader policy ``apf`` that runs it on the leader's senses, batched in the engine
(``usv-formation evaluate --policy apf``) and for one vessel in ``leader_node policy:=apf``.
Parameters: section ``apf`` of ``params/baselines.yaml`` (:class:`APFParams`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.guidance import SteeringParams, heading_rudder
from ..core.lidar import beam_angles
from ..core.params import ParameterError, check_range, get_float, get_section, load_ros_params, params_dir
from ..core.senses import BEAM_ANGLES, LeaderSenses
from .base import LeaderContext, LeaderPolicy
from .registry import register_leader_policy

__all__ = ["APFParams", "apf_force", "apf_command", "APFPolicy", "load_baseline_section", "load_baseline_params",
           "BASELINE_PARAMS_OPTION", "goal_defaults"]

BASELINE_PARAMS_OPTION = ("", str, "classical baselines' parameter file (default: shipped params/baselines.yaml)")


def load_baseline_section(section: str, path: str | Path | None = None):
    """The mapping ``section`` of ``params/baselines.yaml`` (or of the file ``path``)."""
    p = load_ros_params(Path(path) if path else params_dir() / "baselines.yaml")
    return get_section(p, section)


@dataclass(frozen=True)
class APFParams:
    """Gains of the APF leader (see the module docstring; ``params/baselines.yaml``, ``apf``).
    The defaults are the shipped file's values."""

    attraction_gain: float = 1.0
    repulsion_gain: float = 8000.0  # eta_rep, m^2
    influence_distance: float = 60.0  # rho_0, m
    min_range: float = 0.5  # m
    turn_speed_fraction: float = 1.0
    slow_down_distance: float = 30.0  # m

    def __post_init__(self):
        check_range("apf.attraction_gain", self.attraction_gain, 0.0, None, low_inclusive=False)
        check_range("apf.repulsion_gain", self.repulsion_gain, 0.0, None)
        check_range("apf.influence_distance", self.influence_distance, 0.0, None, low_inclusive=False)
        check_range("apf.min_range", self.min_range, 0.0, self.influence_distance, low_inclusive=False)
        check_range("apf.turn_speed_fraction", self.turn_speed_fraction, 0.0, 1.0)
        check_range("apf.slow_down_distance", self.slow_down_distance, 0.0, None, low_inclusive=False)

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> "APFParams":
        sec = load_baseline_section("apf", path)
        w = "apf."
        return cls(
            attraction_gain=get_float(sec, "attraction_gain", where=w),
            repulsion_gain=get_float(sec, "repulsion_gain", where=w),
            influence_distance=get_float(sec, "influence_distance", where=w),
            min_range=get_float(sec, "min_range", where=w),
            turn_speed_fraction=get_float(sec, "turn_speed_fraction", where=w),
            slow_down_distance=get_float(sec, "slow_down_distance", where=w),
        )


def apf_force(eta, ranges, goal_xy, params: APFParams, range_max: float = 60.0, angles=None) -> np.ndarray:
    """The total APF force ``F_att + sum_k F_rep,k`` (..., 2) in the map frame.

    ``eta`` (..., 3) = [x, y, psi]; ``ranges`` (..., n_beams) in m, beam k at body angle
    ``angles[k]`` (default ``2 pi k / n_beams``, the package's lidar layout); ``goal_xy`` (..., 2).
    """
    eta = np.asarray(eta, dtype=float)
    ranges = np.asarray(ranges, dtype=float)
    if angles is None:
        angles = beam_angles(ranges.shape[-1])
    ang = eta[..., 2, None] + np.asarray(angles, dtype=float)  # world-frame beam directions
    d = np.asarray(goal_xy, dtype=float) - eta[..., :2]
    dist = np.hypot(d[..., 0], d[..., 1])
    att = params.attraction_gain * d / np.maximum(dist, 1e-9)[..., None]
    rho0 = params.influence_distance
    rho = np.maximum(ranges, params.min_range)
    within = (ranges < rho0) & (ranges < range_max)
    mag = np.where(within, params.repulsion_gain * (1.0 / rho - 1.0 / rho0) / rho ** 2, 0.0)
    # away from the hit point: minus the beam's direction
    rep = -np.stack([(mag * np.cos(ang)).sum(axis=-1), (mag * np.sin(ang)).sum(axis=-1)], axis=-1)
    return att + rep


def apf_command(eta, nu, ranges, goal_xy, cruise_speed, goal_radius, params: APFParams, steering: SteeringParams,
                range_max: float = 60.0, angles=None):
    """APF leader command ``(rudder, speed)`` (shapes of ``eta[..., 0]``); see the module docstring."""
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    force = apf_force(eta, ranges, goal_xy, params, range_max, angles)
    psi_d = np.arctan2(force[..., 1], force[..., 0])
    rudder, err = heading_rudder(eta[..., 2], nu[..., 2], psi_d, steering)
    g = np.asarray(goal_xy, dtype=float) - eta[..., :2]
    dist = np.hypot(g[..., 0], g[..., 1])
    push = np.minimum(1.0, np.hypot(force[..., 0], force[..., 1]) / params.attraction_gain)
    speed = (cruise_speed * push * np.maximum(params.turn_speed_fraction, np.cos(err))
             * np.minimum(1.0, dist / params.slow_down_distance))
    at_goal = dist < goal_radius
    return np.where(at_goal, 0.0, rudder), np.where(at_goal, 0.0, np.minimum(speed, steering.max_speed))


def load_baseline_params(cls, params=None, baseline_params: str = ""):
    """``params`` (an :class:`APFParams`, ``DWAParams``, ...) or, without it, ``cls`` from the file
    ``baseline_params`` (default the shipped ``params/baselines.yaml``); a bad file raises a
    :class:`ParameterError` naming the option ``baseline_params``."""
    if params is not None:
        return params
    try:
        return cls.from_file(baseline_params or None)
    except ParameterError as e:
        raise ParameterError(f"parameter 'baseline_params': {e}") from None


def goal_defaults(ctx: LeaderContext, cruise_speed: float | None, goal_radius: float | None) -> tuple[float, float]:
    """Cruise speed and goal radius: the options, None or NaN meaning the scenario's (else 4 m/s, 10 m)."""
    sc = ctx.scenario

    def unset(v) -> bool:
        return v is None or math.isnan(v)

    cruise = float(sc.cruise_speed if sc is not None else 4.0) if unset(cruise_speed) else float(cruise_speed)
    radius = float(sc.goal_radius if sc is not None else 10.0) if unset(goal_radius) else float(goal_radius)
    return cruise, radius


@register_leader_policy("apf")
class APFPolicy(LeaderPolicy):
    """The APF law on the leader's senses (own odometry, lidar, goal), batched. Memoryless.

    Steers for the sensed goal (a scenario's waypoint path is not followed: the method's
    attraction is to the goal). Options: ``params`` (an :class:`APFParams`) or ``baseline_params``
    (a file, section ``apf``); ``cruise_speed`` and ``goal_radius`` (NaN: the scenario's)."""

    options = {"baseline_params": BASELINE_PARAMS_OPTION}

    def __init__(self, ctx: LeaderContext, n_envs: int = 1, *, params: APFParams | None = None,
                 baseline_params: str = "", cruise_speed: float = math.nan, goal_radius: float = math.nan,
                 **_ignored):
        self.params = load_baseline_params(APFParams, params, baseline_params)
        self.steering = ctx.steering
        self.cruise_speed, self.goal_radius = goal_defaults(ctx, cruise_speed, goal_radius)

    def act(self, senses: LeaderSenses) -> np.ndarray:
        rudder, speed = apf_command(senses.eta, senses.nu, senses.ranges, senses.goal, self.cruise_speed,
                                    self.goal_radius, self.params, self.steering, senses.range_max, BEAM_ANGLES)
        return np.stack([rudder, speed], axis=-1)
