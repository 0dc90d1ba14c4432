"""Dynamic window approach (DWA) leader: the paper's second classical collision-avoidance baseline.

Fox, Burgard and Thrun's DWA, for this underactuated hull, once per control period ``dt``:

1. **Dynamic window.** From the current surge speed ``u0`` and yaw rate ``r0`` the reachable
   speeds are ``[max(0, u0 - a_dec dt), min(u_top, u0 + a_acc dt)]`` with ``u_top`` the
   cruise speed (less within ``slow_down_distance`` of the goal: ``cruise * d / slow_down``),
   and for each of the ``n_speeds`` sampled speeds ``u`` the reachable yaw rates are
   ``[r0 - a_r dt, r0 + a_r dt]`` intersected with what the hull can hold at that speed,
   ``|r| <= u / R_min`` (its tightest steady turn; at rest it cannot turn). Should the
   intersection be empty (the vessel turns faster than the hull can hold at the slower speed),
   the window's edge nearest to it is taken: the choice never leaves the dynamic window.
   ``n_yaw_rates`` yaw rates are sampled evenly in it.
2. **Rollout.** Each pair ``(u, r)`` is rolled forward as a constant arc from the current pose
   (exact circular-arc kinematics, sway neglected) to ``n_horizon_points`` evenly spaced times
   up to ``horizon_s``.
3. **Score.** Obstacles are the lidar's returns (beams reading less than the range), put into
   the map frame and treated as static points (a return carries no velocity). The clearance of
   an arc is the smallest distance from its points to the returns. An arc with a clearance
   below ``safety_distance`` is inadmissible; among the admissible ones DWA takes the largest
   ``heading_weight * h + clearance_weight * c + speed_weight * s`` with
   ``h = 1 - |bearing of the goal from the arc's end - heading at the end| / pi`` (in [0, 1];
   1 for an arc that comes within ``goal_radius`` of the goal: it has arrived),
   ``c = min(clearance - safety_distance, clearance_cap) / clearance_cap`` (in [0, 1]) and
   ``s = u / cruise`` (in [0, 1]); first of the best on a tie. If no arc is admissible it takes the
   one with the largest clearance (turn away and slow down as hard as the window allows).
4. **Command.** The speed command is the chosen ``u``. The rudder follows from the hull's
   steady turn, which this model holds to be linear in speed and rudder,
   ``r = u delta / turn_rudder_length`` (measured; see ``params/baselines.yaml``), plus a
   feedback on the yaw-rate error: ``delta = r* L / max(u0, 0.5) + yaw_rate_feedback (r* - r0)``,
   saturated at the rudder's action limit (an actuator limit, not a hidden clip: the window
   already keeps ``r*`` within ``u / R_min``, the full-rudder turn). The 0.5 m/s floor on the
   speed is where the rudder starts to bite; below it the command saturates anyway. Inside
   ``goal_radius`` the command is (0, 0).

The acceleration limits and the turning constants are measured on the vessel model of
``params/vessel.yaml`` (``bench/tune_baselines.py --measure``; the numbers and how they were
taken are beside them in ``params/baselines.yaml``; ``test/test_baselines.py`` checks them
against the model).

What it knows: like the learned leader, only its own pose and velocity, its lidar and the goal.

:func:`dwa_plan` and :func:`dwa_command` are the pure law, batched over any number of
vessels (environments); :class:`DWAPolicy`, the leader policy ``dwa``, runs them on the leader's
senses, batched in the engine and for one vessel in ``leader_node policy:=dwa``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from ..core.guidance import SteeringParams, wrap_angle
from ..core.lidar import beam_angles
from ..core.params import ParameterError, check_range, get_float, get_int
from ..core.senses import BEAM_ANGLES, LeaderSenses
from .apf import BASELINE_PARAMS_OPTION, goal_defaults, load_baseline_params, load_baseline_section
from .base import LeaderContext, LeaderPolicy
from .registry import register_leader_policy

__all__ = ["DWAParams", "dynamic_window", "dwa_plan", "dwa_command", "DWAPolicy"]

# m/s: the speed in the rudder's steady-turn relation is at least this (the rudder bites above it)
_RUDDER_SPEED_FLOOR = 0.5


@dataclass(frozen=True)
class DWAParams:
    """Limits, sampling and weights of the DWA leader (``params/baselines.yaml``, section ``dwa``;
    the defaults are the shipped file's values)."""

    max_surge_accel: float = 1.0  # m/s^2
    max_surge_decel: float = 1.0  # m/s^2
    max_yaw_accel: float = 0.4  # rad/s^2
    min_turn_radius: float = 20.2  # m
    turn_rudder_length: float = 7.5  # m, r = u delta / L in a steady turn
    yaw_rate_feedback: float = 1.0  # rudder rad per rad/s of yaw-rate error
    n_speeds: int = 7
    n_yaw_rates: int = 11
    n_horizon_points: int = 10
    horizon_s: float = 4.0
    heading_weight: float = 1.0
    clearance_weight: float = 2.0
    speed_weight: float = 6.0
    clearance_cap: float = 20.0  # m
    safety_distance: float = 14.0  # m
    slow_down_distance: float = 30.0  # m

    def __post_init__(self):
        pos = dict(low=0.0, high=None, low_inclusive=False)
        for name in ("max_surge_accel", "max_surge_decel", "max_yaw_accel", "min_turn_radius", "turn_rudder_length",
                     "horizon_s", "clearance_cap", "slow_down_distance"):
            check_range(f"dwa.{name}", float(getattr(self, name)), **pos)
        for name in ("yaw_rate_feedback", "heading_weight", "clearance_weight", "speed_weight", "safety_distance"):
            check_range(f"dwa.{name}", float(getattr(self, name)), 0.0, None)
        for name, low in (("n_speeds", 2), ("n_yaw_rates", 2), ("n_horizon_points", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ParameterError(f"parameter 'dwa.{name}' = {v!r} must be an integer >= {low}")

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> "DWAParams":
        sec = load_baseline_section("dwa", path)
        w = "dwa."
        floats = ("max_surge_accel", "max_surge_decel", "max_yaw_accel", "min_turn_radius", "turn_rudder_length",
                  "yaw_rate_feedback", "horizon_s", "heading_weight", "clearance_weight", "speed_weight",
                  "clearance_cap", "safety_distance", "slow_down_distance")
        ints = ("n_speeds", "n_yaw_rates", "n_horizon_points")
        return cls(**{k: get_float(sec, k, where=w) for k in floats}, **{k: get_int(sec, k, where=w) for k in ints})


def dynamic_window(u0, r0, top_speed, params: DWAParams, dt: float):
    """Sampled window: ``(speeds, yaw_rates)`` shaped (..., n_speeds, n_yaw_rates) (see step 1 of the module)."""
    u0 = np.asarray(u0, dtype=float)
    r0 = np.asarray(r0, dtype=float)
    u_lo = np.maximum(0.0, u0 - params.max_surge_decel * dt)
    u_hi = np.maximum(u_lo, np.minimum(top_speed, u0 + params.max_surge_accel * dt))
    frac = np.linspace(0.0, 1.0, params.n_speeds)
    speeds = u_lo[..., None] + (u_hi - u_lo)[..., None] * frac  # (..., S)
    reach = params.max_yaw_accel * dt
    hold = speeds / params.min_turn_radius
    w_lo, w_hi = (r0 - reach)[..., None], (r0 + reach)[..., None]
    lo, hi = np.maximum(w_lo, -hold), np.minimum(w_hi, hold)
    empty = lo > hi
    # an empty intersection: the window's edge nearest to what the hull can hold
    edge = np.where(w_lo > hold, w_lo, w_hi)
    lo, hi = np.where(empty, edge, lo), np.where(empty, edge, hi)
    rfrac = np.linspace(0.0, 1.0, params.n_yaw_rates)
    yaw_rates = lo[..., None] + (hi - lo)[..., None] * rfrac  # (..., S, R)
    return np.broadcast_to(speeds[..., None], yaw_rates.shape), yaw_rates


@njit(cache=True)
def _arc_clearance(eta, speeds, yaw_rates, times, obs_x, obs_y, hit, goal):
    """Constant (u, r) arcs from the poses ``eta`` (N, 3), candidates ``speeds``/``yaw_rates`` (N, K),
    at ``times`` (P,): the smallest distance (N, K) from their points to the lidar returns
    ``obs_x``/``obs_y`` (N, B) where ``hit``, the end points (N, K) x and y, and the smallest
    distance (N, K) of their points to ``goal`` (N, 2).

    A point of the arc at time t: the chord of length ``u t sinc(r t / 2)`` along the mean
    heading ``psi0 + r t / 2`` (exact circular-arc kinematics, sway neglected).
    """
    N, K = speeds.shape
    P = times.shape[0]
    B = obs_x.shape[1]
    clear = np.full((N, K), np.inf)
    end_x = np.empty((N, K))
    end_y = np.empty((N, K))
    to_goal = np.full((N, K), np.inf)
    hx = np.empty(B)
    hy = np.empty(B)
    for n in range(N):
        x0, y0, psi0 = eta[n, 0], eta[n, 1], eta[n, 2]
        m = 0  # the returns of this vessel, packed
        for b in range(B):
            if hit[n, b]:
                hx[m] = obs_x[n, b]
                hy[m] = obs_y[n, b]
                m += 1
        for k in range(K):
            u, r = speeds[n, k], yaw_rates[n, k]
            best = np.inf
            x, y = x0, y0
            for p in range(P):
                half = 0.5 * r * times[p]
                chord = u * times[p] * (math.sin(half) / half if abs(half) > 1e-9 else 1.0)
                x = x0 + chord * math.cos(psi0 + half)
                y = y0 + chord * math.sin(psi0 + half)
                gd = math.hypot(x - goal[n, 0], y - goal[n, 1])
                if gd < to_goal[n, k]:
                    to_goal[n, k] = gd
                for b in range(m):
                    dx, dy = x - hx[b], y - hy[b]
                    d2 = dx * dx + dy * dy
                    if d2 < best:
                        best = d2
            clear[n, k] = math.sqrt(best)
            end_x[n, k] = x
            end_y[n, k] = y
    return clear, end_x, end_y, to_goal


def dwa_plan(eta, nu, ranges, goal_xy, cruise_speed: float, goal_radius: float, params: DWAParams, dt: float,
             range_max: float = 60.0, angles=None) -> dict:
    """One DWA decision for a batch of vessels: ``eta``, ``nu`` (N, 3), ``ranges`` (N, n_beams), ``goal_xy`` (N, 2).

    Returns a dict of arrays: ``speed`` and ``yaw_rate`` (N,) the chosen pair, ``speeds`` and
    ``yaw_rates`` (N, S, R) the sampled window, ``score`` (N, S, R) (``-inf`` where inadmissible),
    ``clearance`` (N, S, R) in m, ``index`` (N,) the flat index of the choice, ``admissible_any`` (N,).
    """
    eta = np.atleast_2d(np.asarray(eta, dtype=float))
    nu = np.atleast_2d(np.asarray(nu, dtype=float))
    ranges = np.atleast_2d(np.asarray(ranges, dtype=float))
    goal = np.atleast_2d(np.asarray(goal_xy, dtype=float))
    N = eta.shape[0]
    if cruise_speed <= 0:
        raise ValueError(f"cruise_speed must be > 0 m/s for DWA's speed score, got {cruise_speed!r}")
    if angles is None:
        angles = beam_angles(ranges.shape[-1])
    g = goal - eta[:, :2]
    dist = np.hypot(g[:, 0], g[:, 1])
    top = cruise_speed * np.minimum(1.0, dist / params.slow_down_distance)
    speeds, yaw_rates = dynamic_window(nu[:, 0], nu[:, 2], top, params, dt)
    S, R = params.n_speeds, params.n_yaw_rates
    flat_u, flat_r = speeds.reshape(N, S * R), yaw_rates.reshape(N, S * R)
    ang = eta[:, 2, None] + np.asarray(angles, dtype=float)
    hit = (ranges < range_max) & np.isfinite(ranges)  # beams without a return are no obstacle
    obs_x = eta[:, 0, None] + np.where(hit, ranges, 0.0) * np.cos(ang)
    obs_y = eta[:, 1, None] + np.where(hit, ranges, 0.0) * np.sin(ang)
    times = params.horizon_s * np.arange(1, params.n_horizon_points + 1) / params.n_horizon_points
    clear, end_x, end_y, to_goal = _arc_clearance(np.ascontiguousarray(eta), np.ascontiguousarray(flat_u),
                                                  np.ascontiguousarray(flat_r), times, obs_x, obs_y, hit,
                                                  np.ascontiguousarray(goal))
    psi_end = eta[:, 2, None] + flat_r * params.horizon_s
    bearing = np.arctan2(goal[:, 1, None] - end_y, goal[:, 0, None] - end_x)
    # an arc that reaches the goal circle has done what the heading term asks for (without this,
    # arcs longer than the remaining distance score best by circling the goal, facing it)
    h = np.where(to_goal < goal_radius, 1.0, 1.0 - np.abs(wrap_angle(bearing - psi_end)) / np.pi)
    c = np.minimum(clear - params.safety_distance, params.clearance_cap) / params.clearance_cap
    s = flat_u / cruise_speed
    score = params.heading_weight * h + params.clearance_weight * c + params.speed_weight * s
    admissible = clear >= params.safety_distance
    score = np.where(admissible, score, -np.inf)
    any_ok = admissible.any(axis=1)
    idx = np.where(any_ok, np.argmax(score, axis=1), np.argmax(clear, axis=1))
    rows = np.arange(N)
    return {"speed": flat_u[rows, idx], "yaw_rate": flat_r[rows, idx], "speeds": speeds, "yaw_rates": yaw_rates,
            "score": score.reshape(N, S, R), "clearance": clear.reshape(N, S, R), "index": idx,
            "admissible_any": any_ok}


def dwa_command(eta, nu, ranges, goal_xy, cruise_speed: float, goal_radius: float, params: DWAParams,
                steering: SteeringParams, dt: float, range_max: float = 60.0, angles=None):
    """DWA leader command for a batch (N vessels): ``(rudder, speed, plan)``, (N,) each, ``plan`` from :func:`dwa_plan`."""
    eta = np.atleast_2d(np.asarray(eta, dtype=float))
    nu = np.atleast_2d(np.asarray(nu, dtype=float))
    plan = dwa_plan(eta, nu, ranges, goal_xy, cruise_speed, goal_radius, params, dt, range_max, angles)
    r_target = plan["yaw_rate"]
    u_now = np.maximum(nu[:, 0], _RUDDER_SPEED_FLOOR)
    lim = steering.rudder_max
    rudder = np.clip(r_target * params.turn_rudder_length / u_now + params.yaw_rate_feedback * (r_target - nu[:, 2]),
                     -lim, lim)
    g = np.atleast_2d(np.asarray(goal_xy, dtype=float)) - eta[:, :2]
    at_goal = np.hypot(g[:, 0], g[:, 1]) < goal_radius
    speed = np.minimum(plan["speed"], steering.max_speed)
    return np.where(at_goal, 0.0, rudder), np.where(at_goal, 0.0, speed), plan


@register_leader_policy("dwa")
class DWAPolicy(LeaderPolicy):
    """The DWA law on the leader's senses (own odometry, lidar, goal), batched. Memoryless: each
    decision depends only on the current senses (``last_plan`` keeps the latest for inspection).

    Steers for the sensed goal (no waypoint path). Options: ``params`` (a :class:`DWAParams`) or
    ``baseline_params`` (a file, section ``dwa``); ``cruise_speed`` and ``goal_radius`` (NaN: the
    scenario's). The dynamic window spans the context's ``time_step``, the control period (a
    node's parameter ``control_period``)."""

    options = {"baseline_params": BASELINE_PARAMS_OPTION}

    def __init__(self, ctx: LeaderContext, n_envs: int = 1, *, params: DWAParams | None = None,
                 baseline_params: str = "", cruise_speed: float = math.nan, goal_radius: float = math.nan,
                 **_ignored):
        self.params = load_baseline_params(DWAParams, params, baseline_params)
        self.control_period = float(ctx.time_step)
        if not (math.isfinite(self.control_period) and self.control_period > 0):
            raise ParameterError(f"parameter 'control_period' must be a number > 0 s, got {ctx.time_step}")
        self.steering = ctx.steering
        self.cruise_speed, self.goal_radius = goal_defaults(ctx, cruise_speed, goal_radius)
        if not (math.isfinite(self.cruise_speed) and self.cruise_speed > 0):
            raise ParameterError(f"parameter 'cruise_speed' must be > 0 m/s for DWA, got {self.cruise_speed}")
        self.last_plan: dict | None = None

    def act(self, senses: LeaderSenses) -> np.ndarray:
        s = senses
        rudder, speed, self.last_plan = dwa_command(s.eta, s.nu, s.ranges, s.goal, self.cruise_speed, self.goal_radius,
                                                    self.params, self.steering, self.control_period, s.range_max,
                                                    BEAM_ANGLES)
        return np.stack([rudder, speed], axis=-1)
