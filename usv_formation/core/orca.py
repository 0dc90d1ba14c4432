r"""Optimal Reciprocal Collision Avoidance (ORCA) for surface vessels.

This is ORCA as defined by van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision
avoidance" (ISRR 2011), with the same geometric construction and the same linear-program
semantics as the RVO2 library (``Agent::computeNewVelocity`` and ``linearProgram1/2/3``), so
that RVO2's results are reproduced to float32 rounding (see ``test/test_orca.py``, which
checks 100 reference cases produced by RVO2 2.0.3).  The code is an independent
implementation in numba; nothing here imports ROS or torch.

Algorithm
---------
For an agent F at position ``p`` with current velocity ``v``, preferred velocity
``v_pref``, radius ``r`` and speed limit ``v_max``:

1. **Obstacle half-planes** (static polygons, :func:`build_obstacles`).  Obstacle edges whose
   distance to ``p`` is below ``time_horizon_obst * v_max + r`` (strict) and that ``p`` lies
   strictly on the outer (right) side of are visited in order of increasing distance (ties in
   RVO2's obstacle-k-d-tree order).  An edge whose truncated velocity obstacle is already
   covered by the lines built so far is skipped.  Otherwise the velocity obstacle of the edge
   (own radius only, truncated at ``time_horizon_obst``; legs bent onto neighbouring edges at
   convex vertices) gives one half-plane, built from the point of the VO boundary closest to
   ``v`` (cut-off circle, cut-off segment or a leg).  If the agent already overlaps a vertex
   or an edge, the half-plane passes through the origin and only forbids moving further in.
   The whole correction is taken by the agent (obstacles do not move).
2. **Agent half-planes**.  Neighbours are those with centre distance ``d`` such that
   ``d^2 < neighbor_dist^2`` (strict), at most ``max_neighbors`` of them, nearest first
   (stable: equal distances keep the input order).  For neighbour A with relative position
   ``x = p_A - p``, relative velocity ``v_rel = v - v_A`` and combined radius ``R``, the
   velocity obstacle ``VO^tau_{F|A}`` is the cone of ``x`` with the disc ``D(x/tau, R/tau)`` as
   its cut-off.  ``u`` is the smallest change of ``v_rel`` that takes it to the VO boundary,
   and ``n`` the outward normal there.  Then

       ORCA^tau_{F|A} = { v' : (v' - (v + c_A u)) . n >= 0 },

   with ``c_A = 1/2`` in RVO2 (each agent takes half).  If the two already overlap
   (``d^2 <= R^2``, touching included) the cut-off disc uses ``1/time_step`` instead of
   ``1/tau`` so that the overlap is resolved within one step.
3. **Velocity selection**: equations (19)-(20) of Cui, Guan and Zhang,

       ORCA_F^tau = D(0, v_max)  ∩  ⋂_{A != F} ORCA^tau_{F|A}                    (19)
       v_F^new    = argmin_{v in ORCA_F^tau} || v - v_F^pref ||                 (20)

   solved exactly by the randomisation-free incremental 2-D LP of RVO2: start from
   ``v_pref`` clamped onto the disc, and whenever the current optimum violates a line, re-solve
   the 1-D problem on that line against all previous lines and the disc (``linearProgram1``,
   ``linearProgram2``).
4. **Infeasible case** (``linearProgram3``).  When the set (19) is empty (dense crowds, an
   agent boxed in), the obstacle half-planes stay hard and the agent minimises the largest
   signed penetration ``max_A dist(v, ORCA_{F|A})`` of the agent half-planes, within
   ``D(0, v_max)``: each agent line that is violated by more than the current penetration is
   made the objective of a 2-D LP whose constraints are the obstacle lines and the bisectors of
   that line with the earlier agent lines.  ``feasible`` is returned False for such agents.

Differences from RVO2
---------------------
* float64 instead of float32 (results agree with RVO2's own float64 build to ~1e-8).
* Neighbours come as padded arrays instead of RVO2's agent k-d tree; equal distances keep
  the array order (RVO2: tree order).  Obstacle edges are found by a linear scan, but exact
  distance ties (common: an agent nearest to a vertex shared by two edges) are ordered the way
  RVO2's obstacle k-d tree visits them, which is built here with RVO2's split rule (without
  its edge splitting, which only happens for edges that cross another edge's line).
* In linearProgram3, RVO2 keeps the previous result when the inner LP fails numerically (many
  bisectors through one point, e.g. agents converging radially at a common rate), which can
  leave a clearly sub-optimal velocity.  Here the partial solution of that LP is taken instead
  when it keeps the obstacle lines and lowers the largest penetration.  None of the reference
  cases reach this branch.
* Degenerate inputs that make RVO2 divide by zero (two agents at exactly the same place with
  the same velocity, an agent centre exactly on an obstacle vertex) get a fallback direction
  (own preferred velocity, or the edge normal), so the output is always finite.
* Per-neighbour responsibility (below).

Responsibility extension
------------------------
Reciprocity assumes that the other party runs ORCA too.  A target ship keeping course, a
vessel that does not cooperate or a drifting object does not, so the agent has to take the
whole correction.  Every neighbour therefore carries a *responsibility* factor
``c_A in [0, 1]`` (``nb_resp``) and the half-plane point is ``v + c_A u``:
``0.5`` is RVO2's reciprocal ORCA, ``1.0`` is a plain (non-reciprocal) velocity-obstacle
constraint against a non-reactive neighbour, ``0`` leaves the avoidance entirely to the other
party (the line then passes through ``v``).  Obstacles always use 1.

Conventions
-----------
SI units (m, s, m/s), float64.  A half-plane is stored as ``[point_x, point_y, dir_x,
dir_y]`` with ``dir`` a unit vector and the feasible side on the *left* of ``dir``
(``det(dir, point - v) <= 0``).  Obstacle polygons have their vertices in counter-clockwise
order (inside on the left of each edge); as in RVO2, a polygon given clockwise is blocked from
its inside, so it can serve as a boundary that keeps agents in (e.g. a basin).  A 2-vertex
polygon is a line segment, both of whose sides are blocked.

Thread safety: the functions hold no state; parallel batches are serialised by a lock because
numba's workqueue threading layer must not be entered from two threads at once.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numba import njit, prange

__all__ = [
    "ObstacleSet",
    "build_obstacles",
    "orca_velocities",
    "orca_velocity",
    "orca_lines",
    "rvo2_step",
    "RVO_EPSILON",
]

#: Tolerance of RVO2 (``RVO_EPSILON``): parallel-line test in the LPs, "already covered" test
#: for obstacle edges and the side test of the obstacle k-d tree.
RVO_EPSILON = 1e-5

# Parallel batches below this size are run on the calling thread.
_PARALLEL_MIN_BATCH = 64
# Agents per parallel work item (scratch arrays are allocated once per item).
_CHUNK = 32

_lock = threading.Lock()


# ---------------------------------------------------------------------------------------------
# Obstacles
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """Static polygonal obstacles, precomputed for ORCA (see :func:`build_obstacles`).

    Vertex ``i`` starts edge ``i`` (from ``point[i]`` to ``point[next[i]]``).

    Attributes:
        point: (V, 2) vertex positions [m].
        next: (V,) index of the next vertex of the same polygon.
        prev: (V,) index of the previous vertex of the same polygon.
        unit_dir: (V, 2) unit vector from ``point[i]`` to ``point[next[i]]``.
        convex: (V,) True where the polygon is convex at the vertex (always True for segments).
        polygon: (V,) polygon index of each vertex.
        vertex: (V,) index of the vertex within its polygon.
        tree_edge, tree_left, tree_right: the obstacle binary space partition of RVO2
            (node -> edge, left child, right child, -1 for none), used only to order edges that
            are at exactly the same distance from an agent the way RVO2 does.
        tree_root: root node (-1 if there are no obstacles).
        packed_float: (V, 4) ``[point, unit_dir]`` and packed_int: (V, 6) ``[next, prev, convex,
            tree_edge, tree_left, tree_right]``, the same data as handed to the numba kernel.
    """

    point: np.ndarray
    next: np.ndarray
    prev: np.ndarray
    unit_dir: np.ndarray
    convex: np.ndarray
    polygon: np.ndarray
    vertex: np.ndarray
    tree_edge: np.ndarray
    tree_left: np.ndarray
    tree_right: np.ndarray
    tree_root: int
    packed_float: np.ndarray
    packed_int: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.point.shape[0])

    @property
    def n_polygons(self) -> int:
        return int(self.polygon.max()) + 1 if self.polygon.size else 0

    @staticmethod
    def empty() -> "ObstacleSet":
        return build_obstacles([])

    def _arrays(self) -> tuple:
        return (self.packed_float, self.packed_int, self.tree_root)


def _left_of(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """det(a - c, b - a): > 0 where c is left of the directed line a->b (vectorised over rows)."""
    return (a[..., 0] - c[..., 0]) * (b[..., 1] - a[..., 1]) - (a[..., 1] - c[..., 1]) * (b[..., 0] - a[..., 0])


def _build_tree(point: np.ndarray, nxt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """RVO2's obstacle BSP node order: split edge = the one minimising (max, min) of the side counts.

    Edges that a split line crosses are split by RVO2; here they are not (they are put on the
    side of their first vertex), which only matters for ordering exact distance ties.
    """
    n_all = point.shape[0]
    tree_edge = np.full(n_all, -1, dtype=np.int64)
    tree_left = np.full(n_all, -1, dtype=np.int64)
    tree_right = np.full(n_all, -1, dtype=np.int64)
    if n_all == 0:
        return tree_edge, tree_left, tree_right, -1
    counter = [0]

    def build(edges: np.ndarray) -> int:
        if edges.size == 0:
            return -1
        a = point[edges]
        b = point[nxt[edges]]
        best = None
        best_i = 0
        for ii in range(edges.size):
            others = np.ones(edges.size, dtype=bool)
            others[ii] = False
            j1 = _left_of(a[ii], b[ii], a[others])
            j2 = _left_of(a[ii], b[ii], b[others])
            left = (j1 >= -RVO_EPSILON) & (j2 >= -RVO_EPSILON)
            right = ~left & (j1 <= RVO_EPSILON) & (j2 <= RVO_EPSILON)
            both = ~left & ~right
            nl = int(left.sum() + both.sum())
            nr = int(right.sum() + both.sum())
            key = (max(nl, nr), min(nl, nr))
            if best is None or key < best:
                best = key
                best_i = ii
        others = np.ones(edges.size, dtype=bool)
        others[best_i] = False
        rest = edges[others]
        j1 = _left_of(a[best_i], b[best_i], a[others])
        j2 = _left_of(a[best_i], b[best_i], b[others])
        left = (j1 >= -RVO_EPSILON) & (j2 >= -RVO_EPSILON)
        right = ~left & (j1 <= RVO_EPSILON) & (j2 <= RVO_EPSILON)
        both = ~left & ~right
        to_left = left | (both & (j1 > 0.0))
        node = counter[0]
        counter[0] += 1
        tree_edge[node] = edges[best_i]
        tree_left[node] = build(rest[to_left])
        tree_right[node] = build(rest[~to_left])
        return node

    import sys

    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 4 * n_all + 100))
    try:
        root = build(np.arange(n_all, dtype=np.int64))
    finally:
        sys.setrecursionlimit(old)
    return tree_edge, tree_left, tree_right, root


def build_obstacles(polygons: Sequence[Any]) -> ObstacleSet:
    """Precompute static polygon obstacles for ORCA.

    Args:
        polygons: list of polygons, each an (n, 2) array-like of vertices [m] in
            counter-clockwise order (inside on the left of every edge), n >= 2.  A 2-vertex
            polygon is a line segment obstacle (both edges 0->1 and 1->0, both vertices convex),
            as in RVO2.  Consecutive vertices must be distinct.

    Returns:
        ObstacleSet shared by all agents.

    Raises:
        ValueError: naming ``polygons[i]`` for a malformed polygon.
    """
    if polygons is None:
        polygons = []
    pts: list[np.ndarray] = []
    nxt: list[int] = []
    prv: list[int] = []
    poly_id: list[int] = []
    vert_id: list[int] = []
    for k, poly in enumerate(polygons):
        try:
            arr = np.asarray(poly, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"polygons[{k}] must be an (n, 2) numeric array") from exc
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
            raise ValueError(f"polygons[{k}] must have shape (n, 2) with n >= 2, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"polygons[{k}] must hold finite vertices only")
        n = arr.shape[0]
        edge = np.roll(arr, -1, axis=0) - arr
        if np.any(np.hypot(edge[:, 0], edge[:, 1]) <= 0.0):
            raise ValueError(f"polygons[{k}] has two consecutive equal vertices (zero-length edge)")
        base = len(pts)
        for i in range(n):
            pts.append(arr[i])
            nxt.append(base + (i + 1) % n)
            prv.append(base + (i - 1) % n)
            poly_id.append(k)
            vert_id.append(i)
    if pts:
        point = np.ascontiguousarray(np.array(pts, dtype=np.float64))
    else:
        point = np.zeros((0, 2), dtype=np.float64)
    next_a = np.array(nxt, dtype=np.int64)
    prev_a = np.array(prv, dtype=np.int64)
    poly_a = np.array(poly_id, dtype=np.int64)
    vert_a = np.array(vert_id, dtype=np.int64)
    if point.shape[0]:
        d = point[next_a] - point
        unit = np.ascontiguousarray(d / np.hypot(d[:, 0], d[:, 1])[:, None])
        # convex at i iff point[i] is left of (or on) the line prev -> next; segments are convex.
        lo = _left_of(point[prev_a], point, point[next_a])
        sizes = np.bincount(poly_a)
        convex = (lo >= 0.0) | (sizes[poly_a] == 2)
    else:
        unit = np.zeros((0, 2), dtype=np.float64)
        convex = np.zeros(0, dtype=np.bool_)
    te, tl, tr, root = _build_tree(point, next_a)
    convex = convex.astype(np.bool_)
    packed_f = np.ascontiguousarray(np.concatenate([point, unit], axis=1).reshape(-1, 4))
    packed_i = np.ascontiguousarray(
        np.stack([next_a, prev_a, convex.astype(np.int64), te, tl, tr], axis=1).reshape(-1, 6).astype(np.int64))
    for arr in (point, next_a, prev_a, unit, convex, poly_a, vert_a, te, tl, tr, packed_f, packed_i):
        arr.flags.writeable = False  # shared by all agents and calls
    return ObstacleSet(
        point=point, next=next_a, prev=prev_a, unit_dir=unit, convex=convex,
        polygon=poly_a, vertex=vert_a, tree_edge=te, tree_left=tl, tree_right=tr, tree_root=int(root),
        packed_float=packed_f, packed_int=packed_i,
    )


# ---------------------------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------------------------


@njit(cache=True, inline="always", error_model="numpy")
def _det(ax, ay, bx, by):
    return ax * by - ay * bx


@njit(cache=True, error_model="numpy")
def _lp1(lines, line_no, radius, optx, opty, dir_opt):
    """1-D LP on line ``line_no`` against lines[:line_no] and the disc. Returns (ok, x, y)."""
    px = lines[line_no, 0]
    py = lines[line_no, 1]
    dx = lines[line_no, 2]
    dy = lines[line_no, 3]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return False, 0.0, 0.0  # the disc does not reach this line
    s = math.sqrt(disc)
    t_left = -dot - s
    t_right = -dot + s
    for i in range(line_no):
        qx = lines[i, 0]
        qy = lines[i, 1]
        ex = lines[i, 2]
        ey = lines[i, 3]
        denom = _det(dx, dy, ex, ey)
        numer = _det(ex, ey, px - qx, py - qy)
        if abs(denom) <= RVO_EPSILON:
            if numer < 0.0:
                return False, 0.0, 0.0  # parallel and entirely outside line i
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False, 0.0, 0.0
    if dir_opt:
        if optx * dx + opty * dy > 0.0:
            return True, px + t_right * dx, py + t_right * dy
        return True, px + t_left * dx, py + t_left * dy
    t = dx * (optx - px) + dy * (opty - py)
    if t < t_left:
        t = t_left
    elif t > t_right:
        t = t_right
    return True, px + t * dx, py + t * dy


@njit(cache=True, error_model="numpy")
def _lp2(lines, n, radius, optx, opty, dir_opt):
    """2-D LP: closest point to opt (or furthest along opt if dir_opt) in the disc and lines[:n].

    Returns (index of the first line that made it infeasible, or n; x; y).
    """
    if dir_opt:
        rx = optx * radius
        ry = opty * radius
    elif optx * optx + opty * opty > radius * radius:
        ln = math.sqrt(optx * optx + opty * opty)
        rx = optx / ln * radius
        ry = opty / ln * radius
    else:
        rx = optx
        ry = opty
    for i in range(n):
        if _det(lines[i, 2], lines[i, 3], lines[i, 0] - rx, lines[i, 1] - ry) > 0.0:
            ok, x, y = _lp1(lines, i, radius, optx, opty, dir_opt)
            if not ok:
                return i, rx, ry
            rx = x
            ry = y
    return n, rx, ry


@njit(cache=True, error_model="numpy")
def _lp3_better(lines, n_obst, i, cx, cy, rx, ry):
    """True if (cx, cy) keeps the obstacle lines (to 1e-9) and has a smaller largest penetration
    of lines[n_obst..i] than (rx, ry)."""
    for k in range(n_obst):
        if _det(lines[k, 2], lines[k, 3], lines[k, 0] - cx, lines[k, 1] - cy) > 1e-9:
            return False
    pen_c = -np.inf
    pen_r = -np.inf
    for k in range(n_obst, i + 1):
        pen_c = max(pen_c, _det(lines[k, 2], lines[k, 3], lines[k, 0] - cx, lines[k, 1] - cy))
        pen_r = max(pen_r, _det(lines[k, 2], lines[k, 3], lines[k, 0] - rx, lines[k, 1] - ry))
    return pen_c < pen_r


@njit(cache=True, error_model="numpy")
def _lp3(lines, n, n_obst, begin, radius, rx, ry, proj):
    """Minimise the largest penetration of the agent lines; obstacle lines stay hard."""
    distance = 0.0
    for i in range(begin, n):
        pix = lines[i, 0]
        piy = lines[i, 1]
        dix = lines[i, 2]
        diy = lines[i, 3]
        if _det(dix, diy, pix - rx, piy - ry) > distance:
            for k in range(n_obst):
                proj[k, 0] = lines[k, 0]
                proj[k, 1] = lines[k, 1]
                proj[k, 2] = lines[k, 2]
                proj[k, 3] = lines[k, 3]
            m = n_obst
            for j in range(n_obst, i):
                pjx = lines[j, 0]
                pjy = lines[j, 1]
                djx = lines[j, 2]
                djy = lines[j, 3]
                det = _det(dix, diy, djx, djy)
                if abs(det) <= RVO_EPSILON:
                    if dix * djx + diy * djy > 0.0:
                        continue  # same direction: line j adds nothing
                    qx = 0.5 * (pix + pjx)
                    qy = 0.5 * (piy + pjy)
                else:
                    t = _det(djx, djy, pix - pjx, piy - pjy) / det
                    qx = pix + t * dix
                    qy = piy + t * diy
                ex = djx - dix
                ey = djy - diy
                ln = math.sqrt(ex * ex + ey * ey)
                proj[m, 0] = qx
                proj[m, 1] = qy
                proj[m, 2] = ex / ln
                proj[m, 3] = ey / ln
                m += 1
            k2, x, y = _lp2(proj, m, radius, -diy, dix, True)
            if k2 >= m:
                rx = x
                ry = y
            else:
                # Numerical failure: the current result is feasible for this LP by construction,
                # so this only happens when many projected lines pass through (almost) the same
                # point.  RVO2 keeps the previous result.  Here the partial solution of the LP
                # is taken instead if it keeps the obstacle lines and lowers the largest
                # penetration of lines[n_obst..i] (it is then usually the exact optimum).
                if _lp3_better(lines, n_obst, i, x, y, rx, ry):
                    rx = x
                    ry = y
            distance = _det(dix, diy, pix - rx, piy - ry)
    return rx, ry


@njit(cache=True, error_model="numpy")
def _dist_sq_point_segment(ax, ay, bx, by, cx, cy):
    abx = bx - ax
    aby = by - ay
    r = ((cx - ax) * abx + (cy - ay) * aby) / (abx * abx + aby * aby)
    if r < 0.0:
        return (cx - ax) ** 2 + (cy - ay) ** 2
    if r > 1.0:
        return (cx - bx) ** 2 + (cy - by) ** 2
    qx = ax + r * abx
    qy = ay + r * aby
    return (cx - qx) ** 2 + (cy - qy) ** 2


@njit(cache=True, error_model="numpy")
def _obstacle_neighbors(px, py, range_sq, of, oi, t_root, iscr, nb_d):
    """Edges within range (strict) with the agent strictly on their right side, sorted by distance.

    ``of``/``oi``: packed obstacle arrays (see ObstacleSet); result edges in ``iscr[0, :count]``
    (``iscr[1]``, ``iscr[2]`` are scratch), their squared distances in ``nb_d``.
    """
    n_v = of.shape[0]
    nb_edge = iscr[0]
    rank = iscr[1]
    stack = iscr[2]
    cnt = 0
    for e in range(n_v):
        ax = of[e, 0]
        ay = of[e, 1]
        f = oi[e, 0]
        bx = of[f, 0]
        by = of[f, 1]
        left = _det(ax - px, ay - py, bx - ax, by - ay)
        if left >= 0.0:
            continue
        if left * left / ((bx - ax) ** 2 + (by - ay) ** 2) >= range_sq:
            continue
        d = _dist_sq_point_segment(ax, ay, bx, by, px, py)
        if d < range_sq:
            i = cnt
            while i > 0 and d < nb_d[i - 1]:
                nb_d[i] = nb_d[i - 1]
                nb_edge[i] = nb_edge[i - 1]
                i -= 1
            nb_d[i] = d
            nb_edge[i] = e
            cnt += 1
    tie = False
    for i in range(1, cnt):
        if nb_d[i] == nb_d[i - 1]:
            tie = True
            break
    if tie:
        # Exact ties (agent nearest to a shared vertex) are ordered as RVO2's k-d tree visits
        # the edges: near side of each split line first, then the split edge, then the far side.
        order = 0
        sp = 0
        node = t_root
        while sp > 0 or node >= 0:
            if node >= 0:
                stack[sp] = node
                sp += 1
                e = oi[node, 3]
                f = oi[e, 0]
                side = _det(of[e, 0] - px, of[e, 1] - py, of[f, 0] - of[e, 0], of[f, 1] - of[e, 1])
                node = oi[node, 4] if side >= 0.0 else oi[node, 5]
            else:
                sp -= 1
                nd = stack[sp]
                e = oi[nd, 3]
                rank[e] = order
                order += 1
                f = oi[e, 0]
                side = _det(of[e, 0] - px, of[e, 1] - py, of[f, 0] - of[e, 0], of[f, 1] - of[e, 1])
                node = oi[nd, 5] if side >= 0.0 else oi[nd, 4]
        for a in range(1, cnt):
            d = nb_d[a]
            e = nb_edge[a]
            i = a
            while i > 0 and (d < nb_d[i - 1] or (d == nb_d[i - 1] and rank[e] < rank[nb_edge[i - 1]])):
                nb_d[i] = nb_d[i - 1]
                nb_edge[i] = nb_edge[i - 1]
                i -= 1
            nb_d[i] = d
            nb_edge[i] = e
    return cnt


@njit(cache=True, error_model="numpy")
def _push_line(lines, n, px, py, dx, dy):
    lines[n, 0] = px
    lines[n, 1] = py
    lines[n, 2] = dx
    lines[n, 3] = dy
    return n + 1


@njit(cache=True, error_model="numpy")
def _cutoff_circle_line(lines, n, vx, vy, cx, cy, r, fallback_x, fallback_y):
    """Push the half-plane tangent to a cut-off circle (centre c, radius r) at the point
    nearest to v; ``fallback`` is the outward direction used when v sits on the centre."""
    wx = vx - cx
    wy = vy - cy
    wl = math.sqrt(wx * wx + wy * wy)
    if wl > 0.0:
        ux = wx / wl
        uy = wy / wl
    else:
        ux = fallback_x
        uy = fallback_y
    return _push_line(lines, n, cx + r * ux, cy + r * uy, uy, -ux)


@njit(cache=True, error_model="numpy")
def _solve_range(start, stop, pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_rad, nb_resp, nb_mask,
                 of, oi, t_root, time_horizon, time_horizon_obst, time_step, neighbor_dist, max_neighbors,
                 out_vel, out_feas, out_bad, lines_out, n_lines_out):
    """ORCA for agents start..stop-1 of a batch (the single-agent core; one function body so
    that no per-agent call has to pass the arrays).

    Per agent: value checks (``out_bad``), obstacle lines, agent lines, linearProgram2 and, if
    that fails, linearProgram3.  If ``lines_out`` has a row per agent, the lines are also
    stored there, with ``n_lines_out[b] = (n_lines, n_obstacle_lines)``.
    """
    k_max = nb_pos.shape[1]
    n_v = of.shape[0]
    n_lines = n_v + k_max + 1
    lines = np.empty((n_lines, 4))
    proj = np.empty((n_lines, 4))
    iscr = np.empty((3, n_v + 1), dtype=np.int64)
    ob_d = np.empty(n_v + 1)
    ag_idx = np.empty(k_max + 1, dtype=np.int64)
    ag_d = np.empty(k_max + 1)
    keep_lines = lines_out.shape[0] == pos.shape[0]
    for b in range(start, stop):
        # ---------------- value checks ----------------
        ok = True
        for cc in range(2):
            if not (math.isfinite(pos[b, cc]) and math.isfinite(vel[b, cc]) and math.isfinite(pref[b, cc])):
                ok = False
        if not (math.isfinite(radius[b]) and radius[b] >= 0.0 and math.isfinite(max_speed[b])
                and max_speed[b] >= 0.0):
            ok = False
        for kk in range(k_max):
            if nb_mask[b, kk]:
                if not (math.isfinite(nb_pos[b, kk, 0]) and math.isfinite(nb_pos[b, kk, 1])
                        and math.isfinite(nb_vel[b, kk, 0]) and math.isfinite(nb_vel[b, kk, 1])
                        and math.isfinite(nb_rad[b, kk]) and nb_rad[b, kk] >= 0.0
                        and nb_resp[b, kk] >= 0.0 and nb_resp[b, kk] <= 1.0):
                    ok = False
        out_bad[b] = not ok
        if not ok:  # reported, with the argument's name, by the caller
            out_vel[b, 0] = np.nan
            out_vel[b, 1] = np.nan
            out_feas[b] = False
            continue
        px = pos[b, 0]
        py = pos[b, 1]
        vx = vel[b, 0]
        vy = vel[b, 1]
        prefx = pref[b, 0]
        prefy = pref[b, 1]
        radius_b = radius[b]
        max_speed_b = max_speed[b]
        time_horizon_b = time_horizon[b]
        time_horizon_obst_b = time_horizon_obst[b]
        time_step_b = time_step[b]
        neighbor_dist_b = neighbor_dist[b]

        n = 0
        # ---------------- obstacles ----------------
        if n_v > 0:
            inv_tho = 1.0 / time_horizon_obst_b
            rng = time_horizon_obst_b * max_speed_b + radius_b
            n_ob = _obstacle_neighbors(px, py, rng * rng, of, oi, t_root, iscr, ob_d)
            radius_sq = radius_b * radius_b
            for q in range(n_ob):
                o1 = iscr[0, q]
                o2 = oi[o1, 0]
                r1x = of[o1, 0] - px
                r1y = of[o1, 1] - py
                r2x = of[o2, 0] - px
                r2y = of[o2, 1] - py
                # already covered by an earlier obstacle line?
                covered = False
                for j in range(n):
                    if (_det(inv_tho * r1x - lines[j, 0], inv_tho * r1y - lines[j, 1], lines[j, 2], lines[j, 3])
                            - inv_tho * radius_b >= -RVO_EPSILON
                            and _det(inv_tho * r2x - lines[j, 0], inv_tho * r2y - lines[j, 1], lines[j, 2], lines[j, 3])
                            - inv_tho * radius_b >= -RVO_EPSILON):
                        covered = True
                        break
                if covered:
                    continue
                dist_sq1 = r1x * r1x + r1y * r1y
                dist_sq2 = r2x * r2x + r2y * r2y
                ovx = r2x - r1x  # obstacle vector o2 - o1
                ovy = r2y - r1y
                s = (-r1x * ovx - r1y * ovy) / (ovx * ovx + ovy * ovy)
                lx = -r1x - s * ovx
                ly = -r1y - s * ovy
                dist_sq_line = lx * lx + ly * ly

                # --- collisions: the line passes through the origin ---
                if s < 0.0 and dist_sq1 <= radius_sq:
                    if (oi[o1, 2] != 0):
                        ln = math.sqrt(dist_sq1)
                        if ln > 0.0:
                            n = _push_line(lines, n, 0.0, 0.0, -r1y / ln, r1x / ln)
                        else:
                            n = _push_line(lines, n, 0.0, 0.0, -of[o1, 2], -of[o1, 3])
                    continue
                elif s > 1.0 and dist_sq2 <= radius_sq:
                    # only if convex and not handled by the next edge
                    if (oi[o2, 2] != 0) and _det(r2x, r2y, of[o2, 2], of[o2, 3]) >= 0.0:
                        ln = math.sqrt(dist_sq2)
                        if ln > 0.0:
                            n = _push_line(lines, n, 0.0, 0.0, -r2y / ln, r2x / ln)
                        else:
                            n = _push_line(lines, n, 0.0, 0.0, -of[o1, 2], -of[o1, 3])
                    continue
                elif s >= 0.0 and s < 1.0 and dist_sq_line <= radius_sq:
                    n = _push_line(lines, n, 0.0, 0.0, -of[o1, 2], -of[o1, 3])
                    continue

                # --- no collision: legs of the truncated VO ---
                if s < 0.0 and dist_sq_line <= radius_sq:
                    # seen obliquely: the left vertex alone defines the VO
                    if not (oi[o1, 2] != 0):
                        continue
                    o2 = o1
                    leg1 = math.sqrt(dist_sq1 - radius_sq)
                    llx = (r1x * leg1 - r1y * radius_b) / dist_sq1
                    lly = (r1x * radius_b + r1y * leg1) / dist_sq1
                    rlx = (r1x * leg1 + r1y * radius_b) / dist_sq1
                    rly = (-r1x * radius_b + r1y * leg1) / dist_sq1
                elif s > 1.0 and dist_sq_line <= radius_sq:
                    # seen obliquely: the right vertex alone defines the VO
                    if not (oi[o2, 2] != 0):
                        continue
                    o1 = o2
                    leg2 = math.sqrt(dist_sq2 - radius_sq)
                    llx = (r2x * leg2 - r2y * radius_b) / dist_sq2
                    lly = (r2x * radius_b + r2y * leg2) / dist_sq2
                    rlx = (r2x * leg2 + r2y * radius_b) / dist_sq2
                    rly = (-r2x * radius_b + r2y * leg2) / dist_sq2
                else:
                    if (oi[o1, 2] != 0):
                        leg1 = math.sqrt(dist_sq1 - radius_sq)
                        llx = (r1x * leg1 - r1y * radius_b) / dist_sq1
                        lly = (r1x * radius_b + r1y * leg1) / dist_sq1
                    else:
                        llx = -of[o1, 2]
                        lly = -of[o1, 3]
                    if (oi[o2, 2] != 0):
                        leg2 = math.sqrt(dist_sq2 - radius_sq)
                        rlx = (r2x * leg2 + r2y * radius_b) / dist_sq2
                        rly = (-r2x * radius_b + r2y * leg2) / dist_sq2
                    else:
                        rlx = of[o1, 2]
                        rly = of[o1, 3]

                # a leg must not point into the neighbouring edge: use that edge's cut-off instead
                left_foreign = False
                right_foreign = False
                lnb = oi[o1, 1]
                if (oi[o1, 2] != 0) and _det(llx, lly, -of[lnb, 2], -of[lnb, 3]) >= 0.0:
                    llx = -of[lnb, 2]
                    lly = -of[lnb, 3]
                    left_foreign = True
                if (oi[o2, 2] != 0) and _det(rlx, rly, of[o2, 2], of[o2, 3]) <= 0.0:
                    rlx = of[o2, 2]
                    rly = of[o2, 3]
                    right_foreign = True

                lcx = inv_tho * (of[o1, 0] - px)  # cut-off centres
                lcy = inv_tho * (of[o1, 1] - py)
                rcx = inv_tho * (of[o2, 0] - px)
                rcy = inv_tho * (of[o2, 1] - py)
                cvx = rcx - lcx
                cvy = rcy - lcy
                same = o1 == o2
                if same:
                    t = 0.5
                else:
                    t = ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
                t_left = (vx - lcx) * llx + (vy - lcy) * lly
                t_right = (vx - rcx) * rlx + (vy - rcy) * rly

                if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
                    # closest to the left cut-off circle
                    n = _cutoff_circle_line(lines, n, vx, vy, lcx, lcy, radius_b * inv_tho, -of[o1, 3], of[o1, 2])
                    continue
                elif t > 1.0 and t_right < 0.0:
                    # closest to the right cut-off circle
                    n = _cutoff_circle_line(lines, n, vx, vy, rcx, rcy, radius_b * inv_tho, -of[o1, 3], of[o1, 2])
                    continue

                inf = np.inf
                if t < 0.0 or t > 1.0 or same:
                    d_cut = inf
                else:
                    d_cut = (vx - (lcx + t * cvx)) ** 2 + (vy - (lcy + t * cvy)) ** 2
                if t_left < 0.0:
                    d_left = inf
                else:
                    d_left = (vx - (lcx + t_left * llx)) ** 2 + (vy - (lcy + t_left * lly)) ** 2
                if t_right < 0.0:
                    d_right = inf
                else:
                    d_right = (vx - (rcx + t_right * rlx)) ** 2 + (vy - (rcy + t_right * rly)) ** 2

                if d_cut <= d_left and d_cut <= d_right:
                    dx = -of[o1, 2]
                    dy = -of[o1, 3]
                    n = _push_line(lines, n, lcx + radius_b * inv_tho * (-dy), lcy + radius_b * inv_tho * dx, dx, dy)
                elif d_left <= d_right:
                    if left_foreign:
                        continue
                    n = _push_line(lines, n, lcx + radius_b * inv_tho * (-lly), lcy + radius_b * inv_tho * llx, llx, lly)
                else:
                    if right_foreign:
                        continue
                    dx = -rlx
                    dy = -rly
                    n = _push_line(lines, n, rcx + radius_b * inv_tho * (-dy), rcy + radius_b * inv_tho * dx, dx, dy)
        n_obst = n

        # ---------------- agents ----------------
        if max_neighbors > 0:
            nd_sq = neighbor_dist_b * neighbor_dist_b
            cnt = 0
            for k in range(k_max):
                if not nb_mask[b, k]:
                    continue
                ddx = nb_pos[b, k, 0] - px
                ddy = nb_pos[b, k, 1] - py
                d = ddx * ddx + ddy * ddy
                if not d < nd_sq:
                    continue
                if cnt < max_neighbors:
                    i = cnt
                    cnt += 1
                elif d < ag_d[cnt - 1]:
                    i = cnt - 1  # replaces the furthest
                else:
                    continue
                while i > 0 and d < ag_d[i - 1]:
                    ag_d[i] = ag_d[i - 1]
                    ag_idx[i] = ag_idx[i - 1]
                    i -= 1
                ag_d[i] = d
                ag_idx[i] = k
            inv_th = 1.0 / time_horizon_b
            inv_dt = 1.0 / time_step_b
            for q in range(cnt):
                k = ag_idx[q]
                rpx = nb_pos[b, k, 0] - px
                rpy = nb_pos[b, k, 1] - py
                rvx = vx - nb_vel[b, k, 0]
                rvy = vy - nb_vel[b, k, 1]
                dist_sq = rpx * rpx + rpy * rpy
                cr = radius_b + nb_rad[b, k]
                cr_sq = cr * cr
                if dist_sq > cr_sq:
                    wx = rvx - inv_th * rpx
                    wy = rvy - inv_th * rpy
                    w_sq = wx * wx + wy * wy
                    dot1 = wx * rpx + wy * rpy
                    if dot1 < 0.0 and dot1 * dot1 > cr_sq * w_sq:
                        # closest to the cut-off circle
                        wl = math.sqrt(w_sq)
                        ux = wx / wl
                        uy = wy / wl
                        dx = uy
                        dy = -ux
                        c = cr * inv_th - wl
                        uux = c * ux
                        uuy = c * uy
                    else:
                        # closest to a leg
                        leg = math.sqrt(dist_sq - cr_sq)
                        if _det(rpx, rpy, wx, wy) > 0.0:
                            dx = (rpx * leg - rpy * cr) / dist_sq
                            dy = (rpx * cr + rpy * leg) / dist_sq
                        else:
                            dx = -(rpx * leg + rpy * cr) / dist_sq
                            dy = -(-rpx * cr + rpy * leg) / dist_sq
                        dot2 = rvx * dx + rvy * dy
                        uux = dot2 * dx - rvx
                        uuy = dot2 * dy - rvy
                else:
                    # already overlapping: resolve within one time step
                    wx = rvx - inv_dt * rpx
                    wy = rvy - inv_dt * rpy
                    wl = math.sqrt(wx * wx + wy * wy)
                    if wl > 0.0:
                        ux = wx / wl
                        uy = wy / wl
                    else:
                        # same place, same velocity: no information, move along own preference
                        pl = math.sqrt(prefx * prefx + prefy * prefy)
                        if pl > 0.0:
                            ux = prefx / pl
                            uy = prefy / pl
                        else:
                            ux = 1.0
                            uy = 0.0
                    dx = uy
                    dy = -ux
                    c = cr * inv_dt - wl
                    uux = c * ux
                    uuy = c * uy
                rsp = nb_resp[b, k]
                n = _push_line(lines, n, vx + rsp * uux, vy + rsp * uuy, dx, dy)

        # ---------------- velocity selection: eqs. (19)-(20) ----------------
        fail, rx, ry = _lp2(lines, n, max_speed_b, prefx, prefy, False)
        feasible = True
        if fail < n:
            rx, ry = _lp3(lines, n, n_obst, fail, max_speed_b, rx, ry, proj)
            feasible = False
        out_vel[b, 0] = rx
        out_vel[b, 1] = ry
        out_feas[b] = feasible
        if keep_lines:
            for j in range(n):
                for cc in range(4):
                    lines_out[b, j, cc] = lines[j, cc]
            n_lines_out[b, 0] = n
            n_lines_out[b, 1] = n_obst


@njit(cache=True, parallel=True, error_model="numpy")
def _solve_parallel(pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_rad, nb_resp, nb_mask,
                    of, oi, t_root, time_horizon, time_horizon_obst, time_step, neighbor_dist, max_neighbors,
                    out_vel, out_feas, out_bad, lines_out, n_lines_out, chunk):
    n_b = pos.shape[0]
    n_chunks = (n_b + chunk - 1) // chunk
    for c in prange(n_chunks):
        start = c * chunk
        stop = min(n_b, start + chunk)
        _solve_range(start, stop, pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_rad, nb_resp, nb_mask,
                     of, oi, t_root, time_horizon, time_horizon_obst, time_step, neighbor_dist, max_neighbors,
                     out_vel, out_feas, out_bad, lines_out, n_lines_out)


# ---------------------------------------------------------------------------------------------
# Python API and input checks
# ---------------------------------------------------------------------------------------------


def _as_float(name: str, x: Any, shape: tuple[int | None, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: argument {name!r} must be a numeric array") from exc
    ok = arr.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{where}: argument {name!r} must have shape {want}, got {arr.shape}")
    return _kernel_ready(arr)


def _kernel_ready(arr: np.ndarray) -> np.ndarray:
    """C-contiguous and writeable, so that numba always sees the same array types (a read-only
    or strided array would trigger another compilation of the kernel)."""
    arr = np.ascontiguousarray(arr)
    if not arr.flags.writeable:
        arr = arr.copy()
    return arr


def _check_finite(name: str, arr: np.ndarray, where: str, mask: np.ndarray | None = None) -> None:
    if np.isfinite(arr).all():  # fast path (no axis reduction)
        return
    bad = ~np.isfinite(arr)
    if mask is not None:
        if bad.ndim > mask.ndim:
            bad = bad.any(axis=-1)
        bad &= mask
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{where}: argument {name!r} must be finite; non-finite entry at index {idx}")


def _check_nonneg(name: str, arr: np.ndarray, where: str, mask: np.ndarray | None = None) -> None:
    if (arr >= 0.0).all():
        return
    bad = ~(arr >= 0.0)
    if mask is not None:
        bad &= mask
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{where}: argument {name!r} must be >= 0; got {arr[idx]!r} at index {idx}")


def _per_agent(name: str, x: Any, n_b: int, where: str, *, allow_inf: bool = False) -> np.ndarray:
    """Scalar or (B,) array of positive values, broadcast to (B,)."""
    if isinstance(x, (float, int, np.floating, np.integer)):  # the common case, without numpy reductions
        v = float(x)
        if math.isnan(v) or (not allow_inf and math.isinf(v)):
            raise ValueError(f"{where}: argument {name!r} must be finite, got {x!r}")
        if v <= 0.0:
            raise ValueError(f"{where}: argument {name!r} must be > 0, got {x!r}")
        return np.full(n_b, v)
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: argument {name!r} must be a number or an array of shape ({n_b},)") from exc
    if arr.ndim == 0:
        arr = np.full(n_b, float(arr))
    elif arr.shape != (n_b,):
        raise ValueError(f"{where}: argument {name!r} must be a number or have shape ({n_b},), got {arr.shape}")
    if np.any(np.isnan(arr)) or (not allow_inf and not np.all(np.isfinite(arr))):
        raise ValueError(f"{where}: argument {name!r} must be finite, got {x!r}")
    if np.any(arr <= 0.0):
        raise ValueError(f"{where}: argument {name!r} must be > 0, got {x!r}")
    return _kernel_ready(arr)


def _max_nb(x: Any, k: int, where: str) -> int:
    if x is None:
        return k
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
        raise ValueError(f"{where}: argument 'max_neighbors' must be an integer, got {x!r}")
    if x < 0:
        raise ValueError(f"{where}: argument 'max_neighbors' must be >= 0, got {x!r}")
    return int(x)


def _obstacle_arrays(obstacles: ObstacleSet | None, where: str) -> tuple:
    if obstacles is None:
        obstacles = _EMPTY
    if not isinstance(obstacles, ObstacleSet):
        raise ValueError(f"{where}: argument 'obstacles' must be an ObstacleSet (see build_obstacles) or None, "
                         f"got {type(obstacles).__name__}")
    return obstacles._arrays()


def _check_values(pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, mask, where):
    """Raise ValueError naming the first argument with a bad value (numpy; shapes already checked)."""
    for name, arr in (("pos", pos), ("vel", vel), ("pref", pref), ("radius", radius), ("max_speed", max_speed)):
        _check_finite(name, arr, where)
    _check_nonneg("radius", radius, where)
    _check_nonneg("max_speed", max_speed, where)
    for name, arr in (("nb_pos", nb_pos), ("nb_vel", nb_vel), ("nb_radius", nb_radius), ("nb_resp", nb_resp)):
        _check_finite(name, arr, where, mask)
    _check_nonneg("nb_radius", nb_radius, where, mask)
    in_range = (nb_resp >= 0.0) & (nb_resp <= 1.0)
    if not in_range.all():
        bad = mask & ~in_range
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{where}: argument 'nb_resp' must be in [0, 1]; got {nb_resp[idx]!r} at index {idx}")


def _prepare(pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, nb_mask,
             time_horizon, time_horizon_obst, time_step, neighbor_dist, where, defer_value_checks=False):
    """Shapes, dtypes and scalar options; value checks too unless the kernel does them."""
    pos = _as_float("pos", pos, (None, 2), where)
    n_b = pos.shape[0]
    vel = _as_float("vel", vel, (n_b, 2), where)
    pref = _as_float("pref", pref, (n_b, 2), where)
    radius = _as_float("radius", radius, (n_b,), where)
    max_speed = _as_float("max_speed", max_speed, (n_b,), where)
    nb_pos = _as_float("nb_pos", nb_pos, (n_b, None, 2), where)
    k = nb_pos.shape[1]
    nb_vel = _as_float("nb_vel", nb_vel, (n_b, k, 2), where)
    nb_radius = _as_float("nb_radius", nb_radius, (n_b, k), where)
    if np.ndim(nb_resp) == 0:
        nb_resp = np.full((n_b, k), nb_resp, dtype=np.float64)
    nb_resp = _as_float("nb_resp", nb_resp, (n_b, k), where)
    mask = np.asarray(nb_mask)
    if mask.shape != (n_b, k):
        raise ValueError(f"{where}: argument 'nb_mask' must have shape ({n_b}, {k}), got {mask.shape}")
    if mask.dtype != np.bool_:
        if not (np.issubdtype(mask.dtype, np.integer) and np.all((mask == 0) | (mask == 1))):
            raise ValueError(f"{where}: argument 'nb_mask' must be boolean, got dtype {mask.dtype}")
        mask = mask.astype(np.bool_)
    mask = _kernel_ready(mask)
    if not defer_value_checks:
        _check_values(pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, mask, where)
    th = _per_agent("time_horizon", time_horizon, n_b, where)
    tho = _per_agent("time_horizon_obst", time_horizon_obst, n_b, where)
    dt = _per_agent("time_step", time_step, n_b, where)
    nd = _per_agent("neighbor_dist", neighbor_dist, n_b, where, allow_inf=True)
    return pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, mask, th, tho, dt, nd


def orca_velocities(pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, nb_mask,
                    obstacles: ObstacleSet | None, time_horizon, time_horizon_obst, time_step,
                    neighbor_dist=math.inf, max_neighbors: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """ORCA velocities for a batch of B agents (numba, parallel over agents).

    Args:
        pos, vel, pref: (B, 2) position [m], current velocity and preferred velocity [m/s].
        radius, max_speed: (B,) safety radius [m] and speed limit [m/s], >= 0.
        nb_pos, nb_vel: (B, K, 2) neighbour positions and velocities (padded; the agent itself
            must not be among its neighbours).
        nb_radius: (B, K) neighbour radii [m].
        nb_resp: (B, K) or scalar, this agent's share of the avoidance of each neighbour in
            [0, 1]: 0.5 reciprocal (RVO2), 1.0 neighbour is non-reactive.
        nb_mask: (B, K) bool, True for real neighbours (padded entries may hold anything).
        obstacles: static polygons from :func:`build_obstacles`, or None.
        time_horizon, time_horizon_obst: [s] > 0, scalar or (B,).
        time_step: [s] > 0, scalar or (B,); replaces time_horizon for pairs that already overlap.
        neighbor_dist: [m] > 0, scalar or (B,); neighbours need distance < neighbor_dist.
        max_neighbors: at most this many (nearest) neighbours per agent; default K.

    Returns:
        (new_vel (B, 2), feasible (B,) bool); feasible is False where the ORCA half-planes had
        no common point inside the speed disc and linearProgram3 was used.

    Raises:
        ValueError: naming the argument, for wrong shapes, non-finite values, negative radius /
            speed, responsibility outside [0, 1], or non-positive horizons / time step.
    """
    where = "orca_velocities"
    (pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, mask,
     th, tho, dt, nd) = _prepare(pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp,
                                 nb_mask, time_horizon, time_horizon_obst, time_step, neighbor_dist, where,
                                 defer_value_checks=True)
    mn = _max_nb(max_neighbors, nb_pos.shape[1], where)
    obs = _obstacle_arrays(obstacles, where)
    arrays = (pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, mask)
    return _solve_batch(arrays, obs, (th, tho, dt, nd, mn),
                        lambda: _check_values(*arrays, where),  # the kernel checks values per agent; name the argument
                        "orca_velocities: input check of the kernel and _check_values disagree")


def _solve_batch(arrays: tuple, obs: tuple, options: tuple, name_the_bad_value, disagreement: str):
    """The kernel over a batch of kernel-ready ``arrays`` (pos .. nb_mask), obstacle arrays ``obs`` and
    per-agent ``options`` (horizons, time step, neighbour distance, max neighbours): on one thread
    for a small batch, in parallel for a large one. Where the kernel flags a value,
    ``name_the_bad_value()`` raises the ValueError naming it (``disagreement`` if it does not)."""
    n_b = arrays[0].shape[0]
    out = np.empty((n_b, 2), dtype=np.float64)
    feas = np.empty(n_b, dtype=np.bool_)
    bad = np.zeros(n_b, dtype=np.bool_)
    if n_b == 0:
        return out, feas
    args = arrays + obs + options + (out, feas, bad, _NO_LINES, _NO_COUNTS)
    if n_b < _PARALLEL_MIN_BATCH:
        _solve_range(0, n_b, *args)
    else:
        # numba's workqueue threading layer must not be entered from two threads at once
        with _lock:
            _solve_parallel(*args, _CHUNK)
    if bad.any():
        name_the_bad_value()
        raise AssertionError(disagreement)
    return out, feas


def orca_velocities_preshaped(pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, nb_mask,
                              time_horizon: float, time_horizon_obst: float, time_step: float,
                              neighbor_dist: float, max_neighbors: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`orca_velocities` without obstacles, for a caller that builds its arrays itself:
    float64 (bool for ``nb_mask``), C-contiguous and of the documented shapes, ``nb_resp`` (B, K),
    the four options plain positive numbers. The same kernel on the same arrays, so the same
    velocities to the bit (``test_orca.py``); what it leaves out is only the shape and dtype checks,
    which cost a single vessel's call (a node's step) twice the kernel. The kernel still checks
    every value: a non-finite or out-of-range one raises :func:`orca_velocities`' ValueError,
    naming the argument."""
    n_b = nb_pos.shape[0]
    arrays = (pos, vel, pref, radius, max_speed, nb_pos, nb_vel, nb_radius, nb_resp, nb_mask)
    options = (np.full(n_b, float(time_horizon)), np.full(n_b, float(time_horizon_obst)),
               np.full(n_b, float(time_step)), np.full(n_b, float(neighbor_dist)), int(max_neighbors))
    # a flagged value (or option): orca_velocities' own checks name it
    return _solve_batch(arrays, _EMPTY._arrays(), options,
                        lambda: orca_velocities(*arrays, None, time_horizon, time_horizon_obst, time_step,
                                                neighbor_dist, max_neighbors),
                        "orca_velocities_preshaped: the kernel flagged a value that orca_velocities accepts")


