"""How near a hull run straight on comes to moving discs: the one geometry of the speed shields.

A hull of radius ``hull_radius`` at ``pos``, run along its heading at a constant speed, against
discs (obstacle circles, or other hulls) that run straight on at their velocities: the smallest
rim gap over a set of times, for each of several speeds. Both the training-time shield teacher
(:class:`usv_formation.learn.imitation.ShieldTeacher`, from the true states) and the probe's
shields (``bench/reform_probe.py``, from the true states or from the fellows' shared states) ask
this question; each keeps its own rule for which speed to pick from the answers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["straight_run_gaps", "EMPTY_DISC"]

EMPTY_DISC = -np.inf  # a disc radius that never comes near: an empty slot of a padded array


def straight_run_gaps(pos, heading, speeds, times, centres, vel, radii, hull_radius: float) -> np.ndarray:
    """Rim gaps (..., K), m: the hull at ``pos`` (..., 2) run straight along ``heading`` (..., rad)
    at each of ``speeds`` (..., K) m/s for each of ``times`` (T,) s, against discs whose centres
    ``centres`` (..., C, 2) move at ``vel`` (..., C, 2) m/s, radii ``radii`` (..., C) m
    (:data:`EMPTY_DISC` for a slot to ignore): ``|own(t) - centre(t)| - radius - hull_radius``,
    the smallest over the times and the discs (+inf where there is no disc). The leading
    dimensions broadcast, so one set of discs can serve every hull."""
    pos, heading = np.asarray(pos, dtype=float), np.asarray(heading, dtype=float)
    speeds, times = np.asarray(speeds, dtype=float), np.asarray(times, dtype=float)
    centres, vel, radii = (np.asarray(a, dtype=float) for a in (centres, vel, radii))
    if times.ndim != 1:
        raise ValueError(f"parameter 'times' must be one-dimensional, got shape {times.shape}")
    u = np.stack([np.cos(heading), np.sin(heading)], -1)
    run = speeds[..., :, None] * times  # (..., K, T) m along the heading
    own = pos[..., None, None, :] + run[..., None] * u[..., None, None, :]  # (..., K, T, 2)
    disc = centres[..., None, :, :] + vel[..., None, :, :] * times[:, None, None]  # (..., T, C, 2)
    if disc.shape[-2] == 0:
        return np.full(np.broadcast_shapes(own.shape[:-2], radii.shape[:-1] + (1,)), np.inf)
    gap = np.linalg.norm(own[..., None, :] - disc[..., None, :, :, :], axis=-1) - radii[..., None, None, :] - hull_radius
    return gap.min(axis=(-1, -2))
