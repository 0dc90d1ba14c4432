"""Batched 2D lidar for the USVs (numpy + numba, no ROS, no torch).

Beam layout
-----------
Each vessel carries one planar lidar at its reference point ``(x, y)``, looking all around.
Beam ``k`` of ``n_beams`` (default :data:`N_BEAMS` = 24, i.e. every 15 degrees) points at
body-frame angle ``2*pi*k/n_beams``, counter-clockwise from the bow (body x forward, y left):
beam 0 is dead ahead, beam 6 to port (left), beam 12 astern, beam 18 to starboard (right).
In the world frame beam ``k`` points along ``psi + 2*pi*k/n_beams``.

Each reading is the distance along the beam to the first surface it meets among all
obstacle shapes, or ``max_range`` (default :data:`MAX_RANGE` = 60 m) when nothing is closer.
If the lidar origin is on or inside a circle or box (a collision) every beam reads 0.

Shapes
------
See :mod:`usv_formation.core.geometry`: ``circles (E, C, 3)``, ``segments (S_E, S, 4)``
with ``S_E`` in ``{1, E}``, ``boxes (E, B, 5)``, padding slots are never hit, and
``self_box`` names each vessel's own hull, which its own beams ignore (other vessels'
hulls are seen).

sensor_msgs/LaserScan
---------------------
``ranges[e, v]`` maps one-to-one onto a LaserScan in the vessel's body frame (ROS REP 103:
x forward, y left, angles counter-clockwise about z): ``angle_min = 0``,
``angle_increment = 2*pi/n_beams`` (2*pi/24), ``angle_max = 2*pi*(n_beams-1)/n_beams``,
``range_min = 0``, ``range_max = max_range`` (60), ``ranges = ranges[e, v]`` (as float32).
A "no return" reads exactly ``max_range``; a publisher following REP 117 may turn those
into ``+inf``.

Implementation
--------------
One numba ``prange`` over the ``E*V`` vessels. Each shape is first moved into the vessel's
body frame and reduced to a bounding circle: shapes whose bounding circle lies wholly
beyond ``max_range`` are skipped, and otherwise only the beams inside the angular window
the bounding circle subtends (plus a tiny margin) are ray-tested, and only while the shape
could still beat that beam's current reading.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .geometry import _as_float, _prepare_self_box, _prepare_shapes

__all__ = ["N_BEAMS", "MAX_RANGE", "beam_angles", "scan"]

#: Default number of beams (every 15 degrees).
N_BEAMS = 24
#: Default maximum range, metres.
MAX_RANGE = 60.0

_TWO_PI = 2.0 * math.pi
# Beam windows are found with _fast_atan2 (error <= 1.2e-5 rad, checked in the tests) and
# widened by this margin (radians) on each side, so no beam that can hit is left out; the
# exact ray tests then decide, so the approximation never reaches the ranges.
_WINDOW_MARGIN = 1e-4
_HALF_PI = 0.5 * math.pi
# atan(t) ~= t * P(t^2) on [0, 1]; own least-squares fit, max error 1.14e-5 rad.
_AT1 = 0.99986633
_AT3 = -0.33030478
_AT5 = 0.18015928
_AT7 = -0.08515632
_AT9 = 0.0208451


def beam_angles(n_beams: int = N_BEAMS) -> np.ndarray:
    """Body-frame beam angles ``(n_beams,)``: beam ``k`` at ``2*pi*k/n_beams`` counter-clockwise
    from the bow (beam 0 forward; with 24 beams, beam 6 port/left, 18 starboard/right)."""
    n = _check_n_beams(n_beams)
    return _TWO_PI * np.arange(n, dtype=np.float64) / n


def _check_n_beams(n_beams) -> int:
    if isinstance(n_beams, (bool, np.bool_)) or not isinstance(n_beams, (int, np.integer)):
        raise ValueError(f"n_beams must be a positive integer; got {n_beams!r}")
    if n_beams < 1:
        raise ValueError(f"n_beams must be a positive integer; got {n_beams}")
    return int(n_beams)


# --------------------------------------------------------------------------- ray tests
# All in the vessel's body frame: the ray starts at the origin with unit direction (bx, by).


@njit(cache=True, inline="always")
def _fast_atan2(y, x):
    """atan2(y, x) in [-pi, pi] to within 1.2e-5 rad (used only to pick beam windows)."""
    ax = abs(x)
    ay = abs(y)
    if ay <= ax:
        if ax == 0.0:
            return 0.0
        t = ay / ax
        t2 = t * t
        a = t * (_AT1 + t2 * (_AT3 + t2 * (_AT5 + t2 * (_AT7 + t2 * _AT9))))
    else:
        t = ax / ay
        t2 = t * t
        a = _HALF_PI - t * (_AT1 + t2 * (_AT3 + t2 * (_AT5 + t2 * (_AT7 + t2 * _AT9))))
    if x < 0.0:
        a = math.pi - a
    if y < 0.0:
        a = -a
    return a


@njit(cache=True, inline="always")
def _arc_window(start, span, inv_dth, n):
    """Beam index range [lo, hi] (unwrapped) covering the arc [start, start + span] radians,
    widened by the margin; the whole circle when it would cover every beam."""
    lo = math.ceil((start - _WINDOW_MARGIN) * inv_dth)
    hi = math.floor((start + span + _WINDOW_MARGIN) * inv_dth)
    if hi - lo + 1 >= n:
        return 0, n - 1
    return lo, hi


@njit(cache=True, inline="always")
def _window(lx, ly, k0, radius, inv_dth, n):
    """Beam index range [lo, hi] (unwrapped, may be negative) that can meet a bounding circle
    of ``radius`` at body-frame offset (lx, ly), ``k0 = |(lx, ly)|^2 - radius^2 > 0``.

    The half-width asin(radius / dist) is bounded from above by its tangent
    radius / sqrt(k0) (and by pi/2), which needs no trigonometry.
    """
    phi = _fast_atan2(ly, lx)
    half = radius / math.sqrt(k0)
    if half > _HALF_PI:
        half = _HALF_PI
    return _arc_window(phi - half, 2.0 * half, inv_dth, n)


@njit(cache=True, inline="always")
def _wrap(k, n):
    """k mod n for -n <= k < 2n (window bounds never leave that range)."""
    if k < 0:
        return k + n
    if k >= n:
        return k - n
    return k


@njit(cache=True, inline="always")
def _ray_circle(lx, ly, k0, radius, bx, by):
    """Ray vs circle centred at (lx, ly), origin outside it; ``k0 = |l|^2 - r^2 > 0``."""
    b = lx * bx + ly * by
    if b <= 0.0:
        return np.inf
    perp = lx * by - ly * bx
    disc = radius * radius - perp * perp
    if disc < 0.0:
        return np.inf
    # t = b - sqrt(disc), written without cancellation.
    return k0 / (b + math.sqrt(disc))


@njit(cache=True, inline="always")
def _ray_segment(ax, ay, ex, ey, bx, by):
    """Ray vs segment from (ax, ay) with extent (ex, ey)."""
    den = bx * ey - by * ex
    if den != 0.0:
        t = (ax * ey - ay * ex) / den
        s = (ax * by - ay * bx) / den
        if t >= 0.0 and s >= 0.0 and s <= 1.0:
            return t
        return np.inf
    # Parallel: only a collinear segment can be met, at its nearest point ahead.
    if ax * by - ay * bx != 0.0:
        return np.inf
    t1 = ax * bx + ay * by
    t2 = (ax + ex) * bx + (ay + ey) * by
    lo = min(t1, t2)
    hi = max(t1, t2)
    if hi < 0.0:
        return np.inf
    return max(lo, 0.0)


@njit(cache=True, inline="always")
def _ray_box(ox, oy, c, s, hl, hb, bx, by):
    """Ray vs box, origin (ox, oy) already in the box frame and outside the box; (c, s) is the
    box's rotation relative to the body frame.

    Only the (at most two) faces that face the origin can be where the ray enters a convex
    box, so those are the only ones tried, each with a single division.
    """
    dx = c * bx + s * by
    dy = -s * bx + c * by
    if ox > hl:
        if dx < 0.0:
            t = (hl - ox) / dx
            if abs(oy + t * dy) <= hb:
                return t
    elif ox < -hl:
        if dx > 0.0:
            t = (-hl - ox) / dx
            if abs(oy + t * dy) <= hb:
                return t
    if oy > hb:
        if dy < 0.0:
            t = (hb - oy) / dy
            if abs(ox + t * dx) <= hl:
                return t
    elif oy < -hb:
        if dy > 0.0:
            t = (-hb - oy) / dy
            if abs(ox + t * dx) <= hl:
                return t
    return np.inf


# --------------------------------------------------------------------------- kernel


@njit(cache=True, parallel=True)
def _scan_kernel(poses, circles, segments, boxes, box_aux, self_box, cos_b, sin_b, max_range, out):
    E = poses.shape[0]
    V = poses.shape[1]
    n = cos_b.shape[0]
    C = circles.shape[1]
    SE = segments.shape[0]
    S = segments.shape[1]
    B = boxes.shape[1]
    inv_dth = n / (2.0 * math.pi)
    for i in prange(E * V):
        e = i // V
        v = i - e * V
        x = poses[e, v, 0]
        y = poses[e, v, 1]
        cp = math.cos(poses[e, v, 2])
        sp = math.sin(poses[e, v, 2])
        for k in range(n):
            out[e, v, k] = max_range
        inside = False

        # ---- circles
        for j in range(C):
            r = circles[e, j, 2]
            if r <= 0.0:
                continue
            wx = circles[e, j, 0] - x
            wy = circles[e, j, 1] - y
            dd = wx * wx + wy * wy
            k0 = dd - r * r
            if k0 <= 0.0:
                inside = True
                break
            dist = math.sqrt(dd)
            near = dist - r
            if near >= max_range:
                continue
            lx = cp * wx + sp * wy
            ly = -sp * wx + cp * wy
            lo, hi = _window(lx, ly, k0, r, inv_dth, n)
            for kk in range(lo, hi + 1):
                k = _wrap(kk, n)
                if near >= out[e, v, k]:
                    continue
                t = _ray_circle(lx, ly, k0, r, cos_b[k], sin_b[k])
                if t < out[e, v, k]:
                    out[e, v, k] = t

        # ---- boxes
        if not inside:
            own = self_box[e, v]
            for j in range(B):
                hl = boxes[e, j, 3]
                if hl <= 0.0 or j == own:
                    continue
                wx = boxes[e, j, 0] - x
                wy = boxes[e, j, 1] - y
                dd = wx * wx + wy * wy
                rad = box_aux[e, j, 2]
                if dd >= (max_range + rad) * (max_range + rad):
                    continue
                hb = boxes[e, j, 4]
                cy = box_aux[e, j, 0]
                sy = box_aux[e, j, 1]
                # Lidar origin in the box frame (world offset -w rotated by -yaw).
                ox = -(cy * wx + sy * wy)
                oy = -(-sy * wx + cy * wy)
                qx = abs(ox) - hl
                qy = abs(oy) - hb
                if qx <= 0.0 and qy <= 0.0:
                    inside = True
                    break
                # Exact distance to the box: a lower bound on every beam's hit.
                near = math.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2)
                if near >= max_range:
                    continue
                # Box rotation relative to the body frame: yaw - psi.
                c = cy * cp + sy * sp
                s = sy * cp - cy * sp
                if dd <= rad * rad:
                    lo = 0
                    hi = n - 1
                else:
                    lx = cp * wx + sp * wy
                    ly = -sp * wx + cp * wy
                    lo, hi = _window(lx, ly, dd - rad * rad, rad, inv_dth, n)
                for kk in range(lo, hi + 1):
                    k = _wrap(kk, n)
                    if near >= out[e, v, k]:
                        continue
                    t = _ray_box(ox, oy, c, s, hl, hb, cos_b[k], sin_b[k])
                    if t < out[e, v, k]:
                        out[e, v, k] = t

        if inside:
            for k in range(n):
                out[e, v, k] = 0.0
            continue

        # ---- segments
        es = e % SE
        for j in range(S):
            gx = segments[es, j, 2] - segments[es, j, 0]
            gy = segments[es, j, 3] - segments[es, j, 1]
            if gx == 0.0 and gy == 0.0:
                continue
            wx = segments[es, j, 0] - x
            wy = segments[es, j, 1] - y
            # Body frame: start a, extent g.
            ax = cp * wx + sp * wy
            ay = -sp * wx + cp * wy
            ex = cp * gx + sp * gy
            ey = -sp * gx + cp * gy
            ee = ex * ex + ey * ey
            ae = ax * ex + ay * ey
            # Nearest point of the segment to the lidar.
            u = -ae / ee
            if u < 0.0:
                u = 0.0
            elif u > 1.0:
                u = 1.0
            qx = ax + u * ex
            qy = ay + u * ey
            near2 = qx * qx + qy * qy
            if near2 >= max_range * max_range:
                continue
            near = math.sqrt(near2)
            if near == 0.0:
                lo = 0
                hi = n - 1
            else:
                # Clip to the part within max_range, then take its exact angular span.
                aa = ax * ax + ay * ay
                disc = ae * ae - ee * (aa - max_range * max_range)
                sq = math.sqrt(max(disc, 0.0))
                u0 = max((-ae - sq) / ee, 0.0)
                u1 = min((-ae + sq) / ee, 1.0)
                p0x = ax + u0 * ex
                p0y = ay + u0 * ey
                p1x = ax + u1 * ex
                p1y = ay + u1 * ey
                cr = p0x * p1y - p0y * p1x
                if cr >= 0.0:
                    start = _fast_atan2(p0y, p0x)
                else:
                    start = _fast_atan2(p1y, p1x)
                span = _fast_atan2(abs(cr), p0x * p1x + p0y * p1y)
                lo, hi = _arc_window(start, span, inv_dth, n)
            for kk in range(lo, hi + 1):
                k = _wrap(kk, n)
                if near >= out[e, v, k]:
                    continue
                t = _ray_segment(ax, ay, ex, ey, cos_b[k], sin_b[k])
                if t < out[e, v, k]:
                    out[e, v, k] = t


def _box_aux(boxes: np.ndarray) -> np.ndarray:
    """Per box ``[cos(yaw), sin(yaw), bounding radius]`` ``(E, B, 3)``, once per call."""
    aux = np.empty(boxes.shape[:2] + (3,))
    np.cos(boxes[..., 2], out=aux[..., 0])
    np.sin(boxes[..., 2], out=aux[..., 1])
    np.hypot(boxes[..., 3], boxes[..., 4], out=aux[..., 2])
    return aux


_BEAM_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _beam_dirs(n: int) -> tuple[np.ndarray, np.ndarray]:
    dirs = _BEAM_CACHE.get(n)
    if dirs is None:
        a = beam_angles(n)
        dirs = (np.ascontiguousarray(np.cos(a)), np.ascontiguousarray(np.sin(a)))
        _BEAM_CACHE[n] = dirs
    return dirs


def scan(
    poses,
    circles,
    segments,
    boxes,
    self_box=None,
    n_beams: int = N_BEAMS,
    max_range: float = MAX_RANGE,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Lidar ranges ``(E, V, n_beams)`` for vessels at ``poses (E, V, 3)`` rows ``[x, y, psi]``.

    ``circles (E, C, 3)``, ``segments (S_E, S, 4)`` (``S_E`` 1 or E), ``boxes (E, B, 5)`` as in
    :mod:`usv_formation.core.geometry` (each may be ``None``); ``self_box`` ``(V,)`` or
    ``(E, V)`` ints, the index of each vessel's own hull in ``boxes`` or -1 (``None``: all
    -1). See the module docstring for the beam layout and LaserScan mapping. ``out``, if
    given, must be a writable C-contiguous float64 ``(E, V, n_beams)`` array; it is filled
    and returned. Raises ``ValueError`` naming the offending argument.
    """
    n = _check_n_beams(n_beams)
    if isinstance(max_range, (bool, np.bool_)) or not isinstance(
        max_range, (int, float, np.integer, np.floating)
    ):
        raise ValueError(f"max_range must be a positive finite number; got {max_range!r}")
    max_range = float(max_range)
    if not (math.isfinite(max_range) and max_range > 0.0):
        raise ValueError(f"max_range must be a positive finite number; got {max_range}")
    poses = _as_float("poses", poses, 3, 3)
    E, V = poses.shape[0], poses.shape[1]
    circles, segments, boxes = _prepare_shapes(E, circles, segments, boxes)
    sb = _prepare_self_box(self_box, E, V, boxes.shape[1])
    if out is None:
        out = np.empty((E, V, n))
    else:
        if not isinstance(out, np.ndarray) or out.dtype != np.float64:
            raise ValueError(f"out must be a float64 numpy array; got {type(out).__name__} "
                             f"{getattr(out, 'dtype', '')}".rstrip())
        if out.shape != (E, V, n):
            raise ValueError(f"out must have shape (E={E}, V={V}, n_beams={n}); got {out.shape}")
        if not (out.flags.c_contiguous and out.flags.writeable):
            raise ValueError("out must be C-contiguous and writable")
    box_aux = _box_aux(boxes)
    cos_b, sin_b = _beam_dirs(n)
    _scan_kernel(poses, circles, segments, boxes, box_aux, sb, cos_b, sin_b, max_range, out)
    return out
