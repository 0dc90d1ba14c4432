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

Two follower feature sets (``FollowerFeatureConfig.features``; a checkpoint's sidecar names
its own), both from senses only:

- ``lidar_orca`` (36): the layout above. It carries the motion of nothing but the leader: the
  shipped 6-follower models collide under way at cruise in 19-24 % of episodes (docs/followers.md).
- ``lidar_orca_motion_fellows`` (70): the 36, then each beam's **range rate** (24) and the two
  nearest **fellows' shared states** (10). The range rate is the beam's range now minus the
  range the previous scan had in the same map direction (its beam nearest to that direction,
  for the yaw turned since), over the time between the scans, / 5: how
  fast the thing on that beam closes in, own motion included, which is what decides a hit. A
  beam gets 0 where it or that previous beam has no return, where the range changed by more
  than ``MOTION_GATE_M`` (another thing came into the
  beam), and in an episode's first scan. Per fellow, nearest first: 1 (present), its position
  relative to the own hull in the body frame / 60 m, its velocity relative to the own in the
  body frame / 5; zeros where the formation has fewer fellows. The fellows' states are what the
  formation shares (DESIGN.md, Senses and policies); a node running such a model subscribes to
  the other followers' odometry (``needs_fellows``). The range rate needs the previous scan:
  :class:`FollowerObservation` keeps it, in the engine's tasks and in the policy alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lidar import MAX_RANGE
from .scan_orca import ScanORCAResult, scan_orca
from .senses import FollowerSenses, LeaderSenses, wrap_yaw
from .vessel import body_to_world

__all__ = ["LEADER_OBS", "FOLLOWER_OBS", "FOLLOWER_FEATURE_SETS", "SPEED_NORM", "RUDDER_NORM", "MOTION_GATE_M",
           "FollowerFeatureConfig", "FollowerObservation", "leader_features", "follower_features",
           "assemble_follower_features", "range_rates", "fellow_features", "follower_feature_size"]

LEADER_OBS = 31
FOLLOWER_OBS = 36  # the size of the default feature set, ``lidar_orca``
N_FELLOWS_SEEN = 2  # fellows in the motion-and-fellows set, nearest first
FOLLOWER_FEATURE_SETS = {"lidar_orca": FOLLOWER_OBS,
                         "lidar_orca_motion_fellows": FOLLOWER_OBS + 24 + 5 * N_FELLOWS_SEEN}
# m per scan: a beam's range that changed more than this between two scans (0.5 s apart: a
# closing speed of 10 m/s, two vessels at full speed head-on) met another thing, not the same one moved
MOTION_GATE_M = 5.0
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
    features: str = "lidar_orca"  # one of FOLLOWER_FEATURE_SETS

    def __post_init__(self):
        follower_feature_size(self.features)

    @property
    def size(self) -> int:
        return FOLLOWER_FEATURE_SETS[self.features]

    @property
    def needs_fellows(self) -> bool:
        return self.features == "lidar_orca_motion_fellows"

    @classmethod
    def from_world(cls, world, emergency_distance: float, point_radius: float = 0.5,
                   features: str = "lidar_orca") -> "FollowerFeatureConfig":
        sc = world.scenario
        return cls(np.asarray(sc.offsets_d, dtype=float), np.asarray(sc.offsets_theta, dtype=float), float(sc.spacing),
                   float(emergency_distance), world.fp, float(world.max_speed), float(world.dt), point_radius,
                   float(world.vp.rudder_max), features)


def follower_feature_size(features: str) -> int:
    """The number of features of a follower feature set; :class:`ValueError` naming the allowed ones."""
    if features not in FOLLOWER_FEATURE_SETS:
        raise ValueError(f"parameter 'features' must be one of {list(FOLLOWER_FEATURE_SETS)}, got {features!r}")
    return FOLLOWER_FEATURE_SETS[features]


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


def range_rates(ranges, psi, prev_ranges, prev_psi, dt, range_max: float, gate_m: float = MOTION_GATE_M) -> np.ndarray:
    """Per beam, d(range)/dt in m/s between a previous scan and this one (module docstring):
    ``ranges`` (..., B) at yaw ``psi`` (...), ``prev_ranges`` at ``prev_psi``, ``dt`` (...) s
    apart (not finite or not positive: no previous scan, all 0). Beams are evenly spaced,
    counter-clockwise from the bow."""
    r = np.asarray(ranges, dtype=float)
    dt = np.asarray(dt, dtype=float)
    have = np.isfinite(dt) & (dt > 0)  # (...): a previous scan to compare with
    rp = np.where(have[..., None], np.asarray(prev_ranges, dtype=float), r)
    psi = np.asarray(psi, dtype=float)
    B = r.shape[-1]
    step = 2 * math.pi / B
    # beam k now points where the previous scan's beam k + (psi - prev_psi) / step pointed; the
    # nearest of those beams, not an interpolation: most things are lit by one beam, and its
    # unlit neighbour would void every rate while the hull turns
    shift = np.rint(wrap_yaw(psi - np.where(have, np.asarray(prev_psi, dtype=float), psi)) / step).astype(np.int64)
    idx = (np.arange(B) + shift[..., None]) % B
    before = np.take_along_axis(rp, idx, axis=-1)
    hit = range_max - 1e-3
    ok = have[..., None] & (r < hit) & (before < hit) & (np.abs(r - before) <= gate_m)
    return np.where(ok, (r - before) / np.where(have, dt, 1.0)[..., None], 0.0)


