"""Tests of usv_formation.core.geometry against hand-worked distances."""

import math

import numpy as np
import pytest

from usv_formation.core.geometry import (
    KIND_BOX,
    KIND_CIRCLE,
    KIND_NONE,
    KIND_SEGMENT,
    box_corners,
    clearance,
    clearance_with_index,
    pack_segments,
    point_box_distance,
    point_segment_distance,
    polygon_to_segments,
)


def pts(*xy):
    return np.array([xy], dtype=np.float64).reshape(1, -1, 2)


def circ(*rows):
    return np.array([rows], dtype=np.float64).reshape(1, -1, 3)


def seg(*rows):
    return np.array([rows], dtype=np.float64).reshape(1, -1, 4)


def box(*rows):
    return np.array([rows], dtype=np.float64).reshape(1, -1, 5)


# --------------------------------------------------------------------------- scalar helpers


def test_point_segment_distance():
    # interior: perpendicular foot inside the segment
    assert point_segment_distance(5.0, 0.0, 0.0, 5.0, 10.0, 5.0) == pytest.approx(5.0)
    # beyond an end point: 3-4-5 triangle to (0, 5)
    assert point_segment_distance(-3.0, 1.0, 0.0, 5.0, 10.0, 5.0) == pytest.approx(5.0)
    assert point_segment_distance(13.0, 9.0, 0.0, 5.0, 10.0, 5.0) == pytest.approx(5.0)
    # on the segment; slanted segment: (0,0)-(10,10), point (10, 0) -> 5 sqrt 2
    assert point_segment_distance(4.0, 5.0, 0.0, 5.0, 10.0, 5.0) == 0.0
    assert point_segment_distance(10.0, 0.0, 0.0, 0.0, 10.0, 10.0) == pytest.approx(
        5 * math.sqrt(2)
    )
    # zero length: distance to the point
    assert point_segment_distance(3.0, 4.0, 0.0, 0.0, 0.0, 0.0) == pytest.approx(5.0)


def test_point_box_distance():
    # box 8 x 4 at the origin
    assert point_box_distance(10.0, 0.0, 0.0, 0.0, 0.0, 4.0, 2.0) == pytest.approx(6.0)  # face
    assert point_box_distance(0.0, -7.0, 0.0, 0.0, 0.0, 4.0, 2.0) == pytest.approx(5.0)  # face
    assert point_box_distance(7.0, 6.0, 0.0, 0.0, 0.0, 4.0, 2.0) == pytest.approx(5.0)  # corner
    assert point_box_distance(1.0, 1.0, 0.0, 0.0, 0.0, 4.0, 2.0) == 0.0  # inside
    assert point_box_distance(4.0, 2.0, 0.0, 0.0, 0.0, 4.0, 2.0) == 0.0  # on the corner
    # rotated by 90 deg: half length now along y
    assert point_box_distance(10.0, 0.0, 0.0, 0.0, math.pi / 2, 4.0, 2.0) == pytest.approx(8.0)
    assert point_box_distance(0.0, 10.0, 0.0, 0.0, math.pi / 2, 4.0, 2.0) == pytest.approx(6.0)
    # offset centre, rotated 45 deg: a corner (local (4, 2)) at distance along the diagonal
    c = (20.0, -3.0)
    yaw = math.pi / 4
    cx = c[0] + math.cos(yaw) * 4 - math.sin(yaw) * 2
    cy = c[1] + math.sin(yaw) * 4 + math.cos(yaw) * 2
    d = (math.cos(yaw) - math.sin(yaw), math.sin(yaw) + math.cos(yaw))  # (1,1) rotated: outward
    n = math.hypot(*d)
    p = (cx + 3 * d[0] / n, cy + 3 * d[1] / n)
    assert point_box_distance(p[0], p[1], c[0], c[1], yaw, 4.0, 2.0) == pytest.approx(3.0)


# --------------------------------------------------------------------------- clearance


