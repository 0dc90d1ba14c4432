"""Test helpers that put a formation into a chosen state (imported by the test modules; test/ is on
sys.path under pytest)."""

from __future__ import annotations

import numpy as np


def followers_beside_places(task, leader_pose, offset_m: float, surge: float = 0.0, leader_surge: float = 0.0):
    """Put the leader on ``leader_pose`` (x, y, psi) at ``leader_surge`` m/s (at rest by default) and
    every follower ``offset_m`` beside its place (along +x), with the leader's heading, at ``surge``
    m/s; then sense, so that the observations are of this state."""
    from usv_formation.core import formation as fm

    w = task.world
    sc = w.scenario
    eta = w.vessels.eta.copy()
    eta[0, 0] = leader_pose
    places = fm.expected_positions(eta[0, 0, :2], eta[0, 0, 2], sc.offsets_d, sc.offsets_theta)
    eta[0, 1:, :2] = places + np.array([offset_m, 0.0])
    eta[0, 1:, 2] = eta[0, 0, 2]
    nu = np.zeros_like(eta)
    nu[0, 1:, 0] = surge
    nu[0, 0, 0] = leader_surge
    w.vessels.reset(eta, nu)
    w.sense(None)
