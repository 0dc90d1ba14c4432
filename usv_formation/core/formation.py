"""Formation geometry: expected follower positions and formation errors (paper eqs. 2-5).

A follower i holds the offset (d_i, theta_i) from the virtual leader: distance d_i and
angle theta_i measured counter-clockwise from the leader's direction of travel. Eqs. (2)-(3):

    x_i^Fp = x^V + d_i cos(chi + theta_i)
    y_i^Fp = y^V + d_i sin(chi + theta_i)

where chi = arctan(dy/dx) is the direction of the leader's path. We take chi as the leader's
course over ground when it moves faster than ``min_course_speed`` and its heading psi
otherwise (a stopped or drifting leader has no meaningful path direction). Eq. (4) is the
Euclidean error e_fi of one follower and eq. (5) the mean over the m followers.
"""

from __future__ import annotations

import math

import numpy as np

from .params import ParameterError

LAYOUTS = ("ring", "triangle", "hexagon", "wedge", "line_abreast", "column")


def formation_offsets(layout: str, n_followers: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (d_i, theta_i) of ``n_followers`` in a named layout.

    - ``ring``: a regular polygon centred on the virtual leader, follower 1 ahead
      (``triangle`` and ``hexagon`` are rings of 3 and 6, as in the paper's Figs. 10-11).
      A ring of 2 is abreast (port and starboard), since "ahead and astern" is a column.
    - ``wedge``: pairs behind the leader at +-150 deg, in ranks of ``spacing``.
    - ``line_abreast``: alternating port/starboard at the leader's beam.
    - ``column``: one behind the other.
    Returns ``(d, theta)`` arrays of shape (n_followers,), metres and radians.
    """
    if layout not in LAYOUTS:
        raise ParameterError(f"formation layout {layout!r} is unknown; allowed: {list(LAYOUTS)}")
    if not isinstance(n_followers, (int, np.integer)) or n_followers < 1:
        raise ParameterError(f"formation n_followers must be an integer >= 1, got {n_followers!r}")
    if not (math.isfinite(spacing) and spacing > 0):
        raise ParameterError(f"formation spacing must be a finite number > 0, got {spacing!r}")
    n = int(n_followers)
    if layout == "triangle" and n != 3:
        raise ParameterError(f"formation layout 'triangle' needs 3 followers, got {n}")
    if layout == "hexagon" and n != 6:
        raise ParameterError(f"formation layout 'hexagon' needs 6 followers, got {n}")
    k = np.arange(n)
    if layout in ("ring", "triangle", "hexagon"):
        phase = math.pi / 2 if n == 2 else 0.0
        return np.full(n, float(spacing)), (phase + 2 * math.pi * k / n)
    if layout == "wedge":
        rank = k // 2 + 1
        side = np.where(k % 2 == 0, 1.0, -1.0)
        return spacing * rank.astype(float), side * (5 * math.pi / 6)
    if layout == "line_abreast":
        rank = k // 2 + 1
        side = np.where(k % 2 == 0, 1.0, -1.0)
        return spacing * rank.astype(float), side * (math.pi / 2)
    # column
    return spacing * (k + 1).astype(float), np.full(n, math.pi)


def path_direction(eta: np.ndarray, nu: np.ndarray, min_course_speed: float = 0.2) -> np.ndarray:
    """Direction chi of the leader's path: course over ground, or heading when (nearly) stopped.

    ``eta`` (..., 3) = [x, y, psi], ``nu`` (..., 3) = [u, v, r] in the body frame.
    """
    psi = eta[..., 2]
    u, v = nu[..., 0], nu[..., 1]
    course = psi + np.arctan2(v, u)
    moving = np.hypot(u, v) >= min_course_speed
    return np.where(moving, course, psi)


def expected_positions(leader_xy: np.ndarray, chi: np.ndarray, d: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Eqs. (2)-(3): expected follower positions, shape (..., n_followers, 2).

    ``leader_xy`` (..., 2), ``chi`` (...,), ``d`` and ``theta`` (n_followers,) or broadcastable.
    """
    ang = chi[..., None] + theta
    out = np.empty(ang.shape + (2,), dtype=float)
    out[..., 0] = leader_xy[..., None, 0] + d * np.cos(ang)
    out[..., 1] = leader_xy[..., None, 1] + d * np.sin(ang)
    return out


def follower_errors(expected_xy: np.ndarray, actual_xy: np.ndarray) -> np.ndarray:
    """Eq. (4): e_fi, the distance of each follower from its expected position."""
    diff = expected_xy - actual_xy
    return np.hypot(diff[..., 0], diff[..., 1])


def formation_error(e_fi: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Eq. (5): the formation error e_f, mean of e_fi over the followers (last axis).

    ``mask`` (same shape) selects the followers that count (e.g. ones still afloat); an
    environment with no counted follower gets NaN-free 0.
    """
    if mask is None:
        return e_fi.mean(axis=-1)
    m = mask.sum(axis=-1)
    s = np.where(mask, e_fi, 0.0).sum(axis=-1)
    return np.divide(s, m, out=np.zeros_like(s, dtype=float), where=m > 0)


def formed(e_fi: np.ndarray, speed: np.ndarray, max_error: float, park_error: float = 0.0,
           park_speed: float = 0.2, station_keeping=False) -> np.ndarray:
    """Whether the formation is formed, per environment, from the followers' errors ``e_fi`` and
    speeds ``speed`` (..., F): every follower within ``max_error`` (d_e^2) of its place, or,
    where ``station_keeping`` (a leader holding station) and ``park_error`` > 0 (ours), every
    follower parked: within ``park_error`` m and slower than ``park_speed`` m/s. The one rule of
    the engine's formation task and of ``sim_node``'s outcome."""
    within = (e_fi < max_error).all(axis=-1)
    if not park_error > 0:
        return within
    parked = ((e_fi < park_error) & (speed < park_speed)).all(axis=-1)
    return np.where(station_keeping, parked, within)

