"""The classical controllers' laws against hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from usv_formation.core.guidance import SteeringParams, forca_command
from usv_formation.core.scenario import load_scenario
from usv_formation.core.world import World


@pytest.fixture(scope="module")
def steering():
    return SteeringParams.from_world(World(load_scenario("triangle_static"), 1, seed=0))


def test_forca_tracks_v_new_ahead_at_its_speed(steering):
    # heading east at 3 m/s, v_new 4 m/s due east: no heading error, full speed, no rudder
    rudder, speed = forca_command(np.array([0.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0]), np.array([4.0, 0.0]),
                                  np.array(0.0), steering)
    assert speed == pytest.approx(4.0)
    assert abs(rudder) < 1e-9


def test_forca_slows_by_the_cosine_of_the_heading_error(steering):
    # v_new 60 deg to port: speed |v_new| cos 60 = 2 m/s, rudder to port (positive)
    v = 4.0 * np.array([math.cos(math.pi / 3), math.sin(math.pi / 3)])
    rudder, speed = forca_command(np.array([0.0, 0.0, 0.0]), np.zeros(3), v, np.array(0.0), steering)
    assert speed == pytest.approx(2.0)
    assert rudder > 0.0


def test_forca_keeps_way_on_to_turn_toward_a_target_astern(steering):
    # at rest, v_new 5 m/s dead astern (to port side of astern): the cosine is negative; a stopped
    # hull cannot turn, so the command keeps the turning floor 0.4 x 5 = 2 m/s and full rudder
    v = 5.0 * np.array([math.cos(math.radians(170)), math.sin(math.radians(170))])
    rudder, speed = forca_command(np.array([0.0, 0.0, 0.0]), np.zeros(3), v, np.array(0.0), steering)
    assert speed == pytest.approx(2.0)
    assert rudder == pytest.approx(steering.rudder_max)  # gain 1 x 170 deg saturates at +20 deg


def test_forca_at_rest_when_v_new_is_nearly_zero(steering):
    rudder, speed = forca_command(np.array([0.0, 0.0, 0.0]), np.zeros(3), np.array([0.1, 0.0]),
                                  np.array(0.5), steering)
    assert speed == 0.0
    assert rudder > 0.0  # aligning with the formation's direction chi = 0.5 rad
