"""ORCA's v_new (eqs. 19-20) from a follower's own senses: the F-ORCA of the paper as a vessel can run it.

For every follower, batched over ``(E, F)`` (a node calls it with ``E = F = 1``):

1. the leader's path direction ``chi`` (:func:`~usv_formation.core.formation.path_direction`:
   course over ground, or heading below ``min_course_speed``) and the expected position
   ``p_exp = p_leader + d_i [cos(chi + theta_i), sin(chi + theta_i)]`` (eqs. 2-3), from the
   leader's odometry;
2. ``v_pref = v_leader + pref_gain (p_exp - p)``, capped at the maximum speed;
3. ORCA with neighbours built from the own lidar: every beam with a return
   (``range < range_max``) gives a static disc of radius ``point_radius`` at the hit point,
   responsibility 1 (the vessel takes the whole avoidance). A lidar return has no velocity
   and no identity, so other followers and moving obstacles count as static discs where the
   beams hit them, and static polygons only where a beam sees them;
4. optionally (``deadlock_bias_deg`` > 0) a deadlock tie-break: when the returns hold the
   vessel to less than half of ``|v_pref|``, ORCA is solved again with ``v_pref`` turned by the
   bias to starboard and to port, and the faster result that makes no less progress along
   ``v_pref`` is kept if it is faster than the plain one (starboard on a tie). A return dead
   ahead on the way to the place is symmetric and plain ORCA then just slows down in front
   of it for good (RVO2's examples perturb ``v_pref`` for the same reason).

The learned followers' observation uses it with the tie-break off; the F-ORCA policy with
it on (20 deg). Nothing here knows the world: the inputs are :class:`~usv_formation.core.senses.FollowerSenses`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from . import formation as fm
from .orca import orca_velocities_preshaped
from .senses import BEAM_ANGLES, FollowerSenses
from .vessel import body_to_world

__all__ = ["ScanORCAResult", "place_from_leader", "scan_orca"]


@dataclass
class ScanORCAResult:
    v_new: np.ndarray  # (E, F, 2) map frame, m/s
    v_pref: np.ndarray  # (E, F, 2)
    expected: np.ndarray  # (E, F, 2)
    chi: np.ndarray  # (E,)
    leader_velocity: np.ndarray  # (E, 2) map frame
    feasible: np.ndarray  # (E, F) bool
    n_neighbors: np.ndarray  # (E, F) lidar returns used
    biased: np.ndarray  # (E, F) bool: the tie-break chose v_new


def place_from_leader(leader_eta, leader_nu, offsets_d, offsets_theta, min_course_speed: float):
    """What a follower knows of its place from the leader's odometry: ``chi`` (E,), the expected
    positions (E, F, 2) for offsets (F,) and the leader's map-frame velocity (E, 2)."""
    leader_eta = np.asarray(leader_eta, dtype=float)
    leader_nu = np.asarray(leader_nu, dtype=float)
    chi = fm.path_direction(leader_eta, leader_nu, min_course_speed)
    expected = fm.expected_positions(leader_eta[..., :2], chi, np.asarray(offsets_d, dtype=float),
                                     np.asarray(offsets_theta, dtype=float))
    return chi, expected, body_to_world(leader_eta[..., 2], leader_nu[..., :2])[..., :2]


@njit(cache=True, error_model="numpy")
def _prepare(leader_eta, leader_nu, eta, nu, ranges, offsets_d, offsets_theta, angles, chi, pref_gain,
             max_speed, range_limit, lead_v, expected, pref, pos, vel, nb_pos, hit):
    """Steps 1-2 and step 3's discs into the given arrays (flat ``N = E * F`` rows for ORCA), for
    the path direction ``chi`` given: the rest of :func:`place_from_leader`, ``pos`` / ``vel`` (map
    frame), the capped ``v_pref``, and per beam the hit flag and the hit point (the own position
    where there is no return). ``chi`` comes from numpy (``formation.path_direction``): numpy's
    ``arctan2`` is its own, not the C library's that numba calls, and differs in the last bit."""
    E, F, B = ranges.shape
    for e in range(E):
        psi, u, v = leader_eta[e, 2], leader_nu[e, 0], leader_nu[e, 1]
        # vessel.body_to_world
        cl, sl = math.cos(psi), math.sin(psi)
        lead_v[e, 0] = cl * u - sl * v
        lead_v[e, 1] = sl * u + cl * v
        for f in range(F):
            n = e * F + f
            ang = chi[e] + offsets_theta[f]  # formation.expected_positions
            expected[e, f, 0] = leader_eta[e, 0] + offsets_d[f] * math.cos(ang)
            expected[e, f, 1] = leader_eta[e, 1] + offsets_d[f] * math.sin(ang)
            x, y, yaw = eta[e, f, 0], eta[e, f, 1], eta[e, f, 2]
            pos[n, 0], pos[n, 1] = x, y
            c, s = math.cos(yaw), math.sin(yaw)
            vel[n, 0] = c * nu[e, f, 0] - s * nu[e, f, 1]
            vel[n, 1] = s * nu[e, f, 0] + c * nu[e, f, 1]
            px = lead_v[e, 0] + pref_gain * (expected[e, f, 0] - x)
            py = lead_v[e, 1] + pref_gain * (expected[e, f, 1] - y)
            sp = np.hypot(px, py)
            den = np.maximum(sp, 1e-12)  # np.maximum / np.minimum: NaN stays NaN (ORCA then names it)
            cap = np.minimum(1.0, max_speed / den)
            pref[e, f, 0] = px * cap
            pref[e, f, 1] = py * cap
            for b in range(B):
                rb = ranges[e, f, b]
                h = np.isfinite(rb) and rb < range_limit and rb >= 0.0
                hit[n, b] = h
                rr = rb if h else 0.0
                a = yaw + angles[b]
                nb_pos[n, b, 0] = x + rr * math.cos(a)
                nb_pos[n, b, 1] = y + rr * math.sin(a)


