"""The learned policies' observation vectors, built from senses only (:mod:`usv_formation.core.senses`).

One function per role, batched; the engine's tasks (and so training, the gymnasium and
PettingZoo environments) and the policy nodes call the same functions on the same senses.

Leader (31, float32): ranges / 60 (24), goal distance / ``goal_scale``, sin and cos of the
goal's bearing in the body frame, u / 5, v / 5, r (rad/s), actual rudder / 25 deg. The paper
uses the absolute coordinates [x, y, x_d, y_d]; relative body-frame goal features generalise
across arenas, which is why they replace them here.

Follower (36, float32): ranges / 60 (24); expected position (eqs. 2-3, from the leader's
odometry) in the body frame / spacing (2); own error e_fi / spacing; u / 5, v / 5, r, actual
rudder / 25 deg (4); the leader's velocity in the body frame / 5 (2); ORCA's v_new from the
own lidar (:func:`usv_formation.core.scan_orca.scan_orca`, tie-break off) in the body frame / 5
(2); 1 if the nearest lidar return is inside the emergency distance S_2, else 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lidar import MAX_RANGE
from .scan_orca import ScanORCAResult, scan_orca
from .senses import FollowerSenses, LeaderSenses, wrap_yaw

__all__ = ["LEADER_OBS", "FOLLOWER_OBS", "SPEED_NORM", "RUDDER_NORM", "FollowerFeatureConfig", "leader_features",
           "follower_features",
           "assemble_follower_features"]

LEADER_OBS = 31
FOLLOWER_OBS = 36
SPEED_NORM = 5.0  # m/s
RUDDER_NORM = math.radians(25.0)  # rad: the rudder's mechanical limit in the shipped params/vessel.yaml


def _body(vec: np.ndarray, psi: np.ndarray) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]], axis=-1)


def _own_state(nu: np.ndarray, rudder: np.ndarray, rudder_norm: float) -> np.ndarray:
    return np.stack([nu[..., 0] / SPEED_NORM, nu[..., 1] / SPEED_NORM, nu[..., 2], rudder / rudder_norm], axis=-1)


def leader_features(s: LeaderSenses, goal_scale: float = 250.0, rudder_norm: float = RUDDER_NORM) -> np.ndarray:
    """(E, 31) float32 (module docstring)."""
    d = s.goal - s.eta[:, :2]
    bearing = wrap_yaw(np.arctan2(d[:, 1], d[:, 0]) - s.eta[:, 2])
    dist = np.hypot(d[:, 0], d[:, 1])
    feats = [s.ranges / MAX_RANGE, (dist / goal_scale)[:, None], np.sin(bearing)[:, None], np.cos(bearing)[:, None],
             _own_state(s.nu, s.rudder, rudder_norm)]
    return np.concatenate(feats, axis=-1).astype(np.float32)


@dataclass(frozen=True)
class FollowerFeatureConfig:
    """What a follower's observation needs besides its senses: its place (offsets, configuration),
    the normalisers and the ORCA settings (``fp``: a ``World``'s ``FormationParams``)."""

    offsets_d: np.ndarray  # (F,) m
    offsets_theta: np.ndarray  # (F,) rad
    spacing: float  # m
    emergency_distance: float  # m, S_2
    fp: object
    max_speed: float  # m/s
    time_step: float  # s, the control period
    point_radius: float = 0.5  # m, disc around each lidar return
    rudder_norm: float = RUDDER_NORM

    @classmethod
    def from_world(cls, world, emergency_distance: float, point_radius: float = 0.5) -> "FollowerFeatureConfig":
        sc = world.scenario
        return cls(np.asarray(sc.offsets_d, dtype=float), np.asarray(sc.offsets_theta, dtype=float), float(sc.spacing),
                   float(emergency_distance), world.fp, float(world.max_speed), float(world.dt), point_radius,
                   float(world.vp.rudder_max))


def follower_features(s: FollowerSenses, cfg: FollowerFeatureConfig) -> tuple[np.ndarray, ScanORCAResult]:
    """(E, F, 36) float32 (module docstring) and the ORCA result they were built from."""
    orca = scan_orca(s, cfg.offsets_d, cfg.offsets_theta, cfg.fp, cfg.max_speed, cfg.time_step, cfg.point_radius)
    return assemble_follower_features(s, orca.expected, orca.leader_velocity, orca.v_new, cfg.spacing,
                                      cfg.emergency_distance, cfg.rudder_norm), orca


def assemble_follower_features(s: FollowerSenses, expected, leader_velocity, v_new, spacing: float,
                               emergency_distance: float, rudder_norm: float = RUDDER_NORM) -> np.ndarray:
    """The 36 features from the senses and what :func:`follower_features` derives from them: the
    expected positions (E, F, 2), the leader's map-frame velocity (E, 2) and ORCA's v_new (E, F, 2)."""
    psi = s.eta[..., 2]
    diff = np.asarray(expected, dtype=float) - s.eta[..., :2]
    err = np.hypot(diff[..., 0], diff[..., 1])
    lead_v = _body(np.broadcast_to(np.asarray(leader_velocity, dtype=float)[:, None, :], diff.shape), psi) / SPEED_NORM
    emergency = (s.ranges.min(axis=-1) < emergency_distance).astype(float)
    feats = [s.ranges / MAX_RANGE, _body(diff, psi) / spacing, (err / spacing)[..., None],
             _own_state(s.nu, s.rudder, rudder_norm), lead_v, _body(np.asarray(v_new, dtype=float), psi) / SPEED_NORM,
             emergency[..., None]]
    return np.concatenate(feats, axis=-1).astype(np.float32)
