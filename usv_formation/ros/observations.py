"""The followers' observation vectors, built from ROS messages (pure functions).

The leader's 31 features are no longer built here: ``leader_node``'s learned policies build them
from the senses (:func:`usv_formation.ros.senses.leader_senses_from_msgs`, then
:func:`usv_formation.core.observations.leader_features`), the same function the engine uses.

The MAPPO / MHA-MAPPO followers were trained on the engine's observations
(:meth:`usv_formation.core.tasks.FormationTask.observe`, 36 per follower). These functions build
the same vectors from what a vessel receives over ROS: its ``nav_msgs/Odometry``, its
``sensor_msgs/LaserScan``, the *actual* rudder angle of its ``<vessel>/joint_states``
(lagged and rate-limited by the servo; the policies saw that, not the commanded angle) and the
leader's odometry. numpy in, numpy out (float32); no node, no publisher, no torch.

For the same state they equal the engine's features to float32 rounding: the only difference
is that a LaserScan carries its ranges as float32 (the engine's are float64), which can move
a lidar feature by one float32 ulp.

Two flavours: ``*_from_state`` takes numpy arrays (pose ``eta = [x, y, psi]`` in
``map``, body velocity ``nu = [u, v, r]``, ranges), ``*_from_msgs`` takes the messages and
converts them with :mod:`usv_formation.ros.convert` first.

Layout (see ``usv_formation/core/observations.py``):

- follower (36): ranges / 60 (24), expected position in the body frame / spacing (2), own
  error |p_exp - p| / spacing, u / 5, v / 5, r, rudder / 25 deg (4), the leader's velocity
  (world frame) in the follower's body frame / 5 (2), ORCA's v_new (world frame) in the body
  frame / 5 (2), 1.0 if the nearest lidar return is closer than the emergency distance S_2
  else 0.0.

The normalisers are the engine's: 60 m is the lidar's range (``core.lidar.MAX_RANGE``), 25 deg
the rudder's mechanical limit of the shipped ``params/vessel.yaml`` (``RUDDER_NORM``; a
vessel file with another limit needs ``rudder_max=``), 5 m/s the speed scale of the tasks.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.lidar import MAX_RANGE
from ..core.tasks import FOLLOWER_OBS
from . import convert

__all__ = [
    "RUDDER_NORM",
    "SPEED_NORM",
    "follower_observation_from_state",
    "follower_observation_from_msgs",
]

RUDDER_NORM = math.radians(25.0)  # rad: VesselParams.rudder_max of the shipped params/vessel.yaml
SPEED_NORM = 5.0  # m/s: u, v and velocities are divided by it in core.tasks


def _own_state(nu: np.ndarray, rudder: float, rudder_max: float) -> np.ndarray:
    return np.array([nu[0] / SPEED_NORM, nu[1] / SPEED_NORM, nu[2], rudder / rudder_max])


def _to_body(vec, psi: float) -> np.ndarray:
    """A world-frame (ENU) 2-vector in the body frame of a vessel with yaw ``psi``."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([c * vec[0] + s * vec[1], -s * vec[0] + c * vec[1]])


def _check(name: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


def follower_observation_from_state(eta, nu, ranges, leader_eta, leader_nu, expected_xy, spacing: float,
                                    rudder: float, v_new_world, emergency_distance: float, *,
                                    rudder_max: float = RUDDER_NORM) -> np.ndarray:
    """One follower's 36 features (float32) from numpy state; see :func:`follower_observation_from_msgs`."""
    eta = _check("eta", eta, (3,))
    nu = _check("nu", nu, (3,))
    ranges = _check("ranges", ranges, (convert.N_BEAMS,))
    leader_eta = _check("leader_eta", leader_eta, (3,))
    leader_nu = _check("leader_nu", leader_nu, (3,))
    expected = _check("expected_xy", expected_xy, (2,))
    v_new = _check("v_new_world", v_new_world, (2,))
    psi = eta[2]
    diff = expected - eta[:2]
    # the leader's world-frame velocity, as the engine computes it (core.vessel.body_to_world)
    cl, sl = np.cos(leader_eta[2]), np.sin(leader_eta[2])
    lead_v = np.array([cl * leader_nu[0] - sl * leader_nu[1], sl * leader_nu[0] + cl * leader_nu[1]])
    emergency = 1.0 if ranges.min() < emergency_distance else 0.0
    feats = np.concatenate([ranges / MAX_RANGE, _to_body(diff, psi) / spacing, [np.hypot(diff[0], diff[1]) / spacing],
                            _own_state(nu, float(rudder), rudder_max), _to_body(lead_v, psi) / SPEED_NORM,
                            _to_body(v_new, psi) / SPEED_NORM, [emergency]])
    out = feats.astype(np.float32)
    assert out.shape == (FOLLOWER_OBS,)
    return out


def follower_observation_from_msgs(odom, scan, leader_odom, expected_xy, spacing: float, rudder: float, v_new_world,
                                   emergency_distance: float, *, rudder_max: float = RUDDER_NORM) -> np.ndarray:
    """One follower's 36 features (float32), the layout of ``FormationTask.observe``.

    ``odom``, ``scan``: the follower's own ``follower_<i>/odom`` and ``follower_<i>/scan``;
    ``leader_odom``: ``leader/odom`` (its velocity, rotated into the world frame, is a feature);
    ``expected_xy``: the follower's expected position (eqs. 2-3) in ``map``; ``spacing``: the
    formation's spacing (m, the scenario's); ``rudder``: the actual rudder angle (rad) of
    ``follower_<i>/joint_states``; ``v_new_world``: ORCA's velocity v_new (eqs. 19-20) in the
    world frame; ``emergency_distance``: S_2 (m) of the follower reward the policy was trained
    with.

    Where v_new comes from is the caller's choice. ``follower_node`` runs ORCA on the
    follower's own lidar returns (:func:`usv_formation.ros.follower_node.forca_from_senses`,
    static discs at the hit points): that is *not* the engine's v_new, which knows the
    neighbours' true positions, radii and velocities (reciprocal between followers) and the
    static polygons; with nothing in lidar range the two agree. A trainer that has the
    engine's ``world.obs["orca_velocity"]`` gets the training observation exactly.
    """
    eta, nu = convert.odom_to_state(odom)
    l_eta, l_nu = convert.odom_to_state(leader_odom)
    return follower_observation_from_state(eta, nu, convert.scan_to_ranges(scan), l_eta, l_nu, expected_xy, spacing,
                                           rudder, v_new_world, emergency_distance, rudder_max=rudder_max)
