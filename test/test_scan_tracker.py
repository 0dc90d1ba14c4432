"""The scan tracker (usv_formation.policies.scan_tracker): clusters, discs and motion from scans."""

from __future__ import annotations

import math

import numpy as np

from usv_formation.core.lidar import scan
from usv_formation.policies.scan_tracker import ScanTracker, cluster_beams, scan_points


def _scan(eta, circles):
    return scan(eta, circles, np.zeros((1, 1, 4)), np.zeros((1, 1, 5)), np.array([-1]))


def test_scan_points_are_where_the_beams_end():
    eta = np.array([[10.0, -5.0, math.pi / 2]])
    ranges = np.full((1, 24), 60.0)
    ranges[0, 0], ranges[0, 6] = 12.0, 3.0  # bow (north here) and port (west)
    pts, hit = scan_points(eta, ranges, 60.0)
    assert hit[0].sum() == 2
    np.testing.assert_allclose(pts[0, 0], [10.0, 7.0], atol=1e-12)
    np.testing.assert_allclose(pts[0, 6], [7.0, -5.0], atol=1e-12)


def test_cluster_beams_links_neighbours_and_wraps_round_beam_zero():
    B = 8
    ang = 2 * math.pi * np.arange(B) / B
    r = np.array([5.0, 60, 60, 20.0, 20.0, 60, 60, 5.0])
    pts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1)
    hit = r < 60
    lab = cluster_beams(pts, hit, gap=6.0)
    assert lab[1] == lab[2] == lab[5] == lab[6] == -1
    assert lab[0] == lab[7]  # 5 m at 0 and 315 deg: 3.8 m apart, across beam 0
    assert lab[3] != lab[4]  # 20 m at 135 and 180 deg: 15.3 m apart
    # with a link that grows with range (1.3 x range x beam step = 20.4 m here) they join
    lab2 = cluster_beams(pts, hit, gap=6.0, ranges=r, rel_gap=1.3 * 2 * math.pi / B)
    assert lab2[3] == lab2[4]


def test_a_one_beam_return_is_a_disc_filling_its_beam_gap():
    """One beam lit at range rho: radius rho sin(7.5 deg) / (1 - sin(7.5 deg)), the centre that
    radius beyond the return along the beam."""
    t = ScanTracker((1, 1), 0.5)
    eta = np.zeros((1, 1, 3))
    ranges = np.full((1, 1, 24), 60.0)
    ranges[0, 0, 3] = 30.0  # 45 deg
    cen, rad, vel, on = t.update(eta, ranges, 60.0)
    s = math.sin(math.radians(7.5))
    r_exp = 30.0 * s / (1 - s)
    assert on[0, 0].sum() == 1
    assert abs(rad[0, 0, 0] - r_exp) < 1e-9
    np.testing.assert_allclose(cen[0, 0, 0], (30.0 + r_exp) * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)]),
                               atol=1e-9)
    np.testing.assert_allclose(vel[0, 0, 0], 0.0)  # first sight: at rest


def test_motion_along_the_beam_is_estimated():
    """An obstacle closing on a stopped vessel along a beam at 1.5 m/s: the estimate's mean over
    the last 10 s is within 0.3 m/s of the truth."""
    t = ScanTracker((1, 1), 0.5)
    eta = np.zeros((1, 1, 3))
    c0, v = np.array([50.0, 0.0]), np.array([-1.5, 0.0])
    est = []
    for k in range(50):
        circ = np.array([[[*(c0 + v * 0.5 * k), 4.0]]])
        cen, rad, vel, on = t.update(eta, _scan(eta, circ), 60.0)
        assert on[0, 0].sum() == 1
        est.append(vel[0, 0, np.flatnonzero(on[0, 0])[0]])
    mean = np.mean(est[-20:], axis=0)
    assert np.hypot(*(mean - v)) < 0.3, mean


def test_reset_forgets_the_tracks_of_that_environment_only():
    t = ScanTracker((2, 1), 0.5)
    eta = np.zeros((2, 1, 3))
    ranges = np.full((2, 1, 24), 60.0)
    ranges[:, 0, 0] = 20.0
    t.update(eta, ranges, 60.0)
    ranges[:, 0, 0] = 19.0
    t.update(eta, ranges, 60.0)
    t.reset(np.array([True, False]))
    ranges[:, 0, 0] = 18.0
    _, _, vel, on = t.update(eta, ranges, 60.0)
    assert np.allclose(vel[0, 0, 0], 0.0)  # forgotten: first sight again
    assert vel[1, 0, 0, 0] < -0.1  # kept: closing


def test_returns_near_a_known_thing_are_not_tracked():
    """A fellow whose position the formation shares (``known_xy``) is known: its returns make
    no disc, while a circle beside it does."""
    t = ScanTracker((1, 1), 0.5)
    eta = np.zeros((1, 1, 3))
    circles = np.array([[[20.0, 0.0, 2.0], [0.0, 25.0, 3.0]]])  # ahead, and to port
    ranges = _scan(eta, circles)
    _, _, _, on = t.update(eta, ranges, 60.0)
    assert on[0, 0].sum() == 2
    t2 = ScanTracker((1, 1), 0.5)
    cen, _, _, on = t2.update(eta, ranges, 60.0, known_xy=np.array([[[[20.5, 0.0]]]]))
    assert on[0, 0].sum() == 1
    np.testing.assert_allclose(cen[0, 0, np.flatnonzero(on[0, 0])[0]], [0.0, 25.0], atol=1.5)


def test_a_crossing_speed_the_returns_do_not_fix_is_left_to_the_prior():
    """A circle far off, lit by one beam while it slides along it (its range falls at 1.5 m/s;
    nothing crosses): the range rate is kept and no crossing speed is invented."""
    t = ScanTracker((1, 1), 0.5)
    eta = np.zeros((1, 1, 3))
    c0, v = np.array([55.0, 0.0]), np.array([-1.5, 0.0])
    for k in range(12):
        circ = np.array([[[*(c0 + v * 0.5 * k), 3.0]]])
        cen, rad, vel, on = t.update(eta, _scan(eta, circ), 60.0)
    est = vel[0, 0, np.flatnonzero(on[0, 0])[0]]
    assert abs(est[1]) < 0.3, est  # across the beam: nothing seen, nothing invented
    assert abs(est[0] - v[0]) < 0.3, est
