"""True-state features for the followers' centralised critic in training (ours; not an input of any policy).

The shipped critics value a follower from one frame of the followers' observations (36
features each). One frame of lidar ranges carries no motion, so the critic cannot tell a circle
20 m abeam that is crossing the follower's track from one that is drawing away, and it values
both alike: the advantage of slowing early for the one that crosses is lost in that average
(docs/followers.md, "The hits under way"). Centralised training may use what execution cannot
(DESIGN.md, Senses and policies: true states belong to rewards and the training critic), so
``critic_inputs="true_state"`` appends to each follower's observation, for the critic only,
the K nearest moving circles as the world knows them.

Per follower and circle, nearest rim first (``PER_CIRCLE`` = 8 float32), in the follower's body
frame: 1 (present); the centre relative to the hull / 60 m (2); the circle's velocity relative
to the hull's / 5 m/s (2); the radius / 10 m; the time to the closest approach of straight runs
of both at their present velocities, clipped to [0, 30] s, / 30; the rim's distance from the
hull's centre at that approach, clipped to [0, 60] m, / 60. Circles farther than
``RANGE_M`` from the hull (rim) and padding (radius 0) give rows of zeros. Target ships, polygons
and coastlines are not in it: the random arenas that the followers train in have none.
"""

from __future__ import annotations

import numpy as np

from .geometry import closest_approach
from .vessel import body_to_world

__all__ = ["N_CIRCLES", "PER_CIRCLE", "RANGE_M", "CRITIC_INPUTS", "critic_state_size", "circle_features"]

N_CIRCLES = 4
PER_CIRCLE = 8
RANGE_M = 100.0
TIME_CAP_S = 30.0
CRITIC_INPUTS = ("observations", "true_state")


def critic_state_size(critic_inputs: str) -> int:
    """Features the critic gets beyond the observation: 0, or N_CIRCLES * PER_CIRCLE."""
    if critic_inputs not in CRITIC_INPUTS:
        raise ValueError(f"critic_inputs must be one of {list(CRITIC_INPUTS)}, got {critic_inputs!r}")
    return 0 if critic_inputs == "observations" else N_CIRCLES * PER_CIRCLE


def circle_features(eta: np.ndarray, vel: np.ndarray, circles: np.ndarray, circle_vel: np.ndarray) -> np.ndarray:
    """(E, F, N_CIRCLES * PER_CIRCLE) float32 from the followers' poses ``eta`` (E, F, 3: x, y,
    yaw), world velocities ``vel`` (E, F, 2), the circles (E, C, 3: x, y, radius; radius 0 is
    padding) and their velocities (E, C, 2). Layout in the module docstring."""
    eta, vel = np.asarray(eta, float), np.asarray(vel, float)
    circles, circle_vel = np.asarray(circles, float), np.asarray(circle_vel, float)
    E, F = eta.shape[:2]
    rel = circles[:, None, :, :2] - eta[:, :, None, :2]                  # (E, F, C, 2)
    rvel = circle_vel[:, None] - vel[:, :, None]                          # circle relative to hull
    radius = np.broadcast_to(circles[:, None, :, 2], rel.shape[:-1])
    rim = np.hypot(rel[..., 0], rel[..., 1]) - radius
    present = (radius > 0.0) & (rim < RANGE_M)
    t, closest = closest_approach(rel, rvel, TIME_CAP_S)
    closest_rim = np.clip(np.hypot(closest[..., 0], closest[..., 1]) - radius, 0.0, 60.0)
    psi = eta[..., 2, None]  # world -> body frame: rotate by -psi
    rows = np.concatenate([np.ones(rel.shape[:-1] + (1,)), body_to_world(-psi, rel) / 60.0,
                           body_to_world(-psi, rvel) / 5.0,
                           radius[..., None] / 10.0, t[..., None] / TIME_CAP_S, closest_rim[..., None] / 60.0],
                          axis=-1)
    rows = np.where(present[..., None], rows, 0.0)
    order = np.argsort(np.where(present, rim, np.inf), axis=-1, kind="stable")[..., :N_CIRCLES]
    picked = np.take_along_axis(rows, order[..., None], axis=2)          # (E, F, min(C, K), 8)
    out = np.zeros((E, F, N_CIRCLES, PER_CIRCLE), dtype=np.float32)
    out[:, :, :picked.shape[2]] = picked
    return out.reshape(E, F, N_CIRCLES * PER_CIRCLE)
