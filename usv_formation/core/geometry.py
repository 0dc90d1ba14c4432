"""Point-to-shape geometry for the batched engine (numpy + numba, no ROS, no torch).

Conventions: world frame ENU (x east, y north, metres), yaw counter-clockwise from +x in
radians, float64 throughout.

Obstacle shapes, shared with :mod:`usv_formation.core.lidar` (E = number of environments):

``circles``  ``(E, C, 3)`` rows ``[x, y, radius]``; ``radius <= 0`` is an unused padding slot.
``segments`` ``(S_E, S, 4)`` rows ``[x1, y1, x2, y2]``; ``S_E`` is 1 (shared by every env, e.g.
             a coastline) or ``E``; env ``e`` uses ``segments[e % S_E]``. A zero-length
             segment is padding. Polygons and polylines become segments through
             :func:`polygon_to_segments`; several of them are stacked with :func:`pack_segments`.
``boxes``    ``(E, B, 5)`` rows ``[cx, cy, yaw, half_length, half_beam]``: oriented rectangles
             (hulls of target ships and of the USVs themselves), ``half_length`` along the
             box's own x axis (its bow direction). ``half_length <= 0`` is padding.

``self_box`` is ``(V,)`` or ``(E, V)`` integers: the index in ``boxes`` of vessel ``v``'s own
hull (``-1`` for none); that box is ignored for vessel ``v``. ``None`` means no exclusion.

Any of ``circles``/``segments``/``boxes`` may be ``None`` (no shapes of that kind).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = [
    "point_segment_distance",
    "point_box_distance",
    "box_corners",
    "polygon_to_segments",
    "pack_segments",
    "clearance",
    "clearance_with_index",
    "closest_approach",
    "KIND_NONE",
    "KIND_CIRCLE",
    "KIND_SEGMENT",
    "KIND_BOX",
]

#: Shape kinds reported by :func:`clearance_with_index`.
KIND_NONE = -1
KIND_CIRCLE = 0
KIND_SEGMENT = 1
KIND_BOX = 2


# --------------------------------------------------------------------------- validation
# Shared with lidar.py. All checks are O(size) numpy; the error text names the argument.


def _as_float(name: str, a, ndim: int, last: int | None) -> np.ndarray:
    """Return ``a`` as a C-contiguous float64 array of ``ndim`` dims (last dim ``last``)."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise ValueError(f"{name} must be a real numeric array; got dtype {arr.dtype}")
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        want = "(" + ", ".join(["N"] * (ndim - 1) + [str(last) if last is not None else "N"]) + ")"
        raise ValueError(f"{name} must have shape {want}; got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    _check_finite(name, arr)
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    if arr.size and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        idx = tuple(int(i) for i in bad)
        raise ValueError(f"{name} must be finite; got {arr[idx]} at index {idx}")


def _prepare_shapes(E: int, circles, segments, boxes):
    """Validate the three shape arrays against ``E`` environments; ``None`` -> empty."""
    if circles is None:
        circles = np.zeros((E, 0, 3))
    else:
        circles = _as_float("circles", circles, 3, 3)
        if circles.shape[0] != E:
            raise ValueError(f"circles must have shape (E={E}, C, 3); got {circles.shape}")
    if segments is None:
        segments = np.zeros((1, 0, 4))
    else:
        segments = _as_float("segments", segments, 3, 4)
        if segments.shape[0] not in (1, E) or segments.shape[0] == 0:
            raise ValueError(
                f"segments must have shape (1, S, 4) or (E={E}, S, 4); got {segments.shape}"
            )
    if boxes is None:
        boxes = np.zeros((E, 0, 5))
    else:
        boxes = _as_float("boxes", boxes, 3, 5)
        if boxes.shape[0] != E:
            raise ValueError(f"boxes must have shape (E={E}, B, 5); got {boxes.shape}")
        used = boxes[..., 3] > 0.0
        neg = used & (boxes[..., 4] < 0.0)
        if neg.any():
            idx = tuple(int(i) for i in np.argwhere(neg)[0])
            raise ValueError(
                f"boxes half_beam must be >= 0 where half_length > 0; got "
                f"{boxes[idx + (4,)]} at index {idx + (4,)}"
            )
    return circles, segments, boxes


def _prepare_self_box(self_box, E: int, V: int, B: int) -> np.ndarray:
    """Return ``self_box`` as a C-contiguous (E, V) int64 array, validated against B."""
    if self_box is None:
        return np.full((E, V), -1, dtype=np.int64)
    sb = np.asarray(self_box)
    if sb.dtype.kind not in "iu":
        raise ValueError(f"self_box must be an integer array; got dtype {sb.dtype}")
    if sb.shape == (V,):
        sb = np.broadcast_to(sb, (E, V))
    elif sb.shape != (E, V):
        raise ValueError(f"self_box must have shape (V={V},) or (E={E}, V={V}); got {sb.shape}")
    if sb.size:
        lo, hi = sb.min(), sb.max()
        if lo < -1 or hi >= B:
            bad = sb[(sb < -1) | (sb >= B)].flat[0]
            raise ValueError(
                f"self_box entries must be -1 or a box index in [0, {B - 1}]; got {int(bad)}"
            )
    return np.ascontiguousarray(sb, dtype=np.int64)


# --------------------------------------------------------------------------- scalar helpers


@njit(cache=True)
def point_segment_distance(px, py, x1, y1, x2, y2):
    """Distance from point (px, py) to the segment (x1, y1)-(x2, y2).

    A zero-length segment is treated as the point (x1, y1) (the batched functions skip such
    segments as padding instead).
    """
    ex = x2 - x1
    ey = y2 - y1
    wx = px - x1
    wy = py - y1
    ee = ex * ex + ey * ey
    if ee > 0.0:
        u = (wx * ex + wy * ey) / ee
        if u < 0.0:
            u = 0.0
        elif u > 1.0:
            u = 1.0
        wx -= u * ex
        wy -= u * ey
    return math.sqrt(wx * wx + wy * wy)


@njit(cache=True)
def _point_box_distance_cs(px, py, cx, cy, c, s, hl, hb):
    """Like :func:`point_box_distance` with the yaw given as its cosine and sine."""
    dx = px - cx
    dy = py - cy
    qx = abs(c * dx + s * dy) - hl
    qy = abs(-s * dx + c * dy) - hb
    if qx < 0.0:
        qx = 0.0
    if qy < 0.0:
        qy = 0.0
    return math.sqrt(qx * qx + qy * qy)


@njit(cache=True)
def point_box_distance(px, py, cx, cy, yaw, half_length, half_beam):
    """Distance from (px, py) to the oriented rectangle's boundary; 0 on or inside it."""
    return _point_box_distance_cs(
        px, py, cx, cy, math.cos(yaw), math.sin(yaw), half_length, half_beam
    )


# --------------------------------------------------------------------------- array helpers


def box_corners(boxes) -> np.ndarray:
    """Corners of oriented boxes ``(..., 5)`` -> ``(..., 4, 2)``.

    Order (counter-clockwise in the box frame): front-right ``(+hl, -hb)``, front-left
    ``(+hl, +hb)``, rear-left ``(-hl, +hb)``, rear-right ``(-hl, -hb)``. Padding boxes
    (``half_length <= 0``) are not masked; callers drop them.
    """
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim < 1 or b.shape[-1] != 5:
        raise ValueError(f"boxes must have shape (..., 5); got {b.shape}")
    cx, cy, yaw, hl, hb = (b[..., i] for i in range(5))
    c, s = np.cos(yaw), np.sin(yaw)
    lx = np.stack([hl, hl, -hl, -hl], axis=-1)
    ly = np.stack([-hb, hb, hb, -hb], axis=-1)
    c, s, cx, cy = (a[..., None] for a in (c, s, cx, cy))
    return np.stack([cx + c * lx - s * ly, cy + s * lx + c * ly], axis=-1)


def polygon_to_segments(vertices, closed: bool = True) -> np.ndarray:
    """Vertices ``(n, 2)`` of a polygon (``closed``) or polyline -> segments ``(n or n-1, 4)``.

    A closed polygon needs at least 3 vertices, an open polyline at least 2. Repeating the
    first vertex at the end of a closed polygon is harmless (it yields a zero-length,
    never-hit segment).
    """
    v = _as_float("vertices", vertices, 2, 2)
    need = 3 if closed else 2
    if v.shape[0] < need:
        kind = "a closed polygon" if closed else "an open polyline"
        raise ValueError(f"vertices must hold at least {need} points for {kind}; got {v.shape[0]}")
    nxt = np.roll(v, -1, axis=0) if closed else v[1:]
    start = v if closed else v[:-1]
    return np.ascontiguousarray(np.concatenate([start, nxt], axis=1))


def pack_segments(groups) -> np.ndarray:
    """Stack per-env segment lists (each ``(n_i, 4)``) into ``(len(groups), max n_i, 4)``,
    padding with zero-length segments. ``pack_segments([coast])`` gives a shared ``(1, S, 4)``.
    """
    arrs = [_as_float(f"groups[{i}]", g, 2, 4) for i, g in enumerate(groups)]
    if not arrs:
        raise ValueError("groups must hold at least one segment array")
    out = np.zeros((len(arrs), max(a.shape[0] for a in arrs), 4))
    for i, a in enumerate(arrs):
        out[i, : a.shape[0]] = a
    return out


# --------------------------------------------------------------------------- clearance


@njit(cache=True, parallel=True)
def _clearance_kernel(points, circles, segments, boxes, box_cs, self_box, dist, kind, index):
    E = points.shape[0]
    V = points.shape[1]
    C = circles.shape[1]
    SE = segments.shape[0]
    S = segments.shape[1]
    B = boxes.shape[1]
    for i in prange(E * V):
        e = i // V
        v = i - e * V
        px = points[e, v, 0]
        py = points[e, v, 1]
        best = np.inf
        bk = -1
        bi = -1
        for c in range(C):
            r = circles[e, c, 2]
            if r <= 0.0:
                continue
            dx = circles[e, c, 0] - px
            dy = circles[e, c, 1] - py
            d = math.sqrt(dx * dx + dy * dy) - r
            if d < 0.0:
                d = 0.0
            if d < best:
                best = d
                bk = 0
                bi = c
        es = e % SE
        for s in range(S):
            x1 = segments[es, s, 0]
            y1 = segments[es, s, 1]
            x2 = segments[es, s, 2]
            y2 = segments[es, s, 3]
            if x1 == x2 and y1 == y2:
                continue
            d = point_segment_distance(px, py, x1, y1, x2, y2)
            if d < best:
                best = d
                bk = 1
                bi = s
        own = self_box[e, v]
        for b in range(B):
            hl = boxes[e, b, 3]
            if hl <= 0.0 or b == own:
                continue
            d = _point_box_distance_cs(
                px, py, boxes[e, b, 0], boxes[e, b, 1], box_cs[e, b, 0], box_cs[e, b, 1],
                hl, boxes[e, b, 4],
            )
            if d < best:
                best = d
                bk = 2
                bi = b
        dist[e, v] = best
        kind[e, v] = bk
        index[e, v] = bi


def clearance_with_index(points, circles, segments, boxes, self_box=None):
    """Like :func:`clearance`, also saying which shape is nearest.

    Returns ``(dist, kind, index)``, each ``(E, V)``: ``dist`` float64 as in :func:`clearance`;
    ``kind`` int64 one of ``KIND_CIRCLE`` (0), ``KIND_SEGMENT`` (1), ``KIND_BOX`` (2) or
    ``KIND_NONE`` (-1, no shape at all); ``index`` the slot of that shape in its array
    (``-1`` with ``KIND_NONE``). Ties go to circles, then segments, then boxes, then the
    lowest slot.
    """
    pts = _as_float("points", points, 3, 2)
    E, V = pts.shape[0], pts.shape[1]
    circles, segments, boxes = _prepare_shapes(E, circles, segments, boxes)
    sb = _prepare_self_box(self_box, E, V, boxes.shape[1])
    dist = np.empty((E, V))
    kind = np.empty((E, V), dtype=np.int64)
    index = np.empty((E, V), dtype=np.int64)
    box_cs = np.empty(boxes.shape[:2] + (2,))
    np.cos(boxes[..., 2], out=box_cs[..., 0])
    np.sin(boxes[..., 2], out=box_cs[..., 1])
    _clearance_kernel(pts, circles, segments, boxes, box_cs, sb, dist, kind, index)
    return dist, kind, index


def clearance(points, circles, segments, boxes, self_box=None) -> np.ndarray:
    """Distance ``(E, V)`` from each point ``(E, V, 2)`` to the nearest obstacle surface.

    0 when the point is on or inside a circle or box (or on a segment); ``inf`` when there
    is no shape at all. Padding slots are skipped and ``self_box`` (see module docstring)
    excludes each vessel's own hull.
    """
    return clearance_with_index(points, circles, segments, boxes, self_box)[0]


def closest_approach(rel_pos, rel_vel, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """Straight runs at constant velocity: for things at ``rel_pos`` (..., 2) moving at
    ``rel_vel`` (..., 2) relative to an observer, the time of their closest approach, clipped to
    [0, ``horizon``] s (0 for no relative motion), and where each is then relative to the observer
    (..., 2)."""
    rel_pos, rel_vel = np.asarray(rel_pos, float), np.asarray(rel_vel, float)
    vv = (rel_vel ** 2).sum(axis=-1)
    moving = vv > 1e-12
    t = np.clip(-(rel_pos * rel_vel).sum(axis=-1) / np.where(moving, vv, 1.0), 0.0, float(horizon))
    t = np.where(moving, t, 0.0)
    return t, rel_pos + rel_vel * t[..., None]