def _single_call(position, velocity, pref_velocity, radius, max_speed, nb_pos, nb_vel, nb_radius,
                 nb_resp, nb_mask, obstacles, time_horizon, time_horizon_obst, time_step,
                 neighbor_dist, max_neighbors, where):
    nb_pos = np.asarray(nb_pos, dtype=np.float64)
    if nb_pos.ndim == 2 and nb_pos.shape[0] == 0 and nb_pos.shape[1] != 2:
        nb_pos = nb_pos.reshape(0, 2)
    if nb_pos.ndim != 2 or nb_pos.shape[1] != 2:
        raise ValueError(f"{where}: argument 'nb_pos' must have shape (K, 2), got {nb_pos.shape}")
    k = nb_pos.shape[0]
    if nb_vel is None:
        nb_vel = np.zeros((k, 2))
    nb_vel = np.asarray(nb_vel, dtype=np.float64)
    if k == 0:
        nb_vel = nb_vel.reshape(0, 2)
    if np.ndim(nb_radius) == 0:
        nb_radius = np.full(k, nb_radius, dtype=np.float64)
    if nb_resp is None:
        nb_resp = 0.5
    if np.ndim(nb_resp) == 0:
        nb_resp = np.full(k, nb_resp, dtype=np.float64)
    if nb_mask is None:
        nb_mask = np.ones(k, dtype=np.bool_)

    def one(x, name, shape):
        arr = np.asarray(x)
        if arr.shape != shape:
            raise ValueError(f"{where}: argument {name!r} must have shape {shape}, got {arr.shape}")
        return arr[None]

    (pos, vel, pref, rad, vmax, nbp, nbv, nbr, nbs, mask,
     th, tho, dt, nd) = _prepare(one(position, "position", (2,)), one(velocity, "velocity", (2,)),
                                 one(pref_velocity, "pref_velocity", (2,)), one(radius, "radius", ()),
                                 one(max_speed, "max_speed", ()), nb_pos[None], one(nb_vel, "nb_vel", (k, 2)),
                                 one(nb_radius, "nb_radius", (k,)), one(nb_resp, "nb_resp", (k,)),
                                 one(nb_mask, "nb_mask", (k,)), time_horizon, time_horizon_obst, time_step,
                                 neighbor_dist, where)
    mn = _max_nb(max_neighbors, k, where)
    obs = _obstacle_arrays(obstacles, where)
    out = np.empty((1, 2))
    feas = np.empty(1, dtype=np.bool_)
    bad = np.zeros(1, dtype=np.bool_)
    lines = np.empty((1, obs[0].shape[0] + k + 1, 4))
    counts = np.zeros((1, 2), dtype=np.int64)
    _solve_range(0, 1, pos, vel, pref, rad, vmax, nbp, nbv, nbr, nbs, mask, *obs, th, tho, dt, nd, mn,
                 out, feas, bad, lines, counts)
    if bad[0]:  # pragma: no cover - _prepare has checked the values already
        raise AssertionError(f"{where}: kernel input check and _check_values disagree")
    return out[0, 0], out[0, 1], bool(feas[0]), lines[0, :counts[0, 0]].copy(), int(counts[0, 1])


