"""core.scan_orca: its prepare kernel against the numpy expressions of steps 1-3, to the bit.

The kernel replaced these expressions (they were most of a follower node's step); the learned
followers' observation and F-ORCA both go through it, so it must give the same values exactly,
or the engine's figures would no longer be reproduced by their commands."""

import math

import numpy as np
import pytest

from usv_formation.core import formation as fm
from usv_formation.core.orca import orca_velocities
from usv_formation.core.scan_orca import scan_orca
from usv_formation.core.senses import BEAM_ANGLES, FollowerSenses
from usv_formation.core.vessel import body_to_world
from usv_formation.core.world import FormationParams


def reference(s: FollowerSenses, d, theta, fp, max_speed, time_step, point_radius):
    """Steps 1-3 as numpy expressions on the (E, F) arrays, and ORCA through its checked entry."""
    chi = fm.path_direction(s.leader_eta, s.leader_nu, fp.min_course_speed)
    expected = fm.expected_positions(s.leader_eta[..., :2], chi, d, theta)
    lead_v = body_to_world(s.leader_eta[..., 2], s.leader_nu[..., :2])[..., :2]
    pos = s.eta[..., :2]
    vel = body_to_world(s.eta[..., 2], s.nu[..., :2])[..., :2]
    pref = lead_v[:, None, :] + fp.pref_gain * (expected - pos)
    sp = np.hypot(pref[..., 0], pref[..., 1])
    pref = pref * np.minimum(1.0, max_speed / np.maximum(sp, 1e-12))[..., None]
    r = np.asarray(s.ranges, dtype=float)
    E, F, B = r.shape
    angles = BEAM_ANGLES if B == len(BEAM_ANGLES) else 2 * math.pi * np.arange(B) / B
    ang = s.eta[..., 2, None] + angles
    hit = np.isfinite(r) & (r < s.range_max - 1e-6) & (r >= 0.0)
    rr = np.where(hit, r, 0.0)
    nb_pos = pos[..., None, :] + rr[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    N = E * F
    v_new, feas = orca_velocities(pos.reshape(N, 2), vel.reshape(N, 2), pref.reshape(N, 2),
                                  np.full(N, fp.vessel_radius + fp.radius_margin), np.full(N, max_speed),
                                  nb_pos.reshape(N, B, 2), np.zeros((N, B, 2)), np.full((N, B), point_radius),
                                  np.ones((N, B)), hit.reshape(N, B), None, fp.time_horizon, fp.time_horizon_obst,
                                  time_step, neighbor_dist=fp.neighbor_dist, max_neighbors=B)
    return dict(chi=chi, expected=expected, leader_velocity=lead_v, v_pref=pref, n_neighbors=hit.sum(-1),
                v_new=v_new.reshape(E, F, 2), feasible=feas.reshape(E, F))


def random_senses(rng, E, F, B, dtype=np.float32):
    ranges = rng.uniform(0.5, 80.0, (E, F, B)).astype(dtype)
    ranges[rng.random((E, F, B)) < 0.5] = 60.0  # no return: range_max
    ranges[rng.random((E, F, B)) < 0.05] = np.inf
    speed = rng.choice([0.0, 0.1, 0.19, 0.21, 3.0], (E, 1))  # around min_course_speed
    leader_nu = np.concatenate([speed * np.cos(rng.uniform(-1, 1, (E, 1))), speed * np.sin(rng.uniform(-1, 1, (E, 1))),
                                rng.normal(0, 0.1, (E, 1))], axis=-1)
    return FollowerSenses(np.zeros(E), np.concatenate([rng.normal(0, 30, (E, F, 2)), rng.uniform(-4, 4, (E, F, 1))], -1),
                          rng.normal(0, 1.5, (E, F, 3)), np.zeros((E, F)), ranges,
                          np.concatenate([rng.normal(0, 30, (E, 2)), rng.uniform(-4, 4, (E, 1))], -1), leader_nu, 60.0)


@pytest.mark.parametrize("E,F,B", [(1, 1, 24), (3, 6, 24), (64, 6, 24), (2, 4, 16)])
def test_scan_orca_equals_the_numpy_expressions_to_the_bit(E, F, B):
    fp = FormationParams()
    rng = np.random.default_rng(E * 100 + F * 10 + B)
    for trial in range(30):
        s = random_senses(rng, E, F, B, np.float32 if trial % 2 else np.float64)
        d, theta = rng.uniform(5, 40, F), rng.uniform(-math.pi, math.pi, F)
        got = scan_orca(s, d, theta, fp, 5.0, 0.5, 0.5)
        ref = reference(s, d, theta, fp, 5.0, 0.5, 0.5)
        for name, want in ref.items():
            assert np.array_equal(getattr(got, name), want), (name, trial)


def test_a_non_finite_sense_is_refused_by_name():
    fp = FormationParams()
    s = random_senses(np.random.default_rng(5), 1, 1, 24)
    s.leader_eta[0, 0] = np.nan  # the place, and so v_pref, is NaN: ORCA names it
    with pytest.raises(ValueError, match="argument 'pref' must be finite"):
        scan_orca(s, np.array([10.0]), np.array([2.0]), fp, 5.0, 0.5, 0.5)
