"""A model-predictive follower on the senses: the place-keeping law, modified where the model predicts a hit.

Not the paper's; our teacher for the learned followers' warm start and a baseline of its own
(``--policy mpc``, ``follower_node policy:=mpc``). It is simulation-based MPC in the manner of
Johansen, Perez & Cristofaro (2016): a nominal guidance law and a small set of modifications
of it, each simulated over a horizon, the cheapest one applied, again every control period.
Per follower:

1. **Obstacles**: discs fitted to the clusters of the own lidar returns, each moving with the
   velocity of a constant-velocity circle fit to its returns of the last seconds
   (:class:`~usv_formation.policies.scan_tracker.ScanTracker`). The other followers are
   discs of the hull radius at the positions and velocities the formation shares
   (``fellow_eta`` / ``fellow_nu``), and their returns are left out of the tracker; without
   shared states (senses that lack them) they are tracked discs like the rest, a small one
   without a fit taken to move with the formation (the leader's velocity).
   **Give way**: a fellow faster than the own hull by more than ``give_way_mps`` is left out
   of the cost; it, the faster one, keeps clear (it sees the slower one). Without this, a
   follower running back to its place through the parked formation had every parked hull it
   passed evade it, each evasion a 40-50 m loop back, and those loops crossed further places
   (traced on tuning seeds: a cascade that kept the formation from forming for the rest of
   the episode).
2. **Nominal law**: :func:`usv_formation.core.guidance.place_command` toward the expected
   position (eqs. 2-3, from the leader's odometry), the leader carried forward at its current
   velocity over the horizon; the heading through the PD rudder law.
3. **Modifications**: a course offset (``COURSE_OFFSETS_DEG``) and a speed factor
   (``SPEED_FACTORS``), held over the horizon, applied to the law in closed loop and
   simulated through the real 3-DOF vessel model (:class:`~usv_formation.core.vessel.VesselBatch`,
   the own pose, body velocity and actual rudder as start, a coarser physics substep).
4. **Cost**: a penalty growing as a predicted disc comes inside ``safety_m`` and a prohibitive
   one inside the hull radius plus ``hit_margin_m`` (barely discounted over the horizon), the
   size of the modification, and a cost of switching to another modification (so that it
   does not dither between passing left and right; going back to the nominal law is free, or
   a modification would be held for good once taken). A modification moves a hull that the law
   holds still (parked at its place, or stopped behind it) at ``evade_speed`` at least: at
   rest it has no rudder authority, and a crossing obstacle would find it where it waits.

It senses nothing a ``follower_node`` does not: own odometry, rudder and scan, the leader's
odometry, the fellows' shared odometry, and its offset from the scenario.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np

from ..core.guidance import PlaceKeeping, heading_rudder, place_command
from ..core.params import ParameterError
from ..core.scan_orca import place_from_leader
from ..core.senses import FollowerSenses
from ..core.vessel import VesselBatch, body_to_world
from .base import FollowerContext, FollowerPolicy
from .registry import register_follower_policy
from .scan_tracker import ScanTracker

__all__ = ["MPCFollowerPolicy", "COURSE_OFFSETS_DEG", "SPEED_FACTORS"]

COURSE_OFFSETS_DEG = (-90.0, -60.0, -40.0, -20.0, 0.0, 20.0, 40.0, 60.0, 90.0)
SPEED_FACTORS = (0.0, 0.5, 1.0, 1.4)


def _positive(name, value):
    if not (np.isfinite(value) and value > 0):
        raise ParameterError(f"parameter '{name}' must be a positive number, got {value!r}")
    return float(value)


@register_follower_policy("mpc")
class MPCFollowerPolicy(FollowerPolicy):
    """The model-predictive follower (module docstring)."""

    options = {
        "horizon_s": (10.0, float, "s; prediction horizon of every modification"),
        "safety_m": (8.0, float, "m; a predicted disc closer than this costs"),
        "hit_margin_m": (0.75, float, "m added to the hull radius for a predicted hit"),
        "give_way_mps": (1.0, float, "m/s; a fellow this much faster than the own hull is left to keep clear"),
    }
    needs_rudder = True
    needs_fellows = True

    def __init__(self, ctx: FollowerContext, n_envs: int = 1, *, horizon_s: float = 10.0, safety_m: float = 8.0,
                 hit_margin_m: float = 0.75, rollout_dt: float = 0.25, near_weight: float = 100.0,
                 place_keeping: PlaceKeeping | None = None, nominal_only: bool = False, switch_weight: float = 0.3,
                 evade_speed: float = 2.0, give_way_mps: float = 1.0, **_ignored):
        self.ctx = ctx
        self.n_envs = int(n_envs)
        self.dt = float(ctx.time_step)
        self.horizon = max(1, int(round(_positive("horizon_s", horizon_s) / self.dt)))
        self.safety = _positive("safety_m", safety_m)
        if not (np.isfinite(hit_margin_m) and hit_margin_m >= 0):
            raise ParameterError(f"parameter 'hit_margin_m' must be >= 0 m, got {hit_margin_m!r}")
        self.r_hit = float(ctx.fp.vessel_radius) + float(hit_margin_m)
        self.w_near = float(near_weight)
        self.w_switch = float(switch_weight)
        self.evade_speed = float(evade_speed)
        if not (np.isfinite(give_way_mps) and give_way_mps >= 0) and give_way_mps != np.inf:
            raise ParameterError(f"parameter 'give_way_mps' must be >= 0 m/s (inf: never give way), got {give_way_mps!r}")
        self.give_way = float(give_way_mps)
        self.pk = place_keeping or PlaceKeeping()
        self.steering = replace(ctx.steering, heading_gain=self.pk.heading_gain, yaw_rate_gain=self.pk.yaw_rate_gain)
        mods = [(0.0, 1.0)] if nominal_only else list(itertools.product(COURSE_OFFSETS_DEG, SPEED_FACTORS))
        self.mods = np.array([(math.radians(a), f) for a, f in mods])  # (K, 2)
        self.nominal = int(np.flatnonzero((self.mods[:, 0] == 0) & (self.mods[:, 1] == 1.0))[0])
        self.rollout_vp = replace(ctx.vp, physics_dt=float(rollout_dt))
        self.tracker = ScanTracker((self.n_envs, ctx.n_followers), self.dt)
        self.prev = np.full((self.n_envs, ctx.n_followers), self.nominal, dtype=np.int64)
        self._batch: VesselBatch | None = None

    def reset(self, env_mask=None) -> None:
        self.tracker.reset(env_mask)
        if env_mask is None:
            self.prev[:] = self.nominal
        else:
            self.prev[np.asarray(env_mask, dtype=bool)] = self.nominal

    def _command(self, eta, nu, place, chi, lead_v, mods):
        psi_d, v = place_command(eta, nu, place, chi, lead_v, self.steering, self.pk)
        rudder, _ = heading_rudder(eta[..., 2], nu[..., 2], psi_d + mods[..., 0], self.steering)
        # a modification moves a hull the law holds still (parked, waiting): a hull at rest has
        # no rudder authority, and a crossing obstacle would find it where it waits
        nominal = (mods[..., 0] == 0.0) & (mods[..., 1] == 1.0)
        v = np.where(nominal, v, np.maximum(v, self.evade_speed))
        return rudder, np.clip(v * mods[..., 1], 0.0, self.steering.max_speed)

    def nominal_command(self, senses: FollowerSenses) -> tuple[np.ndarray, np.ndarray]:
        """The nominal law alone, no prediction: its command (E, F, 2) [rudder rad, speed m/s] and
        each follower's distance to its expected position (E, F) m. Cheap (no horizon, no
        tracker); what the MPC does wherever nothing is predicted to come close."""
        s = senses
        E, F = s.shape
        c = self.ctx
        chi, expected, lead_v = place_from_leader(s.leader_eta, s.leader_nu, c.offsets_d, c.offsets_theta,
                                                  c.fp.min_course_speed)
        mods = np.broadcast_to(self.mods[self.nominal], (E, F, 2))
        rud, spd = self._command(s.eta, s.nu, expected, np.repeat(chi[:, None], F, axis=1),
                                 np.repeat(lead_v[:, None], F, axis=1), mods)
        rel = expected - s.eta[..., :2]
        return np.stack([rud, spd], axis=-1), np.hypot(rel[..., 0], rel[..., 1])

    def plan(self, senses: FollowerSenses) -> dict:
        """Every modification's cost parts and first command for ``senses`` (tests look inside)."""
        s = senses
        E, F = s.shape
        c = self.ctx
        chi, expected, lead_v = place_from_leader(s.leader_eta, s.leader_nu, c.offsets_d, c.offsets_theta,
                                                  c.fp.min_course_speed)
        fellows = s.fellow_eta is not None and s.fellow_nu is not None
        known = s.fellow_eta[..., :2] if fellows else None
        # with the fellows known, a small cluster is no fellow: it does not move with the formation
        cen, rad, cvel, on = self.tracker.update(s.eta, s.ranges, s.range_max,
                                                 formation_velocity=None if fellows else lead_v, known_xy=known)
        if fellows and s.fellow_eta.shape[2]:
            f_vel = body_to_world(s.fellow_eta[..., 2], s.fellow_nu[..., :2])  # (E, F, G, 2)
            own_speed = np.hypot(s.nu[..., 0], s.nu[..., 1])
            f_speed = np.hypot(f_vel[..., 0], f_vel[..., 1])
            heed = ~(f_speed > own_speed[..., None] + self.give_way)  # the faster fellow keeps clear
            cen = np.concatenate([cen, s.fellow_eta[..., :2]], axis=2)
            rad = np.concatenate([rad, np.full(heed.shape, float(c.fp.vessel_radius))], axis=2)
            cvel = np.concatenate([cvel, f_vel], axis=2)
            on = np.concatenate([on, heed], axis=2)
        N, H, K = E * F, self.horizon, len(self.mods)
        M = N * K
        if self._batch is None or self._batch.n_envs != M:
            self._batch = VesselBatch(self.rollout_vp, M, 1)
        b = self._batch
        b.eta[:, 0] = np.repeat(s.eta.reshape(N, 3), K, axis=0)
        b.nu[:, 0] = np.repeat(s.nu.reshape(N, 3), K, axis=0)
        b.rudder[:, 0] = np.repeat(np.asarray(s.rudder, float).reshape(N), K)
        b.surge_integral[:] = 0.0
        b.thrust[:] = 0.0
        place0 = np.repeat(expected.reshape(N, 2), K, axis=0)
        lv = np.repeat(np.repeat(lead_v, F, axis=0), K, axis=0)
        chi_m = np.repeat(np.repeat(chi, F), K)
        mods = np.tile(self.mods, (N, 1))
        first = None
        pos = np.empty((H, N, K, 2))
        for h in range(H):
            place = place0 + lv * (h * self.dt)
            rud, spd = self._command(b.eta[:, 0], b.nu[:, 0], place, chi_m, lv, mods)
            if first is None:
                first = np.stack([rud, spd], axis=-1).reshape(N, K, 2)
            b.step(rud[:, None], spd[:, None], self.dt)
            pos[h] = b.eta[:, 0, :2].reshape(N, K, 2)
        t = self.dt * np.arange(1, H + 1)
        # predicted discs (H, N, C, 2); clearance of every modification (H, N, K)
        q = cen.reshape(N, -1, 2)[None] + cvel.reshape(N, -1, 2)[None] * t[:, None, None, None]
        onf = on.reshape(N, -1)
        d = np.hypot(pos[:, :, :, None, 0] - q[:, :, None, :, 0], pos[:, :, :, None, 1] - q[:, :, None, :, 1]) \
            - rad.reshape(N, -1)[None, :, None, :]
        d = np.where(onf[None, :, None, :], d, np.inf).min(axis=-1)
        near = np.clip(self.safety - d, 0.0, None) / self.safety
        # barely discounted: a hit late in the horizon is as real as an early one, and the hull
        # needs most of the horizon to turn away
        coll = np.tensordot(0.97 ** np.arange(H), self.w_near * near ** 2 + 1e4 * (d < self.r_hit), axes=(0, 0))
        size = 4.0 * np.abs(self.mods[:, 0]) / math.pi + 2.0 * np.abs(1.0 - self.mods[:, 1])
        # switching to another modification costs, going back to the nominal law does not (a
        # switching cost at least a modification's own would hold that modification for good)
        k_ = np.arange(K)[None, :]
        switch = ((k_ != self.prev.reshape(N, 1)) & (k_ != self.nominal)) * self.w_switch
        cost = coll + size[None, :] + switch
        return {"cost": cost, "collision": coll, "min_distance": d.min(axis=0),
                "first": first, "positions": pos, "expected": expected, "shape": (E, F)}

    def act(self, senses: FollowerSenses) -> np.ndarray:
        p = self.plan(senses)
        E, F = p["shape"]
        best = p["cost"].argmin(axis=-1)
        self.prev = best.reshape(E, F)
        return p["first"][np.arange(E * F), best].reshape(E, F, 2)