def test_clearance_circle():
    c = circ([10, 0, 2])
    d = clearance(pts([0, 0], [10, 5], [11, 0], [12, 0]), c, None, None)
    assert d.shape == (1, 4) and d.dtype == np.float64
    np.testing.assert_allclose(d[0], [8.0, 3.0, 0.0, 0.0], atol=1e-12)


def test_clearance_segment_interior_and_endpoint():
    s = seg([0, 5, 10, 5])
    d = clearance(pts([5, 0], [-3, 1], [14, 8], [7, 5]), None, s, None)
    np.testing.assert_allclose(d[0], [5.0, 5.0, 5.0, 0.0], atol=1e-12)


def test_clearance_box_face_and_corner():
    b = box([0, 0, 0, 4, 2])
    d = clearance(pts([10, 0], [7, 6], [-4, -5], [0, 1]), None, None, b)
    np.testing.assert_allclose(d[0], [6.0, 5.0, 3.0, 0.0], atol=1e-12)
    b = box([0, 0, math.pi / 2, 4, 2])
    d = clearance(pts([10, 0], [0, -10]), None, None, b)
    np.testing.assert_allclose(d[0], [8.0, 6.0], atol=1e-12)


def test_clearance_nearest_of_all_and_index():
    c = circ([0, 0, -1], [30, 0, 5])  # slot 0 is padding
    s = np.array([[[0, 0, 0, 0], [0, 12, 10, 12]]], dtype=np.float64)  # slot 0 padding
    b = box([0, 0, 0, 0, 3], [-20, 0, 0, 4, 2])  # slot 0 padding
    d, kind, idx = clearance_with_index(pts([0, 0], [24, 0], [-10, 0]), c, s, b)
    np.testing.assert_allclose(d[0], [12.0, 1.0, 6.0], atol=1e-12)
    assert kind[0].tolist() == [KIND_SEGMENT, KIND_CIRCLE, KIND_BOX]
    assert idx[0].tolist() == [1, 1, 1]
    d, kind, idx = clearance_with_index(pts([0, 0]), None, None, None)
    assert d[0, 0] == np.inf and kind[0, 0] == KIND_NONE and idx[0, 0] == -1


def test_clearance_self_box_and_shared_segments():
    # vessels at x = 0 and x = 20 with 5 x 2 hulls: each centre is 17.5 m from the other hull
    p = pts([0, 0], [20, 0])
    hulls = box([0, 0, 0, 2.5, 1.0], [20, 0, 0, 2.5, 1.0])
    np.testing.assert_allclose(clearance(p, None, None, hulls, np.array([0, 1]))[0], [17.5, 17.5])
    assert np.all(clearance(p, None, None, hulls) == 0.0)  # inside own hull
    # shared segments across 2 envs, per-env self_box
    p2 = np.concatenate([p, p + [0, 3]], axis=0)
    hulls2 = np.concatenate([hulls, hulls], axis=0)
    wall = seg([-50, 4, 50, 4])
    d = clearance(p2, None, wall, hulls2, np.array([[0, 1], [0, 1]]))
    np.testing.assert_allclose(d, [[4.0, 4.0], [1.0, 1.0]])


