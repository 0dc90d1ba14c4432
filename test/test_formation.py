"""Formation geometry, eqs. (2)-(5), against hand-worked values."""

import math

import numpy as np
import pytest

from usv_formation.core import formation as fm
from usv_formation.core.params import ParameterError


def test_expected_positions_hand_worked():
    leader = np.array([[10.0, 5.0], [10.0, 5.0]])
    chi = np.array([0.0, math.pi / 2])
    d = np.array([20.0, 20.0])
    theta = np.array([math.pi / 2, 5 * math.pi / 6])
    exp = fm.expected_positions(leader, chi, d, theta)
    # chi = 0: theta = 90 deg puts the follower 20 m to port -> (10, 25); theta = 150 deg:
    # (10 + 20 cos 150, 5 + 20 sin 150) = (-7.3205, 15)
    np.testing.assert_allclose(exp[0], [[10.0, 25.0], [10 - 10 * math.sqrt(3), 15.0]], atol=1e-12)
    # chi = 90 deg: 90 + 90 = 180 -> (-10, 5); 90 + 150 = 240 deg -> (10 - 10, 5 - 17.3205)
    np.testing.assert_allclose(exp[1], [[-10.0, 5.0], [0.0, 5 - 10 * math.sqrt(3)]], atol=1e-12)


def test_errors_and_mean_error():
    expected = np.array([[[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]]])
    actual = np.zeros((1, 3, 2))
    e = fm.follower_errors(expected, actual)
    np.testing.assert_allclose(e, [[0.0, 5.0, math.sqrt(2)]])
    np.testing.assert_allclose(fm.formation_error(e), [(5 + math.sqrt(2)) / 3])
    np.testing.assert_allclose(fm.formation_error(e, np.array([[True, True, False]])), [2.5])
    assert fm.formation_error(e, np.zeros((1, 3), bool))[0] == 0.0


def test_path_direction_course_and_heading():
    eta = np.array([[0, 0, 0.3], [0, 0, 0.3], [0, 0, 0.3]])
    nu = np.array([[3.0, 0, 0], [3.0, 3.0, 0], [0.1, 0.0, 0]])
    chi = fm.path_direction(eta, nu, min_course_speed=0.2)
    np.testing.assert_allclose(chi, [0.3, 0.3 + math.pi / 4, 0.3])


def test_layouts():
    d, th = fm.formation_offsets("triangle", 3, 20.0)
    np.testing.assert_allclose(d, 20.0)
    np.testing.assert_allclose(th, [0, 2 * math.pi / 3, 4 * math.pi / 3])
    d, th = fm.formation_offsets("ring", 2, 15.0)
    np.testing.assert_allclose(th, [math.pi / 2, 3 * math.pi / 2])
    d, th = fm.formation_offsets("wedge", 4, 10.0)
    np.testing.assert_allclose(d, [10, 10, 20, 20])
    np.testing.assert_allclose(th, [5 * math.pi / 6, -5 * math.pi / 6] * 2)
    d, th = fm.formation_offsets("hexagon", 6, 20.0)
    np.testing.assert_allclose(np.diff(th), math.pi / 3)


@pytest.mark.parametrize("args, word", [
    (("pentagram", 3, 20.0), "pentagram"),
    (("triangle", 4, 20.0), "triangle"),
    (("ring", 0, 20.0), "n_followers"),
    (("ring", 3, -1.0), "spacing"),
    (("ring", 3, float("nan")), "spacing"),
])
def test_bad_layout_names_the_problem(args, word):
    with pytest.raises(ParameterError, match=word):
        fm.formation_offsets(*args)
