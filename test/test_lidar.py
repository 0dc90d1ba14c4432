"""Tests of usv_formation.core.lidar against hand-worked geometry and a slow reference."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from usv_formation.core import lidar
from usv_formation.core.lidar import MAX_RANGE, N_BEAMS, beam_angles, scan

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def one(x=0.0, y=0.0, psi=0.0):
    return np.array([[[x, y, psi]]], dtype=np.float64)


def circles_of(*rows):
    return np.array([rows], dtype=np.float64).reshape(1, -1, 3)


def segs_of(*rows):
    return np.array([rows], dtype=np.float64).reshape(1, -1, 4)


def boxes_of(*rows):
    return np.array([rows], dtype=np.float64).reshape(1, -1, 5)


# --------------------------------------------------------------------------- slow reference


def ref_ray_segment(ox, oy, dx, dy, x1, y1, x2, y2):
    """Smallest t >= 0 with o + t d on the segment, or None (pure Python, world frame)."""
    ex, ey = x2 - x1, y2 - y1
    if ex == 0.0 and ey == 0.0:
        return None
    # Solve [d, -e] [t, s]^T = p1 - o by Cramer's rule.
    rx, ry = x1 - ox, y1 - oy
    det = dx * (-ey) - dy * (-ex)
    if det == 0.0:
        if rx * dy - ry * dx != 0.0:
            return None
        ts = sorted([rx * dx + ry * dy, (x2 - ox) * dx + (y2 - oy) * dy])
        if ts[1] < 0.0:
            return None
        return max(ts[0], 0.0)
    t = (rx * (-ey) - ry * (-ex)) / det
    s = (dx * ry - dy * rx) / det
    if t >= 0.0 and 0.0 <= s <= 1.0:
        return t
    return None


def ref_ray_circle(ox, oy, dx, dy, cx, cy, r):
    if r <= 0.0:
        return None
    fx, fy = ox - cx, oy - cy
    c = fx * fx + fy * fy - r * r
    if c <= 0.0:
        return 0.0
    b = fx * dx + fy * dy
    disc = b * b - c
    if disc < 0.0:
        return None
    t = -b - math.sqrt(disc)
    return t if t >= 0.0 else None


def ref_corners(cx, cy, yaw, hl, hb):
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for lx, ly in ((hl, hb), (-hl, hb), (-hl, -hb), (hl, -hb)):
        out.append((cx + c * lx - s * ly, cy + s * lx + c * ly))
    return out


def ref_ray_box(ox, oy, dx, dy, cx, cy, yaw, hl, hb):
    if hl <= 0.0:
        return None
    c, s = math.cos(yaw), math.sin(yaw)
    lx = c * (ox - cx) + s * (oy - cy)
    ly = -s * (ox - cx) + c * (oy - cy)
    if abs(lx) <= hl and abs(ly) <= hb:
        return 0.0
    pts = ref_corners(cx, cy, yaw, hl, hb)
    best = None
    for i in range(4):
        (x1, y1), (x2, y2) = pts[i], pts[(i + 1) % 4]
        t = ref_ray_segment(ox, oy, dx, dy, x1, y1, x2, y2)
        if t is not None and (best is None or t < best):
            best = t
    return best


def ref_scan(poses, circles, segments, boxes, self_box, n_beams=24, max_range=60.0):
    E, V = poses.shape[:2]
    sb = np.broadcast_to(np.asarray(self_box), (E, V))
    out = np.full((E, V, n_beams), max_range)
    for e in range(E):
        segs = segments[e % segments.shape[0]]
        for v in range(V):
            x, y, psi = (float(a) for a in poses[e, v])
            for k in range(n_beams):
                ang = psi + 2.0 * math.pi * k / n_beams
                dx, dy = math.cos(ang), math.sin(ang)
                hits = []
                for cx, cy, r in circles[e]:
                    hits.append(ref_ray_circle(x, y, dx, dy, cx, cy, r))
                for x1, y1, x2, y2 in segs:
                    hits.append(ref_ray_segment(x, y, dx, dy, x1, y1, x2, y2))
                for j, bx in enumerate(boxes[e]):
                    if j != sb[e, v]:
                        hits.append(ref_ray_box(x, y, dx, dy, *bx))
                hits = [h for h in hits if h is not None]
                if hits:
                    out[e, v, k] = min(min(hits), max_range)
    return out


def random_scene(rng, E, V, n_circ, n_seg, n_ship, shared_segments):
    poses = np.concatenate(
        [rng.uniform(-40, 40, (E, V, 2)), rng.uniform(-4, 4, (E, V, 1))], axis=-1
    )
    circles = np.concatenate(
        [rng.uniform(-70, 70, (E, n_circ, 2)), rng.uniform(0.5, 12, (E, n_circ, 1))], axis=-1
    )
    circles[:, ::4, 2] = 0.0  # padding slots
    SE = 1 if shared_segments else E
    a = rng.uniform(-80, 80, (SE, n_seg, 2))
    b = a + rng.uniform(-60, 60, (SE, n_seg, 2))
    segments = np.concatenate([a, b], axis=-1)
    segments[:, ::5, 2:] = segments[:, ::5, :2]  # zero-length padding
    hulls = np.concatenate(
        [poses, np.full((E, V, 1), 2.5), np.full((E, V, 1), 1.0)], axis=-1
    )
    ships = np.concatenate(
        [
            rng.uniform(-70, 70, (E, n_ship, 2)),
            rng.uniform(-4, 4, (E, n_ship, 1)),
            rng.uniform(3, 25, (E, n_ship, 1)),
            rng.uniform(1, 6, (E, n_ship, 1)),
        ],
        axis=-1,
    )
    ships[:, -1, 3] = 0.0  # padding slot
    boxes = np.concatenate([hulls, ships], axis=1)
    return poses, circles, segments, boxes


# --------------------------------------------------------------------------- beam layout


def test_beam_layout():
    a = beam_angles()
    assert N_BEAMS == 24 and MAX_RANGE == 60.0
    assert a.shape == (24,) and a.dtype == np.float64
    assert a[0] == 0.0
    assert a[6] == pytest.approx(math.pi / 2)  # port
    assert a[12] == pytest.approx(math.pi)  # astern
    assert a[18] == pytest.approx(3 * math.pi / 2)  # starboard
    assert np.allclose(np.diff(a), 2 * math.pi / 24)  # LaserScan angle_increment
    assert beam_angles(4).tolist() == pytest.approx([0, math.pi / 2, math.pi, 1.5 * math.pi])


# --------------------------------------------------------------------------- circles


def test_circle_ahead_reads_distance_to_surface():
    r = scan(one(), circles_of([30, 0, 5]), None, None)
    assert r.shape == (1, 1, 24) and r.dtype == np.float64
    assert r[0, 0, 0] == pytest.approx(25.0, abs=1e-12)
    # every other beam passes beside it: at 15 deg the miss distance is 30 sin 15 = 7.8 > 5
    assert np.all(r[0, 0, 1:] == 60.0)


def test_heading_rotates_beams():
    r = scan(one(psi=math.pi / 2), circles_of([30, 0, 5]), None, None)
    # heading north, the obstacle to the east is on the starboard side: beam 18
    assert r[0, 0, 18] == pytest.approx(25.0, abs=1e-12)
    assert np.all(np.delete(r[0, 0], 18) == 60.0)
    r = scan(one(psi=-math.pi / 2), circles_of([30, 0, 5]), None, None)
    assert r[0, 0, 6] == pytest.approx(25.0, abs=1e-12)  # heading south: to port
    r = scan(one(psi=math.radians(15)), circles_of([30, 0, 5]), None, None)
    assert r[0, 0, 23] == pytest.approx(25.0, abs=1e-12)


def test_vessel_position_offsets_rays():
    r = scan(one(x=-10, y=40, psi=math.pi), circles_of([-40, 40, 5]), None, None)
    assert r[0, 0, 0] == pytest.approx(25.0, abs=1e-12)


@pytest.mark.parametrize("inside", [True, False])
def test_grazing_beam(inside):
    # Place the circle so that beam 2 (30 deg) is tangent to it to within 1e-7 rad.
    d, rad = 30.0, 5.0
    alpha = math.asin(rad / d)
    off = -1e-7 if inside else 1e-7
    th = math.radians(30) + alpha + off
    r = scan(one(), circles_of([d * math.cos(th), d * math.sin(th), rad]), None, None)
    if inside:
        assert r[0, 0, 2] == pytest.approx(math.sqrt(d * d - rad * rad), abs=1e-2)
    else:
        assert r[0, 0, 2] == 60.0


def test_circle_beyond_range_and_range_edge():
    assert np.all(scan(one(), circles_of([70, 0, 5]), None, None) == 60.0)
    assert scan(one(), circles_of([64, 0, 5]), None, None)[0, 0, 0] == pytest.approx(59.0)
    # max_range is honoured
    r = scan(one(), circles_of([30, 0, 5]), None, None, max_range=20.0)
    assert np.all(r == 20.0)


def test_origin_inside_circle_reads_zero_everywhere():
    r = scan(one(), circles_of([2, 1, 5], [30, 0, 1]), segs_of([10, -9, 10, 9]), None)
    assert np.all(r == 0.0)
    # on the surface counts as inside
    assert np.all(scan(one(x=5.0), circles_of([0, 0, 5]), None, None) == 0.0)


def test_padding_slots_never_hit():
    # r <= 0 at the origin, a zero-length segment across beam 0 and hl <= 0 at the origin.
    r = scan(
        one(),
        circles_of([0, 0, 0.0], [0, 0, -3.0], [30, 0, 5]),
        segs_of([10, 0, 10, 0]),
        boxes_of([0, 0, 0, 0.0, 5.0], [0, 0, 0, -1.0, 5.0]),
    )
    assert r[0, 0, 0] == pytest.approx(25.0)
    assert np.all(r[0, 0, 1:] == 60.0)


# --------------------------------------------------------------------------- segments


def test_segment_wall():
    r = scan(one(), None, segs_of([10, -100, 10, 100]), None)[0, 0]
    ang = beam_angles()
    for k in range(24):
        a = math.atan2(math.sin(ang[k]), math.cos(ang[k]))
        if abs(a) < math.atan(100 / 10) and 10 / math.cos(a) < 60:
            assert r[k] == pytest.approx(10 / math.cos(a), abs=1e-9), k
        else:
            assert r[k] == 60.0, k
    assert r[0] == pytest.approx(10.0, abs=1e-12)
    assert r[1] == pytest.approx(10.3528, abs=1e-4)  # 15 deg
    assert r[23] == pytest.approx(10.3528, abs=1e-4)
    assert r[4] == pytest.approx(20.0, abs=1e-9)  # 60 deg
    assert r[5] == pytest.approx(38.6370, abs=1e-4)  # 75 deg
    assert r[6] == 60.0 and r[12] == 60.0


def test_short_segment_and_endpoints():
    # segment x = 10, y in [0, 5]: beam 0 hits at its end point, beam 1 (15 deg) passes at
    # y = 2.68 < 5 and hits, beam 2 (30 deg) would need y = 5.77 > 5 and misses.
    r = scan(one(), None, segs_of([10, 0, 10, 5]), None)[0, 0]
    assert r[0] == pytest.approx(10.0)
    assert r[1] == pytest.approx(10 / math.cos(math.radians(15)))
    assert r[2] == 60.0 and r[23] == 60.0
    # reversed direction gives the same
    r2 = scan(one(), None, segs_of([10, 5, 10, 0]), None)[0, 0]
    assert np.allclose(r, r2, atol=1e-12)


def test_collinear_segment():
    # beam 0 runs along the segment from x = 20 to x = 30: it meets the near end point.
    r = scan(one(), None, segs_of([30, 0, 20, 0]), None)[0, 0]
    assert r[0] == pytest.approx(20.0)
    assert np.all(r[1:] == 60.0)
    # lidar sitting on a segment reads 0 on every beam
    assert np.all(scan(one(x=25.0), None, segs_of([30, 0, 20, 0]), None) == 0.0)


def test_long_segment_clipped_to_range():
    # A long wall far to the side: only the part within 60 m may be hit.
    r = scan(one(), None, segs_of([-500, 50, 500, 50]), None)[0, 0]
    for k, a in enumerate(beam_angles()):
        s = math.sin(a)
        expect = 50 / s if s > 0 and 50 / s < 60 else 60.0
        assert r[k] == pytest.approx(expect, abs=1e-9), k


def test_shared_and_per_env_segments():
    poses = np.zeros((3, 1, 3))
    shared = segs_of([10, -5, 10, 5])
    r = scan(poses, None, shared, None)
    assert np.allclose(r[:, 0, 0], 10.0)
    per_env = np.array(
        [[[10, -5, 10, 5]], [[20, -5, 20, 5]], [[30, -5, 30, 5]]], dtype=np.float64
    )
    r = scan(poses, None, per_env, None)
    assert np.allclose(r[:, 0, 0], [10.0, 20.0, 30.0])


def test_polygon_island():
    from usv_formation.core.geometry import polygon_to_segments

    square = polygon_to_segments([[20, -5], [30, -5], [30, 5], [20, 5]])
    r = scan(one(), None, square[None], None)[0, 0]
    assert r[0] == pytest.approx(20.0)
    # heading straight away from it, the stern beam sees it
    r = scan(one(psi=math.pi), None, square[None], None)[0, 0]
    assert r[12] == pytest.approx(20.0) and r[0] == 60.0


# --------------------------------------------------------------------------- boxes


def test_box_ship():
    ship = boxes_of([50, 0, 0, 20, 5])  # 40 m x 10 m
    r = scan(one(), None, None, ship)[0, 0]
    assert r[0] == pytest.approx(30.0, abs=1e-12)
    # 15 deg: hits the near face x = 30 at y = 8.04 > 5? no -> misses; face is 10 m wide.
    assert r[1] == 60.0
    ship = boxes_of([50, 0, math.pi / 2, 20, 5])
    r = scan(one(), None, None, ship)[0, 0]
    assert r[0] == pytest.approx(45.0, abs=1e-12)
    # the broadside face spans y in [-20, 20] at x = 45: 15 deg hits at 45 / cos 15
    assert r[1] == pytest.approx(45 / math.cos(math.radians(15)), abs=1e-9)
    # the hull corner (45, 20) is at 24.0 deg, so beam 2 (30 deg) misses
    assert r[2] == 60.0


def test_box_side_and_rotation():
    # yaw 45 deg square 10 x 10 centred at (0.5, 30): its lowest corner is at
    # (0.5, 30 - 5 sqrt 2); beam 6 (port, x = 0) meets the face y = 30 - 5 sqrt 2 + (0.5 - x)
    # at y = 30.5 - 5 sqrt 2.
    r = scan(one(), None, None, boxes_of([0.5, 30, math.pi / 4, 5, 5]))[0, 0]
    assert r[6] == pytest.approx(30.5 - 5 * math.sqrt(2), abs=1e-9)
    # box yaw pi is the same rectangle as yaw 0
    a = scan(one(), None, None, boxes_of([40, 10, 0.3, 12, 4]))
    b = scan(one(), None, None, boxes_of([40, 10, 0.3 + math.pi, 12, 4]))
    assert np.allclose(a, b, atol=1e-9)


def test_origin_inside_box_reads_zero():
    r = scan(one(x=45.0, y=2.0), circles_of([60, 0, 3]), None, boxes_of([50, 0, 0, 20, 5]))
    assert np.all(r == 0.0)


def test_self_box_excluded_others_seen():
    poses = np.array([[[0, 0, 0], [20, 0, 0]]], dtype=np.float64)
    hulls = np.array([[[0, 0, 0, 2.5, 1.0], [20, 0, 0, 2.5, 1.0]]])
    r = scan(poses, None, None, hulls, np.array([0, 1]))
    assert r[0, 0, 0] == pytest.approx(17.5)  # v0 sees v1's stern
    assert r[0, 1, 12] == pytest.approx(17.5)  # v1 sees v0's bow astern
    assert np.all(np.delete(r[0, 0], 0) == 60.0)
    assert np.all(np.delete(r[0, 1], 12) == 60.0)
    # (E, V) self_box, and hull order not tied to vessel order
    r2 = scan(poses, None, None, hulls[:, ::-1].copy(), np.array([[1, 0]]))
    assert np.array_equal(r, r2)
    # without exclusion each lidar sits inside its own hull
    assert np.all(scan(poses, None, None, hulls) == 0.0)
    assert np.all(scan(poses, None, None, hulls, np.array([-1, -1])) == 0.0)


# --------------------------------------------------------------------------- batched vs reference


@pytest.mark.parametrize(
    "seed, shared, n_beams, max_range, self_box_2d",
    [
        (0, True, 24, 60.0, False),
        (1, False, 24, 60.0, True),
        (2, True, 37, 25.0, True),
        (3, False, 360, 90.0, False),
        (4, True, 1, 60.0, False),
        (5, False, 2, 60.0, True),
        (6, True, 3, 40.0, False),
    ],
)
def test_matches_reference(seed, shared, n_beams, max_range, self_box_2d):
    rng = np.random.default_rng(seed)
    E, V = 5, 4
    poses, circles, segments, boxes = random_scene(rng, E, V, 8, 10, 5, shared)
    # a few vessels sitting inside shapes
    circles[0, 1] = [poses[0, 0, 0] + 1.0, poses[0, 0, 1], 3.0]
    boxes[1, V] = [poses[1, 2, 0], poses[1, 2, 1] + 1.0, 0.4, 6.0, 2.0]
    sb = np.arange(V)
    if self_box_2d:
        sb = np.tile(sb, (E, 1))
        sb[2, 3] = -1  # this vessel then sits inside its own hull
    got = scan(poses, circles, segments, boxes, sb, n_beams=n_beams, max_range=max_range)
    want = ref_scan(poses, circles, segments, boxes, sb, n_beams, max_range)
    assert got.shape == (E, V, n_beams)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # the scenes are not trivial: a fair mix of hits, misses and collisions
    assert 0.2 < np.mean(want < max_range) < 0.95
    assert np.all(want[0, 0] == 0.0) and np.all(want[1, 2] == 0.0)


def test_matches_reference_many_small_scenes():
    rng = np.random.default_rng(42)
    for _ in range(20):
        E, V = 3, 2
        poses, circles, segments, boxes = random_scene(
            rng, E, V, int(rng.integers(0, 4)), int(rng.integers(0, 4)), 2, bool(rng.integers(2))
        )
        sb = np.arange(V)
        got = scan(poses, circles, segments, boxes, sb)
        want = ref_scan(poses, circles, segments, boxes, sb)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_fast_atan2_error_bound():
    # The beam windows rely on this bound (with margin _WINDOW_MARGIN on each side).
    ang = np.linspace(-math.pi, math.pi, 200001)
    rad = np.array([1e-3, 1.0, 1e3])
    worst = 0.0
    for r in rad:
        for a in ang[::7] if r != 1.0 else ang:
            y, x = r * math.sin(a), r * math.cos(a)
            worst = max(worst, abs(lidar._fast_atan2(y, x) - math.atan2(y, x)))
    assert worst < 1.2e-5 < lidar._WINDOW_MARGIN / 5


def test_out_buffer_is_reused():
    out = np.full((1, 1, 24), -1.0)
    res = scan(one(), circles_of([30, 0, 5]), None, None, out=out)
    assert res is out
    assert out[0, 0, 0] == pytest.approx(25.0) and out[0, 0, 1] == 60.0
    # and fully overwritten on the next call
    scan(one(), None, None, None, out=out)
    assert np.all(out == 60.0)


def test_empty_and_numeric_inputs():
    # no shapes at all; integer inputs are accepted and converted
    assert np.all(scan(np.zeros((2, 3, 3)), None, None, None) == 60.0)
    r = scan(np.zeros((1, 1, 3), dtype=np.int32), np.array([[[30, 0, 5]]]), None, None)
    assert r[0, 0, 0] == 25.0
    assert scan(np.zeros((0, 3, 3)), None, None, None).shape == (0, 3, 24)


# --------------------------------------------------------------------------- validation


def test_nonfinite_pose_message():
    poses = np.zeros((1, 3, 3))
    poses[0, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"poses must be finite; got nan at index \(0, 2, 1\)"):
        scan(poses, None, None, None)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(poses=np.zeros((1, 3))), "poses"),
        (dict(poses=np.zeros((1, 1, 2))), "poses"),
        (dict(poses=np.array([[["a", "b", "c"]]])), "poses"),
        (dict(circles=np.zeros((2, 1, 3))), "circles"),
        (dict(circles=np.zeros((1, 1, 4))), "circles"),
        (dict(circles=np.array([[[np.inf, 0, 1]]])), "circles"),
        (dict(segments=np.zeros((2, 1, 4))), "segments"),
        (dict(segments=np.zeros((1, 4))), "segments"),
        (dict(segments=np.array([[[0, 0, np.nan, 1]]])), "segments"),
        (dict(boxes=np.zeros((1, 1, 4))), "boxes"),
        (dict(boxes=np.array([[[0, 0, 0, 2, -1.0]]])), "boxes"),
        (dict(boxes=np.zeros((1, 2, 5)), self_box=np.array([2])), "self_box"),
        (dict(boxes=np.zeros((1, 2, 5)), self_box=np.array([-2])), "self_box"),
        (dict(self_box=np.array([0.0])), "self_box"),
        (dict(self_box=np.array([0, 0])), "self_box"),
        (dict(n_beams=0), "n_beams"),
        (dict(n_beams=2.5), "n_beams"),
        (dict(max_range=-1.0), "max_range"),
        (dict(max_range=float("inf")), "max_range"),
        (dict(out=np.zeros((1, 1, 23))), "out"),
        (dict(out=np.zeros((1, 1, 24), dtype=np.float32)), "out"),
        (dict(out=np.zeros((1, 1, 48))[..., ::2]), "out"),
    ],
)
def test_bad_input_names_argument(kwargs, name):
    args = dict(poses=np.zeros((1, 1, 3)), circles=None, segments=None, boxes=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        scan(**args)


def test_core_imports_no_ros_or_torch():
    code = (
        "import sys; import usv_formation.core.lidar, usv_formation.core.geometry; "
        "bad = [m for m in ('rclpy', 'torch') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)