def test_clearance_matches_brute_force():
    rng = np.random.default_rng(7)
    E, V = 4, 5
    p = rng.uniform(-50, 50, (E, V, 2))
    c = np.concatenate([rng.uniform(-50, 50, (E, 6, 2)), rng.uniform(-1, 8, (E, 6, 1))], -1)
    s = np.concatenate([rng.uniform(-60, 60, (E, 4, 2)), rng.uniform(-60, 60, (E, 4, 2))], -1)
    b = np.concatenate(
        [rng.uniform(-50, 50, (E, 3, 2)), rng.uniform(-3, 3, (E, 3, 1)),
         rng.uniform(1, 15, (E, 3, 1)), rng.uniform(1, 5, (E, 3, 1))], -1)
    got = clearance(p, c, s, b)
    # brute force on the boundary: sample the shapes densely
    for e in range(E):
        for v in range(V):
            best = np.inf
            q = p[e, v]
            for cx, cy, r in c[e]:
                if r > 0:
                    best = min(best, max(0.0, math.hypot(q[0] - cx, q[1] - cy) - r))
            u = np.linspace(0, 1, 20001)[:, None]
            for x1, y1, x2, y2 in s[e]:
                line = np.array([x1, y1]) + u * np.array([x2 - x1, y2 - y1])
                best = min(best, np.hypot(*(line - q).T).min())
            for cx, cy, yaw, hl, hb in b[e]:
                co, si = math.cos(yaw), math.sin(yaw)
                lx = co * (q[0] - cx) + si * (q[1] - cy)
                ly = -si * (q[0] - cx) + co * (q[1] - cy)
                if abs(lx) <= hl and abs(ly) <= hb:
                    best = 0.0
                corners = box_corners(np.array([cx, cy, yaw, hl, hb]))
                for i in range(4):
                    a0, a1 = corners[i], corners[(i + 1) % 4]
                    line = a0 + u * (a1 - a0)
                    best = min(best, np.hypot(*(line - q).T).min())
            assert got[e, v] == pytest.approx(best, abs=5e-3)
            assert got[e, v] <= best + 1e-9


# --------------------------------------------------------------------------- helpers


def test_box_corners():
    c = box_corners(np.array([10.0, 5.0, 0.0, 4.0, 2.0]))
    assert c.shape == (4, 2)
    np.testing.assert_allclose(c, [[14, 3], [14, 7], [6, 7], [6, 3]])
    c = box_corners(np.array([[[0.0, 0.0, math.pi / 2, 4.0, 2.0]] * 3] * 2))
    assert c.shape == (2, 3, 4, 2)
    np.testing.assert_allclose(c[1, 2], [[2, 4], [-2, 4], [-2, -4], [2, -4]], atol=1e-12)
    # counter-clockwise: positive shoelace area = 4 hl hb
    x, y = c[0, 0, :, 0], c[0, 0, :, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area == pytest.approx(32.0)
    with pytest.raises(ValueError, match="^boxes"):
        box_corners(np.zeros((3, 4)))


def test_polygon_to_segments():
    v = [[0, 0], [10, 0], [10, 5]]
    closed = polygon_to_segments(v)
    np.testing.assert_array_equal(closed, [[0, 0, 10, 0], [10, 0, 10, 5], [10, 5, 0, 0]])
    assert closed.dtype == np.float64
    opened = polygon_to_segments(v, closed=False)
    np.testing.assert_array_equal(opened, [[0, 0, 10, 0], [10, 0, 10, 5]])
    with pytest.raises(ValueError, match="^vertices"):
        polygon_to_segments([[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="^vertices"):
        polygon_to_segments([[0, 0]], closed=False)
    with pytest.raises(ValueError, match="^vertices"):
        polygon_to_segments([[0, 0, 1], [1, 1, 1], [2, 2, 2]])


def test_pack_segments():
    a = polygon_to_segments([[0, 0], [1, 0], [1, 1]])
    b = polygon_to_segments([[5, 5], [6, 5]], closed=False)
    packed = pack_segments([a, b])
    assert packed.shape == (2, 3, 4)
    np.testing.assert_array_equal(packed[1, 0], b[0])
    assert np.all(packed[1, 1:] == 0.0)  # zero-length padding
    assert pack_segments([a]).shape == (1, 3, 4)
    with pytest.raises(ValueError):
        pack_segments([])


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(points=np.zeros((1, 1, 3))), "points"),
        (dict(points=np.array([[[0.0, np.nan]]])), "points"),
        (dict(circles=np.zeros((3, 1, 3))), "circles"),
        (dict(segments=np.zeros((1, 1, 5))), "segments"),
        (dict(boxes=np.zeros((1, 1, 5, 1))), "boxes"),
        (dict(self_box=np.array([3])), "self_box"),
    ],
)
def test_bad_input_names_argument(kwargs, name):
    args = dict(points=np.zeros((1, 1, 2)), circles=None, segments=None, boxes=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        clearance(**args)