def fellow_features(s: FollowerSenses, n_seen: int = N_FELLOWS_SEEN) -> np.ndarray:
    """(E, F, 5 * n_seen): per fellow, nearest first, [1, relative position in the own body frame
    / 60 m (2), relative velocity in the own body frame / 5 (2)]; zeros for missing fellows.
    :class:`ValueError` if the senses carry no fellows' states."""
    if s.fellow_eta is None or s.fellow_nu is None:
        raise ValueError("these follower features need the other followers' shared states (FollowerSenses.fellow_eta "
                         "and fellow_nu; a node subscribes to follower_<j>/odom)")
    E, F = s.shape
    out = np.zeros((E, F, n_seen, 5))
    G = s.fellow_eta.shape[2]
    if G:
        psi = s.eta[..., 2]
        rel = s.fellow_eta[..., :2] - s.eta[..., None, :2]  # (E, F, G, 2)
        own_v = body_to_world(psi, s.nu[..., :2])
        f_v = body_to_world(s.fellow_eta[..., 2], s.fellow_nu[..., :2])
        rel_v = f_v - own_v[..., None, :]
        order = np.argsort(np.hypot(rel[..., 0], rel[..., 1]), axis=-1, kind="stable")[..., :n_seen]
        k = order.shape[-1]
        rel = np.take_along_axis(rel, order[..., None], axis=2)
        rel_v = np.take_along_axis(rel_v, order[..., None], axis=2)
        out[..., :k, 0] = 1.0
        out[..., :k, 1:3] = _body(rel, psi[..., None]) / MAX_RANGE
        out[..., :k, 3:5] = _body(rel_v, psi[..., None]) / SPEED_NORM
    return out.reshape(E, F, 5 * n_seen)


class FollowerObservation:
    """The followers' features for a stream of senses, for the engine's tasks and the policies
    alike: :func:`follower_features`, and for ``lidar_orca_motion_fellows`` the range rates
    against the previous scan, which this keeps per follower, and the fellows' states.

    Looking at the same scan again (an equal stamp, e.g. a task's ``observe`` and ``state`` in
    one step) gives the same features: the rate is then taken against the scan before.
    :meth:`reset` forgets the scans of the environments that start a new episode."""

    def __init__(self, cfg: FollowerFeatureConfig):
        self.cfg = cfg
        self._last: dict | None = None  # the latest scan per follower: stamp, yaw, ranges
        self._before: dict | None = None  # the one before it

    @property
    def size(self) -> int:
        return self.cfg.size

    def reset(self, env_mask=None) -> None:
        for buf in (self._last, self._before):
            if buf is not None:
                buf["t"][slice(None) if env_mask is None else np.asarray(env_mask, dtype=bool)] = np.nan

    def _previous(self, s: FollowerSenses):
        E, F = s.shape
        t = np.broadcast_to(np.asarray(s.t, dtype=float).reshape(E, 1), (E, F))
        now = {"t": t.copy(), "psi": np.asarray(s.eta[..., 2], dtype=float).copy(),
               "r": np.asarray(s.ranges, dtype=float).copy()}
        if self._last is None or self._last["r"].shape != now["r"].shape:
            self._last = {k: np.full_like(v, np.nan) for k, v in now.items()}
            self._before = {k: np.full_like(v, np.nan) for k, v in now.items()}
        again = self._last["t"] == now["t"]  # (E, F): this scan was seen already
        prev = {k: np.where(again[..., None] if v.ndim == 3 else again, self._before[k], v)
                for k, v in self._last.items()}
        new = ~again
        for k in now:
            self._before[k][new] = self._last[k][new]
            self._last[k][new] = now[k][new]
        return prev

    def __call__(self, s: FollowerSenses) -> tuple[np.ndarray, ScanORCAResult]:
        x, orca = follower_features(s, self.cfg)
        if self.cfg.features == "lidar_orca":
            return x, orca
        prev = self._previous(s)
        rate = range_rates(s.ranges, s.eta[..., 2], prev["r"], prev["psi"], np.asarray(s.t, float)[:, None] - prev["t"],
                           s.range_max)
        x = np.concatenate([x, rate / SPEED_NORM, fellow_features(s)], axis=-1).astype(np.float32)
        return x, orca
