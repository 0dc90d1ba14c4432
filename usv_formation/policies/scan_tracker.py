"""Obstacle motion from successive lidar scans: what a follower can know of moving things.

A scan gives ranges only. Per vessel, :class:`ScanTracker` turns each scan's returns into
map-frame points (own pose from odometry), groups neighbouring beams into clusters (one
obstacle, ship side or hull each, as far as 24 beams can tell) and carries them as tracks.

With 24 beams (15 deg apart) a 5 m obstacle at 30 m is lit by one beam, so a centre taken
from each scan jumps from beam to beam as the obstacle moves across them; an alpha-beta
filter on those centres (this module's first tracker) was off by 0.52 m/s (median; 90th
percentile 1.52 m/s) on the circles near a follower. But a return is a point on the
obstacle's rim, and one beam's range, as the rim slides through it, says how fast it
crosses. So each track's velocity comes from a **constant-velocity circle fit** to all its
returns of the last ``window_s`` seconds (:func:`fit_moving_disc`: centre, velocity and
radius by Gauss-Newton, ``|p_i - (c + v t_i)| = r``), which recovers a circle's velocity
almost exactly once the track has ``min_scans`` scans (measured over all circle samples near
a follower: median error 0.00 m/s; the 90th percentile, 3.17 m/s, is new tracks before their
third scan; ``bench/tracker_velocity_error.py``). A track is kept by its returns: a cluster belongs to a
fitted track if one of its returns lies within ``match_m`` of that track's predicted rim,
else to the nearest predicted centre within ``gate``.

A fellow follower's hull is a 4.85 m box that 24 beams light with one beam or none; it fits
no circle and its tracks are short. Where the formation shares the fellows' states, the
caller passes their positions (``known_xy``) and returns within ``known_clear_m`` of one are
left out: that thing is known. Otherwise a small cluster (span below ``small_span_m``) without
an accepted fit is taken to move with the formation: the leader's velocity (the followers
hold places around it), when the caller passes it. Anything else without a fit keeps its
track's last velocity, or starts at rest. Used by the model-predictive follower
(:mod:`usv_formation.policies.mpc`) to predict where returns will be.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.senses import BEAM_ANGLES

__all__ = ["ScanTracker", "scan_points", "cluster_beams", "fit_moving_disc"]


def scan_points(eta: np.ndarray, ranges: np.ndarray, range_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points ``(..., B, 2)`` of the returns and their mask (a beam at the maximum
    range has no return)."""
    r = np.asarray(ranges, dtype=float)
    B = r.shape[-1]
    angles = BEAM_ANGLES if B == len(BEAM_ANGLES) else 2 * math.pi * np.arange(B) / B
    ang = eta[..., 2, None] + angles
    pts = np.stack([eta[..., 0, None] + r * np.cos(ang), eta[..., 1, None] + r * np.sin(ang)], axis=-1)
    return pts, r < range_max - 1e-3


def cluster_beams(pts: np.ndarray, hit: np.ndarray, gap: float, ranges: np.ndarray | None = None,
                  rel_gap: float = 0.0) -> np.ndarray:
    """Cluster labels ``(B,)`` for one scan: -1 for no return, else neighbouring returns (beam
    k and k+1, wrapping) closer than ``gap`` share a label; with ``ranges``, closer than
    ``rel_gap`` times the larger range too (neighbouring beams on one thing lie range x beam
    step apart, so far things need the wider link)."""
    B = len(hit)
    labels = np.full(B, -1, dtype=np.int64)
    if not hit.any():
        return labels
    if hit.all():
        start = 0
    else:  # start after a gap so that a cluster across beam 0 is not split
        start = int(np.flatnonzero(~hit)[0]) + 1
    lab = -1
    prev = None
    for j in range(B):
        k = (start + j) % B
        if not hit[k]:
            prev = None
            continue
        link = gap if ranges is None else max(gap, rel_gap * max(ranges[k], ranges[prev]) if prev is not None else gap)
        if prev is None or np.hypot(*(pts[k] - pts[prev])) > link:
            lab += 1
        labels[k] = lab
        prev = k
    last = (start - 1) % B
    link = gap if ranges is None else max(gap, rel_gap * max(ranges[start], ranges[last]))
    if hit.all() and lab > 0 and np.hypot(*(pts[start] - pts[last])) <= link:
        labels[labels == lab] = labels[start]  # closed ring: the last cluster joins the first
    return labels