def orca_velocity(position, velocity, pref_velocity, radius, max_speed, nb_pos, nb_vel=None, nb_radius=0.0,
                  nb_resp=None, nb_mask=None, obstacles: ObstacleSet | None = None, *, time_horizon,
                  time_horizon_obst, time_step, neighbor_dist=math.inf,
                  max_neighbors: int | None = None) -> tuple[np.ndarray, bool]:
    """ORCA velocity of a single agent (the numba single-agent core, no threading).

    ``nb_pos``/``nb_vel`` are (K, 2), ``nb_radius``/``nb_resp``/``nb_mask`` (K,) or scalars
    (``nb_resp`` defaults to 0.5, ``nb_mask`` to all True).  Other arguments as in
    :func:`orca_velocities`.  Returns ``(new_velocity (2,), feasible)``.
    """
    rx, ry, feas, _, _ = _single_call(position, velocity, pref_velocity, radius, max_speed, nb_pos, nb_vel,
                                      nb_radius, nb_resp, nb_mask, obstacles, time_horizon, time_horizon_obst,
                                      time_step, neighbor_dist, max_neighbors, "orca_velocity")
    return np.array([rx, ry]), bool(feas)


def orca_lines(position, velocity, radius, max_speed, nb_pos, nb_vel=None, nb_radius=0.0, nb_resp=None,
               nb_mask=None, obstacles: ObstacleSet | None = None, *, time_horizon, time_horizon_obst,
               time_step, neighbor_dist=math.inf, max_neighbors: int | None = None,
               return_n_obstacle: bool = False):
    """ORCA half-planes of one agent as an (L, 4) array ``[px, py, dx, dy]``.

    Obstacle lines come first (in RVO2's order), then one line per used neighbour (nearest
    first).  The permitted side is the left of ``(dx, dy)``: ``det(d, p - v) <= 0``.
    With ``return_n_obstacle`` the number of obstacle lines is returned as well.
    Arguments as in :func:`orca_velocity` (the lines do not depend on the preferred velocity).
    """
    _, _, _, lines, n_obst = _single_call(position, velocity, (0.0, 0.0), radius, max_speed, nb_pos, nb_vel,
                                          nb_radius, nb_resp, nb_mask, obstacles, time_horizon,
                                          time_horizon_obst, time_step, neighbor_dist, max_neighbors, "orca_lines")
    if return_n_obstacle:
        return lines, int(n_obst)
    return lines


