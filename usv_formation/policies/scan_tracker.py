"""Obstacle motion from successive lidar scans: what a follower can know of moving things.

A scan gives ranges only. Per vessel, :class:`ScanTracker` turns each scan's returns into
map-frame points (own pose from odometry), groups neighbouring beams into clusters (one
obstacle, ship side or hull each, as far as 24 beams can tell), and matches every cluster to
the nearest prediction of the previous scan's tracks; an alpha-beta filter (``alpha``,
``beta``) corrects each track's position and velocity by the innovation. A cluster seen for
the first time, or farther than ``gate`` from every prediction, starts at rest.

With 24 beams (15 deg apart) a 5 m obstacle at 30 m is lit by one beam, so its measured
centre jumps from beam to beam as it moves across them: motion along the beam (range rate)
is seen at once, motion across it only on average over several beam crossings. The filter's
small ``beta`` averages those jumps; the velocity is capped at ``max_speed``. Used by the
model-predictive follower (:mod:`usv_formation.policies.mpc`) to predict where returns will be.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.senses import BEAM_ANGLES

__all__ = ["ScanTracker", "scan_points", "cluster_beams"]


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


class ScanTracker:
    """Per-vessel cluster tracker (module docstring); arrays over ``shape = (E, F)`` vessels.

    A cluster becomes a disc: radius half its span, or, if larger, the radius that fills the
    angle up to half-way to the unlit beams beside it at its range (at least ``min_radius``,
    at most ``max_radius``); centre its nearest return pushed that radius further along the
    beam (a lit arc is the near side of the thing), so that the disc covers the gaps between
    beams and the unseen far side."""

    def __init__(self, shape: tuple[int, ...], time_step: float, *, gap: float = 6.0, gate: float = 6.0,
                 alpha: float = 0.5, beta: float = 0.08, max_speed: float = 5.0, min_radius: float = 1.5, max_radius: float = 10.0):
        self.shape = tuple(shape)
        self.dt = float(time_step)
        self.gap, self.gate, self.alpha, self.max_speed = float(gap), float(gate), float(alpha), float(max_speed)
        self.beta = float(beta)
        self.min_radius, self.max_radius = float(min_radius), float(max_radius)
        self.beam_step = 2 * math.pi / len(BEAM_ANGLES)
        n = int(np.prod(self.shape))
        self._prev = [None] * n  # per vessel: (centres (C, 2), velocities (C, 2))

    def reset(self, env_mask=None) -> None:
        if env_mask is None:
            self._prev = [None] * len(self._prev)
            return
        m = np.zeros(self.shape, dtype=bool)
        m[np.asarray(env_mask, dtype=bool)] = True
        for i in np.flatnonzero(m.reshape(-1)):
            self._prev[i] = None

    def update(self, eta: np.ndarray, ranges: np.ndarray, range_max: float):
        """Discs from this scan: centres ``(E, F, C, 2)``, radii ``(E, F, C)``, velocities
        ``(E, F, C, 2)`` (map frame, m/s) and mask ``(E, F, C)``, ``C`` = the number of beams
        (at most one cluster per beam)."""
        pts, hit = scan_points(eta, ranges, range_max)
        B = pts.shape[-2]
        n_v = int(np.prod(pts.shape[:-2]))
        flat_p, flat_h = pts.reshape(n_v, B, 2), hit.reshape(n_v, B)
        own = np.asarray(eta, dtype=float).reshape(n_v, 3)[:, :2]
        rng = np.asarray(ranges, dtype=float).reshape(n_v, B)
        centres = np.zeros((n_v, B, 2))
        radii = np.zeros((n_v, B))
        vel = np.zeros((n_v, B, 2))
        on = np.zeros((n_v, B), dtype=bool)
        for i in range(n_v):
            lab = cluster_beams(flat_p[i], flat_h[i], self.gap, rng[i], 1.3 * self.beam_step)
            n = int(lab.max()) + 1
            if n == 0:
                self._prev[i] = (np.zeros((0, 2)), np.zeros((0, 2)))
                continue
            cent = np.empty((n, 2))
            rad = np.empty(n)
            for c in range(n):
                members = np.flatnonzero(lab == c)
                cp = flat_p[i][members]
                span = np.hypot(*(cp[:, None, :] - cp[None, :, :]).transpose(2, 0, 1)).max()
                k = members[np.argmin(rng[i, members])]
                # a thing lit by few beams may reach half-way to the unlit beams beside it: the
                # radius that fills that angle at its range (a far small return is a big unknown)
                half = (0.5 * (len(members) - 1) + 0.5) * self.beam_step
                fill = rng[i, k] * math.sin(half) / max(1.0 - math.sin(half), 1e-6)
                r = min(max(0.5 * span, fill, self.min_radius), self.max_radius)
                u = (flat_p[i][k] - own[i]) / max(rng[i, k], 1e-9)
                cent[c] = flat_p[i][k] + r * u
                rad[c] = r
            # alpha-beta filter per track: predict, match to the nearest prediction, correct
            cv = np.zeros((n, 2))
            cp_ = cent.copy()
            prev = self._prev[i]
            if prev is not None and len(prev[0]):
                pred = prev[0] + prev[1] * self.dt
                d = np.hypot(*(cent[:, None, :] - pred[None, :, :]).transpose(2, 0, 1))
                j = d.argmin(axis=1)
                ok = d[np.arange(n), j] < self.gate
                innov = cent - pred[j]
                cp_[ok] = (pred[j] + self.alpha * innov)[ok]
                cv[ok] = (prev[1][j] + (self.beta / self.dt) * innov)[ok]
                sp = np.hypot(cv[:, 0], cv[:, 1])
                cv *= np.minimum(1.0, self.max_speed / np.maximum(sp, 1e-12))[:, None]
            self._prev[i] = (cp_, cv)
            centres[i, :n], radii[i, :n], vel[i, :n], on[i, :n] = cent, rad, cv, True
        lead = pts.shape[:-2]
        return (centres.reshape(lead + (B, 2)), radii.reshape(lead + (B,)), vel.reshape(lead + (B, 2)),
                on.reshape(lead + (B,)))
