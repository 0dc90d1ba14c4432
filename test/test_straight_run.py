"""core.straight_run: a hull run straight on against moving discs, against hand geometry."""

import math

import numpy as np
import pytest

from usv_formation.core.straight_run import EMPTY_DISC, straight_run_gaps

HULL = 2.425  # m


def test_gaps_of_a_run_against_a_still_and_a_moving_disc():
    # a hull at the origin heading +x; a still disc of radius 3 at (20, 0); 1 s of run
    times = np.array([0.5, 1.0])
    gaps = straight_run_gaps(np.zeros(2), np.array(0.0), np.array([0.0, 4.0, 10.0]), times,
                             np.array([[20.0, 0.0]]), np.zeros((1, 2)), np.array([3.0]), HULL)
    # still: 20 - 3 - 2.425; 4 m/s for 1 s: 16 - 5.425; 10 m/s: 10 - 5.425
    assert gaps == pytest.approx([14.575, 10.575, 4.575])
    # a disc coming at 6 m/s meets the still hull at 1 s: 14 - 5.425
    g = straight_run_gaps(np.zeros(2), np.array(0.0), np.array([0.0]), times, np.array([[20.0, 0.0]]),
                          np.array([[-6.0, 0.0]]), np.array([3.0]), HULL)
    assert g == pytest.approx([8.575])


def test_a_crossing_disc_and_the_heading():
    # heading +y at 2 m/s from the origin; a disc of radius 1 crossing from (10, 4) at -5 m/s in x:
    # at t = 2 s the hull is at (0, 4) and the disc at (0, 4): the rims overlap by 1 + 2.425
    times = np.array([1.0, 2.0, 3.0])
    g = straight_run_gaps(np.zeros(2), np.array(math.pi / 2), np.array([2.0, 0.0]), times,
                          np.array([[10.0, 4.0]]), np.array([[-5.0, 0.0]]), np.array([1.0]), HULL)
    assert g[0] == pytest.approx(-3.425, abs=1e-9)
    # stopped at the origin: nearest at t = 2 s, the disc at (0, 4): 4 - 3.425
    assert g[1] == pytest.approx(4.0 - 3.425, abs=1e-9)


def test_empty_slots_and_no_discs_never_come_near():
    times = np.array([0.5, 1.0])
    assert straight_run_gaps(np.zeros(2), np.array(0.0), np.array([1.0]), times, np.array([[1.0, 0.0]]),
                             np.zeros((1, 2)), np.array([EMPTY_DISC]), HULL)[0] == math.inf
    none = straight_run_gaps(np.zeros((3, 2)), np.zeros(3), np.ones((3, 4)), times, np.zeros((3, 0, 2)),
                             np.zeros((3, 0, 2)), np.zeros((3, 0)), HULL)
    assert none.shape == (3, 4) and np.all(none == math.inf)


def test_one_set_of_discs_broadcasts_over_the_hulls():
    # two environments, three hulls each, one shared disc set per environment (E, 1, C, ...)
    rng = np.random.default_rng(3)
    pos, psi = rng.uniform(-20, 20, (2, 3, 2)), rng.uniform(-3, 3, (2, 3))
    speeds = np.broadcast_to(np.arange(4.0), (2, 3, 4))
    centres, vel, radii = rng.uniform(-20, 20, (2, 1, 5, 2)), rng.uniform(-2, 2, (2, 1, 5, 2)), rng.uniform(1, 5, (2, 1, 5))
    times = np.arange(1, 11) * 0.5
    g = straight_run_gaps(pos, psi, speeds, times, centres, vel, radii, HULL)
    assert g.shape == (2, 3, 4)
    for e in range(2):
        for i in range(3):
            one = straight_run_gaps(pos[e, i], psi[e, i], speeds[e, i], times, centres[e, 0], vel[e, 0], radii[e, 0], HULL)
            assert g[e, i] == pytest.approx(one, abs=1e-12)


def test_times_must_be_one_dimensional():
    with pytest.raises(ValueError, match="'times'"):
        straight_run_gaps(np.zeros(2), np.array(0.0), np.array([1.0]), np.ones((2, 2)), np.zeros((1, 2)),
                          np.zeros((1, 2)), np.ones(1), HULL)
