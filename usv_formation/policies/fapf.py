"""F-APF followers: leader-follower formation control with potential-field collision avoidance.

The paper's follower line of eq. 25, ``u_i = epsilon sum_j a_ij (x_j - x_i - r_ij) + beta R_i``
with the repulsion ``R_i = sum_l alpha (x_i - x_ob^l)`` of eq. 24, as implemented here:

- **Consensus term.** The neighbour set of follower i holds the (virtual) leader only,
  ``a_i0 = 1``: ``x_0 - x_i - r_i0 = p_exp,i - p_i`` with ``p_exp,i`` the expected position of
  eqs. 2-5 (the leader's position plus the offset ``(d_i, theta_i)`` turned by the path direction
  ``chi``). A follower has no channel to the other followers (on ROS it knows only its own
  odometry and lidar and the leader's odometry), so the other followers enter through the
  repulsion alone. Optionally (``leader_velocity_feedforward`` = 1) the leader's velocity is
  added, as F-ORCA's preferred velocity does (``v_pref = v_leader + k (p_exp - p)``): without it a
  pure proportional law trails a leader moving at ``U`` by ``U / epsilon``; 0 is eq. 25 as
  printed. The tuning run chose the value in ``params/baselines.yaml``.
- **Repulsion, eq. 24.** The paper leaves ``alpha`` open. Here the obstacles ``x_ob^l`` are the
  follower's lidar returns (obstacles, ships, coastlines and the other followers' hulls,
  everything its 24 beams hit) and ``alpha`` is a distance weight within an influence radius
  ``rho_0`` (``influence_distance``)::

      alpha(d_l) = (1/d_l - 1/rho_0) / d_l   for d_l < rho_0,  else 0,   d_l = |x_i - x_ob^l|

  so each return pushes along the unit vector away from it with magnitude
  ``1/d_l - 1/rho_0`` (1/m): zero at the edge of the influence region, growing without bound
  as the hull closes in, like the gradient of Khatib's barrier. ``beta`` (``repulsion_gain``,
  m^2/s) turns it into a velocity. ``d_l`` is floored at ``min_range`` (a range of 0 means a
  collision, where the push is infinite).
- **Velocity to command.** The velocity ``u_i`` (map frame, m/s) above the maximum speed
  (5 m/s, the action limit) is scaled down to it, keeping its direction (said, not silent: it
  is the speed the hull can make). Then :func:`usv_formation.core.guidance.forca_command`
  steers along it, exactly as F-ORCA steers along ``v_new``: heading the velocity's direction
  (or the formation's direction ``chi`` when it is below ``stop_speed``), speed its magnitude
  times the cosine of the heading error but at least ``turn_speed_fraction`` of it (a hull
  that stops cannot turn; see ``forca_command``).

:func:`fapf_velocity` and :func:`fapf_command` are the pure law for any leading batch axes;
:class:`FAPFPolicy` runs them on the followers' senses, in the engine and in ``follower_node`` alike.
Parameters: section ``fapf`` of ``params/baselines.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.guidance import SteeringParams, forca_command
from ..core.lidar import beam_angles
from ..core.params import check_range, get_float
from ..core.scan_orca import place_from_leader
from ..core.senses import BEAM_ANGLES, FollowerSenses
from .apf import BASELINE_PARAMS_OPTION, load_baseline_params, load_baseline_section
from .base import FollowerContext, FollowerPolicy
from .registry import register_follower_policy

__all__ = ["FAPFParams", "fapf_repulsion", "fapf_velocity", "fapf_command", "FAPFPolicy"]


@dataclass(frozen=True)
class FAPFParams:
    """Gains of the F-APF followers (module docstring; ``params/baselines.yaml``, section ``fapf``;
    the defaults are the shipped file's values)."""

    consensus_gain: float = 1.0  # epsilon, 1/s
    repulsion_gain: float = 5.0  # beta, m^2/s
    influence_distance: float = 24.0  # rho_0, m
    leader_velocity_feedforward: float = 0.0  # 0: eq. 25 as printed, 1: plus the leader's velocity
    min_range: float = 0.5  # m
    stop_speed: float = 0.15  # m/s
    turn_speed_fraction: float = 0.4

    def __post_init__(self):
        check_range("fapf.consensus_gain", self.consensus_gain, 0.0, None, low_inclusive=False)
        check_range("fapf.repulsion_gain", self.repulsion_gain, 0.0, None)
        check_range("fapf.influence_distance", self.influence_distance, 0.0, None, low_inclusive=False)
        check_range("fapf.leader_velocity_feedforward", self.leader_velocity_feedforward, 0.0, 1.0)
        check_range("fapf.min_range", self.min_range, 0.0, self.influence_distance, low_inclusive=False)
        check_range("fapf.stop_speed", self.stop_speed, 0.0, None)
        check_range("fapf.turn_speed_fraction", self.turn_speed_fraction, 0.0, 1.0)

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> "FAPFParams":
        sec = load_baseline_section("fapf", path)
        names = ("consensus_gain", "repulsion_gain", "influence_distance", "leader_velocity_feedforward",
                 "min_range", "stop_speed", "turn_speed_fraction")
        return cls(**{k: get_float(sec, k, where="fapf.") for k in names})


def fapf_repulsion(eta, ranges, params: FAPFParams, range_max: float = 60.0, angles=None) -> np.ndarray:
    """Eq. 24 as implemented: ``R_i = sum_l alpha(d_l) (x_i - x_ob^l)`` (..., 2), 1/m, map frame.

    ``eta`` (..., 3), ``ranges`` (..., n_beams) with beam k at body angle ``angles[k]``
    (default ``2 pi k / n_beams``). ``x_i - x_ob^l = -d_l (cos, sin)(psi + angle_l)``.
    """
    eta = np.asarray(eta, dtype=float)
    ranges = np.asarray(ranges, dtype=float)
    if angles is None:
        angles = beam_angles(ranges.shape[-1])
    ang = eta[..., 2, None] + np.asarray(angles, dtype=float)
    rho0 = params.influence_distance
    d = np.maximum(ranges, params.min_range)
    within = (ranges < rho0) & (ranges < range_max)
    push = np.where(within, 1.0 / d - 1.0 / rho0, 0.0)  # alpha(d) * d: the magnitude per return
    return -np.stack([(push * np.cos(ang)).sum(axis=-1), (push * np.sin(ang)).sum(axis=-1)], axis=-1)


def fapf_velocity(eta, ranges, expected_xy, leader_velocity, params: FAPFParams, max_speed: float,
                  range_max: float = 60.0, angles=None):
    """The F-APF velocity of eq. 25 (..., 2) in the map frame, scaled down to ``max_speed`` if above it.

    Returns ``(velocity, unscaled)``: the second is ``epsilon (p_exp - p) + ff v_leader + beta R``
    before the speed limit (for tests and diagnostics).
    """
    eta = np.asarray(eta, dtype=float)
    err = np.asarray(expected_xy, dtype=float) - eta[..., :2]
    v = (params.consensus_gain * err + params.leader_velocity_feedforward * np.asarray(leader_velocity, dtype=float)
         + params.repulsion_gain * fapf_repulsion(eta, ranges, params, range_max, angles))
    sp = np.hypot(v[..., 0], v[..., 1])
    scale = np.where(sp > max_speed, max_speed / np.maximum(sp, 1e-12), 1.0)
    return v * scale[..., None], v


def fapf_command(eta, nu, ranges, expected_xy, leader_velocity, chi, params: FAPFParams, steering: SteeringParams,
                 range_max: float = 60.0, angles=None):
    """F-APF command ``(rudder, speed, velocity)``: the eq. 25 velocity steered by ``forca_command``."""
    v, _ = fapf_velocity(eta, ranges, expected_xy, leader_velocity, params, steering.max_speed, range_max, angles)
    rudder, speed = forca_command(eta, nu, v, chi, steering, params.stop_speed, params.turn_speed_fraction)
    return rudder, speed, v


@register_follower_policy("fapf")
class FAPFPolicy(FollowerPolicy):
    """F-APF (eqs. 24-25) from the followers' senses: consensus toward the expected position
    (from the leader's odometry) plus repulsion from the own lidar returns. Memoryless.

    ``params``: an :class:`FAPFParams`, or ``baseline_params``: a parameter file (default the
    shipped ``params/baselines.yaml``, section ``fapf``)."""

    options = {"baseline_params": BASELINE_PARAMS_OPTION}

    def __init__(self, ctx: FollowerContext, n_envs: int = 1, *, params: FAPFParams | None = None,
                 baseline_params: str = "", **_ignored):
        self.ctx = ctx
        self.params = load_baseline_params(FAPFParams, params, baseline_params)
        self.steering = ctx.steering
        self.last: dict | None = None

    def act(self, senses: FollowerSenses) -> np.ndarray:
        c = self.ctx
        chi, expected, lead_v = place_from_leader(senses.leader_eta, senses.leader_nu, c.offsets_d, c.offsets_theta,
                                                  c.fp.min_course_speed)
        rudder, speed, v = fapf_command(senses.eta, senses.nu, senses.ranges, expected, lead_v[:, None, :],
                                        chi[:, None], self.params, self.steering, senses.range_max, BEAM_ANGLES)
        self.last = {"expected": expected, "chi": chi, "velocity": v}  # diagnostics of the last call
        return np.stack([rudder, speed], axis=-1)