def fit_moving_disc(t, points, x0, prior_weights, noise_m: float = 0.3, iterations: int = 8,
                    radius_bounds=(1.0, 12.0)):
    """Constant-velocity circle through returns: ``points`` (n, 2) seen at times ``t`` (n,) (s,
    0 = now) on the rim of a disc of radius r whose centre moves as ``c + v t``. Gauss-Newton on
    ``|p_i - (c + v t_i)| - r`` (each over ``noise_m``), with Gaussian priors pulling the
    unknowns ``x = (c_x, c_y, v_x, v_y, r)`` toward ``x0`` with ``prior_weights`` (1 / sigma).
    Returns ``x``, the fit's RMS residual (m) and the velocity's covariance (2, 2) ((m/s)^2,
    at the solution, the returns at ``noise_m``): a track lit by one beam from afar is a few
    points near a line, which fixes its range rate but leaves its crossing speed to the prior."""
    x = np.array(x0, dtype=float)
    x0 = x.copy()
    w = np.asarray(prior_weights, dtype=float)
    t = np.asarray(t, dtype=float)
    p = np.asarray(points, dtype=float)
    for _ in range(iterations):
        dx = p[:, 0] - (x[0] + x[2] * t)
        dy = p[:, 1] - (x[1] + x[3] * t)
        rho = np.maximum(np.hypot(dx, dy), 1e-6)
        ux, uy = dx / rho, dy / rho
        J = np.stack([-ux, -uy, -ux * t, -uy * t, -np.ones_like(rho)], axis=1)
        A = np.vstack([J / noise_m, np.diag(w)])
        b = np.concatenate([-(rho - x[4]) / noise_m, -(x - x0) * w])
        step = np.linalg.lstsq(A, b, rcond=None)[0]
        x += step
        x[4] = min(max(x[4], radius_bounds[0]), radius_bounds[1])
        if np.abs(step).max() < 1e-3:
            break
    dx = p[:, 0] - (x[0] + x[2] * t)
    dy = p[:, 1] - (x[1] + x[3] * t)
    rho = np.maximum(np.hypot(dx, dy), 1e-6)
    ux, uy = dx / rho, dy / rho
    J = np.stack([-ux, -uy, -ux * t, -uy * t, -np.ones_like(rho)], axis=1) / noise_m
    cov = np.linalg.pinv(J.T @ J + np.diag(w ** 2))
    rms = float(np.sqrt(np.mean((rho - x[4]) ** 2)))
    return x, rms, cov[2:4, 2:4]