def rvo2_step(case: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """One RVO2 ``doStep()`` of a reference case (``orca_rvo2_cases.json`` format).

    Every agent sees all other agents (in index order) with responsibility 0.5, all from the
    state before the step; positions advance by ``new_velocity * time_step``.

    Returns:
        (new_velocities (N, 2), new_positions (N, 2)).
    """
    agents = case["agents"]
    n = len(agents)
    pos = np.array([a["position"] for a in agents], dtype=np.float64).reshape(n, 2)
    vel = np.array([a["velocity"] for a in agents], dtype=np.float64).reshape(n, 2)
    pref = np.array([a["pref_velocity"] for a in agents], dtype=np.float64).reshape(n, 2)
    rad = np.array([a["radius"] for a in agents], dtype=np.float64).reshape(n)
    vmax = np.array([a["max_speed"] for a in agents], dtype=np.float64).reshape(n)
    k = max(n - 1, 0)
    idx = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, k)
    obstacles = build_obstacles(case.get("obstacles") or [])
    dt = float(case["time_step"])
    new_vel, _ = orca_velocities(
        pos, vel, pref, rad, vmax, pos[idx], vel[idx], rad[idx], np.full((n, k), 0.5), np.ones((n, k), dtype=bool),
        obstacles, case["time_horizon"], case["time_horizon_obst"], dt,
        neighbor_dist=case.get("neighbor_dist", math.inf), max_neighbors=int(case.get("max_neighbors", k)),
    )
    return new_vel, pos + new_vel * dt


_EMPTY = build_obstacles([])
_NO_LINES = np.empty((0, 1, 4))
_NO_COUNTS = np.empty((0, 2), dtype=np.int64)