def _per_follower(x, F: int) -> np.ndarray:
    """An offset array as (F,) float64, contiguous (broadcast from a scalar or (1,) as numpy would)."""
    x = np.asarray(x, dtype=np.float64)
    return x if x.shape == (F,) and x.flags.c_contiguous else np.ascontiguousarray(np.broadcast_to(x, (F,)))


def scan_orca(senses: FollowerSenses, offsets_d, offsets_theta, fp, max_speed: float, time_step: float,
              point_radius: float = 0.5, deadlock_bias_deg: float = 0.0, stop_speed: float = 0.15) -> ScanORCAResult:
    """Steps 1-4 of the module docstring for every follower of ``senses``.

    ``fp``: a :class:`~usv_formation.core.world.FormationParams` (vessel radius and ORCA margin,
    horizons, neighbour distance, preferred-velocity gain, ``min_course_speed``);
    ``time_step``: the control period (ORCA's step for overlapping discs)."""
    s = senses
    E, F = s.shape
    r = np.ascontiguousarray(s.ranges, dtype=np.float64)
    B = r.shape[-1]
    angles = BEAM_ANGLES if B == len(BEAM_ANGLES) else 2 * math.pi * np.arange(B) / B
    N = E * F
    f64 = np.float64
    c = np.ascontiguousarray
    leader_eta, leader_nu = c(s.leader_eta, dtype=f64), c(s.leader_nu, dtype=f64)
    chi = c(fm.path_direction(leader_eta, leader_nu, fp.min_course_speed), dtype=f64)
    lead_v, expected = np.empty((E, 2)), np.empty((E, F, 2))
    pref = np.empty((E, F, 2))
    pos, vel, nb_pos, hit = np.empty((N, 2)), np.empty((N, 2)), np.empty((N, B, 2)), np.empty((N, B), np.bool_)
    # steps 1-2 and the discs of step 3 in one kernel: as numpy expressions on (1, 1) arrays they
    # were most of a node's step; the kernel does the same operations in the same order, so the
    # same values to the bit (test_scan_orca.py checks it against the expressions)
    _prepare(leader_eta, leader_nu, c(s.eta, dtype=f64), c(s.nu, dtype=f64), r,
             _per_follower(offsets_d, F), _per_follower(offsets_theta, F), c(angles, dtype=f64),
             chi, float(fp.pref_gain), float(max_speed), float(s.range_max) - 1e-6, lead_v, expected, pref,
             pos, vel, nb_pos, hit)
    # ORCA's arrays but v_pref, in its argument order (pref goes in after vel)
    arrays = (pos, vel, np.full(N, float(fp.vessel_radius + fp.radius_margin)), np.full(N, float(max_speed)), nb_pos,
              np.zeros((N, B, 2)), np.full((N, B), float(point_radius)), np.ones((N, B)), hit)

    def solve(v_pref, idx=None):
        # the arrays are built here, so orca_velocities' shape checks are skipped (a node's step
        # is one vessel, where they cost twice the kernel); the kernel still checks every value
        a = arrays if idx is None else [c(x[idx]) for x in arrays]
        return orca_velocities_preshaped(a[0], a[1], c(v_pref, dtype=f64), *a[2:], float(fp.time_horizon),
                                         float(fp.time_horizon_obst), float(time_step), float(fp.neighbor_dist), B)

    pref_f = pref.reshape(N, 2)
    v_new, feasible = solve(pref_f)
    biased = np.zeros(N, dtype=bool)
    k = hit.sum(axis=-1)
    if deadlock_bias_deg:
        sp_pref = np.hypot(pref_f[:, 0], pref_f[:, 1])
        blocked = (k > 0) & (sp_pref > stop_speed) & (np.hypot(v_new[:, 0], v_new[:, 1]) < 0.5 * sp_pref)
        idx = np.flatnonzero(blocked)
        if idx.size:
            u = pref_f[idx] / sp_pref[idx, None]
            progress = np.einsum("ij,ij->i", v_new[idx], u)
            best = np.hypot(v_new[idx, 0], v_new[idx, 1])
            out_v, out_f, out_b = v_new[idx].copy(), feasible[idx].copy(), np.zeros(idx.size, dtype=bool)
            for sign in (-1.0, 1.0):  # starboard first: it wins a tie
                a = sign * math.radians(abs(deadlock_bias_deg))
                ca, sa = math.cos(a), math.sin(a)
                p = pref_f[idx]
                rot = np.stack([ca * p[:, 0] - sa * p[:, 1], sa * p[:, 0] + ca * p[:, 1]], axis=-1)
                v2, f2 = solve(rot, idx)
                sp2 = np.hypot(v2[:, 0], v2[:, 1])
                better = (np.einsum("ij,ij->i", v2, u) >= progress - 1e-9) & (sp2 > best + 1e-9)
                out_v[better], out_f[better], out_b[better], best[better] = v2[better], f2[better], True, sp2[better]
            v_new[idx], feasible[idx], biased[idx] = out_v, out_f, out_b
    return ScanORCAResult(v_new.reshape(E, F, 2), pref, expected, chi, lead_v, feasible.reshape(E, F),
                          k.reshape(E, F), biased.reshape(E, F))