class ScanTracker:
    """Per-vessel cluster tracker (module docstring); arrays over ``shape = (E, F)`` vessels.

    A cluster becomes a disc: radius half its span, or, if larger, the radius that fills the
    angle up to half-way to the unlit beams beside it at its range (at least ``min_radius``,
    at most ``max_radius``); centre its nearest return pushed that radius further along the
    beam (a lit arc is the near side of the thing), so that the disc covers the gaps between
    beams and the unseen far side. Its velocity: module docstring."""

    def __init__(self, shape: tuple[int, ...], time_step: float, *, gap: float = 6.0, gate: float = 6.0,
                 match_m: float = 1.5, window_s: float = 6.0, min_scans: int = 3, rms_max: float = 0.3,
                 small_span_m: float = 5.5, max_speed: float = 5.0, min_radius: float = 1.5,
                 max_radius: float = 10.0, max_velocity_sigma: float = 0.5):
        self.shape = tuple(shape)
        self.dt = float(time_step)
        self.gap, self.gate, self.match_m, self.max_speed = float(gap), float(gate), float(match_m), float(max_speed)
        self.window_s, self.min_scans, self.rms_max = float(window_s), int(min_scans), float(rms_max)
        self.small_span_m = float(small_span_m)
        self.max_velocity_sigma = float(max_velocity_sigma)
        self.min_radius, self.max_radius = float(min_radius), float(max_radius)
        self.beam_step = 2 * math.pi / len(BEAM_ANGLES)
        # prior sigmas of a fit: centre 20 m, velocity 3 m/s, radius 6 m (weak: the returns decide)
        self.prior_weights = np.array([1 / 20.0, 1 / 20.0, 1 / 3.0, 1 / 3.0, 1 / 6.0])
        n = int(np.prod(self.shape))
        self._tracks: list[list[dict]] = [[] for _ in range(n)]
        self._t = 0.0  # s, scans seen x time step; track times are only compared with each other
        self.fitted = np.zeros((n, len(BEAM_ANGLES)), dtype=bool)

    def reset(self, env_mask=None) -> None:
        if env_mask is None:
            self._tracks = [[] for _ in self._tracks]
            return
        m = np.zeros(self.shape, dtype=bool)
        m[np.asarray(env_mask, dtype=bool)] = True
        for i in np.flatnonzero(m.reshape(-1)):
            self._tracks[i] = []

    def _disc(self, pts, rng, own, members):
        cp = pts[members]
        span = float(np.hypot(*(cp[:, None, :] - cp[None, :, :]).transpose(2, 0, 1)).max())
        k = members[np.argmin(rng[members])]
        # a thing lit by few beams may reach half-way to the unlit beams beside it: the radius
        # that fills that angle at its range (a far small return is a big unknown)
        half = (0.5 * (len(members) - 1) + 0.5) * self.beam_step
        fill = rng[k] * math.sin(half) / max(1.0 - math.sin(half), 1e-6)
        r = min(max(0.5 * span, fill, self.min_radius), self.max_radius)
        u = (pts[k] - own) / max(rng[k], 1e-9)
        return pts[k] + r * u, r, span

    def _accepted(self, x, rms) -> bool:
        """A fit that explains the returns (RMS residual below ``rms_max``) at a possible speed."""
        return rms < self.rms_max and math.hypot(x[2], x[3]) <= self.max_speed

    def _determined(self, x, v_cov, v_prior):
        """``x`` with its velocity kept only along the axes the returns determine (standard
        deviation below ``max_velocity_sigma``), the prior velocity along the others; None if
        the returns determine no axis. Traced: tracks 40-50 m off, lit by one beam, fitted to
        velocities 2-3 m/s off in the crossing direction, the planner acting on them."""
        lam, vec = np.linalg.eigh(v_cov)
        good = np.sqrt(np.maximum(lam, 0.0)) < self.max_velocity_sigma
        if not good.any():
            return None
        keep = vec[:, good] @ vec[:, good].T
        x = x.copy()
        x[2:4] = v_prior + keep @ (x[2:4] - v_prior)
        return x

    def _match(self, tracks, cp, centre, t):
        best, best_s = None, np.inf
        for j, tr in enumerate(tracks):
            if tr["fit"] is not None:
                x = tr["fit"]
                rim = x[:2] + x[2:4] * (t - tr["t"])
                s = float(np.abs(np.hypot(*(cp - rim).T) - x[4]).min())
                ok = s < self.match_m
            else:
                s = float(np.hypot(*(centre - (tr["centre"] + tr["velocity"] * (t - tr["t"])))))
                ok = s < self.gate
            if ok and s < best_s:
                best, best_s = j, s
        return best

    def update(self, eta: np.ndarray, ranges: np.ndarray, range_max: float, formation_velocity=None,
               known_xy=None, known_clear_m: float = 3.2):
        """Discs from this scan: centres ``(E, F, C, 2)``, radii ``(E, F, C)``, velocities
        ``(E, F, C, 2)`` (map frame, m/s) and mask ``(E, F, C)``, ``C`` = the number of beams
        (at most one cluster per beam). ``formation_velocity`` (E, 2): the formation's (the
        leader's) map velocity, for small clusters without a fit. ``known_xy`` (E, F, G, 2):
        positions of things known otherwise (the fellows' shared states); returns within
        ``known_clear_m`` of one are not tracked (3.2 m: the 4.85 x 2.44 m hull's half-diagonal,
        2.7 m, and the odometry's lag of a step)."""
        pts, hit = scan_points(eta, ranges, range_max)
        if known_xy is not None and np.size(known_xy):
            k = np.asarray(known_xy, dtype=float)
            dk = np.hypot(pts[..., :, None, 0] - k[..., None, :, 0], pts[..., :, None, 1] - k[..., None, :, 1])
            hit = hit & ~(dk < known_clear_m).any(axis=-1)
        B = pts.shape[-2]
        n_v = int(np.prod(pts.shape[:-2]))
        flat_p, flat_h = pts.reshape(n_v, B, 2), hit.reshape(n_v, B)
        own = np.asarray(eta, dtype=float).reshape(n_v, 3)[:, :2]
        rng = np.asarray(ranges, dtype=float).reshape(n_v, B)
        formation_v = None
        if formation_velocity is not None:
            fv = np.asarray(formation_velocity, dtype=float)
            formation_v = np.repeat(fv, n_v // fv.shape[0], axis=0)
        centres = np.zeros((n_v, B, 2))
        radii = np.zeros((n_v, B))
        vel = np.zeros((n_v, B, 2))
        on = np.zeros((n_v, B), dtype=bool)
        self.fitted = np.zeros((n_v, B), dtype=bool)
        self._t += self.dt
        t = self._t
        for i in range(n_v):
            lab = cluster_beams(flat_p[i], flat_h[i], self.gap, rng[i], 1.3 * self.beam_step)
            old, new = self._tracks[i], []
            for c in range(int(lab.max()) + 1):
                members = np.flatnonzero(lab == c)
                cp = flat_p[i][members]
                centre, radius, span = self._disc(flat_p[i], rng[i], own[i], members)
                j = self._match(old, cp, centre, t)
                prev = old[j] if j is not None else None
                ts = np.concatenate([prev["ts"], np.full(len(members), t)]) if prev else np.full(len(members), t)
                ps = np.concatenate([prev["ps"], cp]) if prev else cp.copy()
                keep = ts > t - self.window_s + 1e-9
                ts, ps = ts[keep], ps[keep]
                v = prev["velocity"].copy() if prev else np.zeros(2)
                fit = None
                if len(np.unique(ts)) >= self.min_scans:
                    if prev is not None and prev["fit"] is not None:
                        x0 = prev["fit"].copy()
                        x0[:2] += x0[2:4] * (t - prev["t"])
                    else:
                        x0 = np.array([centre[0], centre[1], v[0], v[1], min(radius, 6.0)])
                    x, rms, cov = fit_moving_disc(ts - t, ps, x0, self.prior_weights)
                    recent = ts > t - self.min_scans * self.dt + 1e-9
                    if not self._accepted(x, rms) and recent.sum() >= 3:
                        # a turning hull moves at no constant velocity over the window: its last scans only
                        x, rms, cov = fit_moving_disc(ts[recent] - t, ps[recent], x0, self.prior_weights)
                    x = self._determined(x, cov, x0[2:4]) if self._accepted(x, rms) else None
                    if x is not None:
                        fit, v = x, x[2:4].copy()
                        self.fitted[i, c] = True
                if fit is None and formation_v is not None and span < self.small_span_m:
                    v = formation_v[i].copy()  # most likely a fellow follower: it moves with the formation
                new.append({"ts": ts, "ps": ps, "fit": fit, "t": t, "centre": centre, "velocity": v})
                centres[i, c], radii[i, c], vel[i, c], on[i, c] = centre, radius, v, True
            self._tracks[i] = new
        lead = pts.shape[:-2]
        return (centres.reshape(lead + (B, 2)), radii.reshape(lead + (B,)), vel.reshape(lead + (B, 2)),
                on.reshape(lead + (B,)))
