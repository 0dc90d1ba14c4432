"""The batched world: vessels, obstacles, target ships, sensing, formation and ORCA.

One :class:`World` simulates ``n_envs`` independent copies of a scenario. Vessel 0 of each
environment is the virtual leader, vessels 1..F the followers; arrays are shaped
``(n_envs, n_vessels, ...)``. The same object serves one ROS simulation (``n_envs = 1``)
and thousands of training environments.

The virtual leader is not a hull: followers' lidars do not see it and it cannot collide
with them (it is the formation's reference point, paper Section 3.1). It does see and hit
obstacles, coastlines and target ships. Followers see each other's hulls.

Per control step :meth:`World.step` applies the commands for ``control_period`` seconds of
vessel dynamics, moves obstacles and ships, then :meth:`World.sense` computes the lidar
scans, clearances and collisions, expected positions and errors (eqs. 2-5) and the ORCA
velocity v_new of each follower (eqs. 19-20), all cached in :attr:`World.obs`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import formation as fm
from .disturbance import DisturbanceParams, WindWaveDisturbance
from .geometry import clearance, polygon_to_segments
from .lidar import MAX_RANGE, N_BEAMS, scan
from .orca import build_obstacles, orca_velocities
from .params import get_float, get_section, load_ros_params, params_dir
from .scenario import Scenario, sample_random_episodes
from .vessel import VesselBatch, VesselParams, body_to_world


@dataclass(frozen=True)
class FormationParams:
    """World-wide settings from ``params/formation.yaml``."""

    vessel_radius: float = 2.425
    time_horizon: float = 5.0
    time_horizon_obst: float = 4.0
    neighbor_dist: float = 60.0
    radius_margin: float = 3.0
    ship_disc_spacing: float = 1.0
    pref_gain: float = 0.25
    min_course_speed: float = 0.2
    heading_gain: float = 1.5
    yaw_rate_gain: float = 1.0

    @classmethod
    def from_file(cls, path=None) -> "FormationParams":
        p = load_ros_params(path or params_dir() / "formation.yaml")
        col, orca, gd = (get_section(p, s) for s in ("collision", "orca", "guidance"))
        pos = dict(low=0.0, low_inclusive=False)
        return cls(
            vessel_radius=get_float(col, "vessel_radius", where="collision.", **pos),
            time_horizon=get_float(orca, "time_horizon", where="orca.", **pos),
            time_horizon_obst=get_float(orca, "time_horizon_obst", where="orca.", **pos),
            neighbor_dist=get_float(orca, "neighbor_dist", where="orca.", **pos),
            radius_margin=get_float(orca, "radius_margin", where="orca.", low=0.0),
            ship_disc_spacing=get_float(orca, "ship_disc_spacing", where="orca.", **pos),
            pref_gain=get_float(gd, "pref_gain", where="guidance.", **pos),
            min_course_speed=get_float(gd, "min_course_speed", where="guidance.", low=0.0),
            heading_gain=get_float(gd, "heading_gain", where="guidance.", **pos),
            yaw_rate_gain=get_float(gd, "yaw_rate_gain", where="guidance.", low=0.0),
        )


def _ship_discs(length: float, beam: float, spacing: float) -> tuple[np.ndarray, float]:
    """Cover a hull (length x beam) with discs along its axis: offsets (n,) and the disc radius."""
    n = max(1, int(math.ceil(length / (beam * spacing))))
    half_seg = length / (2 * n)
    offsets = (np.arange(n) + 0.5) * (length / n) - length / 2
    return offsets, math.hypot(half_seg, beam / 2)


class World:
    """Batched simulation of one scenario over ``n_envs`` environments."""

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int = 1,
        *,
        with_followers: bool = True,
        vessel_params: VesselParams | None = None,
        formation_params: FormationParams | None = None,
        disturbance: str | None = None,
        seed: int = 0,
        with_orca: bool = True,
    ):
        if not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
        self.scenario = scenario
        self.n_envs = E = int(n_envs)
        self.n_followers = F = scenario.n_followers if with_followers else 0
        self.n_vessels = V = 1 + F
        # obs pref_velocity / orca_velocity / orca_feasible: eqs. 19-20 from true states, for the
        # follower rewards only (tasks.FormationTask); a world that computes no rewards (the ROS
        # sim) leaves them out, they were a third of its sensing
        self.with_orca = bool(with_orca)
        self.vp = vessel_params or VesselParams.from_file()
        self.fp = formation_params or FormationParams.from_file()
        self.dt = scenario.control_period
        self.vessels = VesselBatch(self.vp, E, V, parallel=E * V >= 256)  # threads pay off only for big batches
        self.max_speed = float(self.vp.action_speed_max)
        dist_name = disturbance or scenario.disturbance
        self.disturbance = WindWaveDisturbance(DisturbanceParams.from_file(set_name=dist_name), E, V, seed=seed,
                                               vessel=self.vp)

        # static geometry, shared by every environment
        segs = [polygon_to_segments(p, closed=True) for p in scenario.polygons]
        segs += [polygon_to_segments(c, closed=False) for c in scenario.coastlines]
        self.segments = (np.concatenate(segs)[None] if segs else np.zeros((1, 1, 4)))
        orca_polys = list(scenario.polygons) + [c for c in scenario.coastlines]
        self.orca_obstacles = build_obstacles(orca_polys) if orca_polys else None

        # circles: static first, then scripted moving ones, then random dynamic ones
        self.n_circles = C = max(1, scenario.max_circles)
        self.circles = np.zeros((E, C, 3))
        self.circle_vel = np.zeros((E, C, 2))

        # target ships (boxes) followed by follower hulls (boxes)
        self.n_ships = T = len(scenario.target_ships)
        self.boxes = np.zeros((E, T + F, 5))
        self.boxes[:, T:, 3] = self.vp.length / 2
        self.boxes[:, T:, 4] = self.vp.beam / 2
        self.ship_vel = np.zeros((E, T, 2))
        self.follower_self_box = (T + np.arange(F)).astype(np.int64)
        self._ship_disc = [_ship_discs(s.length, s.beam, self.fp.ship_disc_spacing) for s in scenario.target_ships]

        self.t = np.zeros(E)
        self.start = np.tile(scenario.leader_start, (E, 1))
        self.goal = np.tile(scenario.leader_goal, (E, 1))
        self.active = np.ones((E, V), dtype=bool)
        self.obs: dict[str, np.ndarray] = {}
        self._seed = seed
        self.episode = np.zeros(E, dtype=np.int64)
        # per environment: this episode is a gathering (core.scenario.RandomArena.gather_fraction)
        self.gather = np.zeros(E, dtype=bool)
        self._resets = 0
        self.reset()

    # ------------------------------------------------------------------ reset
    def reset(self, env_mask: np.ndarray | None = None, seeds: np.ndarray | None = None) -> None:
        """Start a new episode in the environments of ``env_mask`` (all by default).

        The episode's randomness comes from ``seeds[e]`` (indexed by environment) if given,
        else from one generator seeded by the world seed and a reset counter, so a run is
        reproducible from its seed and its sequence of calls.
        """
        E, F, sc = self.n_envs, self.n_followers, self.scenario
        mask = np.ones(E, dtype=bool) if env_mask is None else np.asarray(env_mask, dtype=bool)
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        eta = self.vessels.eta.copy()
        n_static, n_moving = len(sc.circles), len(sc.moving_circles)
        n = idx.size
        if seeds is not None:  # one generator per environment: reproducible episode by episode
            rngs = [np.random.default_rng([int(seeds[e])]) for e in idx]
        else:  # one generator for the batch, from the world seed and a reset counter
            rngs = [np.random.default_rng([self._seed, self._resets])]
            self._resets += 1
        self.episode[idx] += 1
        self.circles[idx] = 0.0
        self.circle_vel[idx] = 0.0
        if n_static:
            self.circles[idx, :n_static] = sc.circles
        if n_moving:
            self.circles[idx, n_static:n_static + n_moving] = sc.moving_circles[:, :3]
            self.circle_vel[idx, n_static:n_static + n_moving] = sc.moving_circles[:, 3:]
        start = np.broadcast_to(sc.leader_start, (n, 3)).copy()
        goal = np.broadcast_to(sc.leader_goal, (n, 2)).copy()
        gather = np.zeros(n, dtype=bool)
        if sc.random is not None:
            if len(rngs) == 1:
                draw = sample_random_episodes(sc.random, rngs[0], n)
            else:
                parts = [sample_random_episodes(sc.random, r, 1) for r in rngs]
                draw = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            start, goal, gather = draw["start"], draw["goal"], draw["gather"]
            k0 = n_static + n_moving
            mc = draw["moving_circles"]
            self.circles[idx, k0:k0 + mc.shape[1]] = mc[..., :3]
            self.circle_vel[idx, k0:k0 + mc.shape[1]] = mc[..., 3:]
        self.start[idx], self.goal[idx] = start, goal
        self.gather[idx] = gather
        eta[idx, 0] = start
        if F:
            if sc.followers_start is not None:
                eta[idx, 1:] = sc.followers_start
            else:  # at the expected positions of a leader at rest, with a little scatter
                if len(rngs) == 1:
                    jitter = rngs[0].uniform(-3.0, 3.0, size=(n, F, 3))
                else:
                    jitter = np.stack([r.uniform(-3.0, 3.0, size=(F, 3)) for r in rngs])
                exp = fm.expected_positions(start[:, :2], start[:, 2], sc.offsets_d, sc.offsets_theta)
                eta[idx, 1:, :2] = exp + jitter[..., :2]
                eta[idx, 1:, 2] = start[:, None, 2] + 0.1 * jitter[..., 2]
                if sc.random is not None and sc.random.gather_fraction > 0:
                    eta[idx[gather], 1:] = self._gathering_starts(start[gather], exp[gather], rngs, gather)
        self.t[idx] = 0.0
        self.active[idx] = True
        self.vessels.reset(eta, env_mask=mask)
        self._move_ships()
        self.sense(None if idx.size == E or not self.obs else idx)

    def _gathering_starts(self, start: np.ndarray, places: np.ndarray, rngs: list, gather: np.ndarray) -> np.ndarray:
        """(g, F, 3) follower poses of gathering episodes (leader poses ``start``, the followers'
        places ``places`` (g, F, 2)): each 40-90 m from the leader, within 20 deg of its place's
        bearing, heading back toward the leader within 45 deg (Fig. 10's starts are like this)."""
        F = self.n_followers
        if len(rngs) == 1:
            u = rngs[0].random((len(start), F, 3))
        else:
            u = np.stack([rngs[k].random((F, 3)) for k in np.flatnonzero(gather)]) if gather.any() \
                else np.zeros((0, F, 3))
        # the place's bearing from the leader, in the map frame
        place = places - start[:, None, :2]
        bearing = np.arctan2(place[..., 1], place[..., 0]) + np.radians(20.0) * (2 * u[..., 0] - 1)
        dist = 40.0 + 50.0 * u[..., 1]
        out = np.empty((len(start), F, 3))
        out[..., 0] = start[:, None, 0] + dist * np.cos(bearing)
        out[..., 1] = start[:, None, 1] + dist * np.sin(bearing)
        out[..., 2] = bearing + math.pi + np.radians(45.0) * (2 * u[..., 2] - 1)
        return out

    # ------------------------------------------------------------------ dynamics
    def step(self, rudder_cmd: np.ndarray, speed_cmd: np.ndarray) -> None:
        """Advance every environment by one control period under the commands (E, V)."""
        # one sea per environment on the vessels' common clock (a stationary sea has no epoch)
        tau_w = None if self.disturbance.params.is_calm else self.disturbance
        self.vessels.step(rudder_cmd, speed_cmd, self.dt, tau_w=tau_w, active=self.active)
        self.circles[..., :2] += self.circle_vel * self.dt
        self.t += self.dt
        self._move_ships()
        self.sense()

    def _move_ships(self) -> None:
        for k, ship in enumerate(self.scenario.target_ships):
            xy, heading, vel = ship.state(self.t)
            self.boxes[:, k, 0:2] = xy
            self.boxes[:, k, 2] = heading
            self.boxes[:, k, 3] = ship.length / 2
            self.boxes[:, k, 4] = ship.beam / 2
            self.ship_vel[:, k] = vel

    # ------------------------------------------------------------------ sensing
    def sense(self, env_idx: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Lidar, clearance, collisions, formation and ORCA for the current state.

        With ``env_idx`` only those environments are recomputed (after a partial reset), so
        that restarting a few environments does not cost a full sensing pass.
        """
        T = self.n_ships
        if self.n_followers:  # the follower hull boxes follow the vessels
            self.boxes[:, T:, 0:3] = self.vessels.eta[:, 1:]
        if env_idx is None:
            self.obs.update(self._sense(slice(None)))
        else:
            idx = np.asarray(env_idx)
            for k, v in self._sense(idx).items():
                self.obs[k][idx] = v
        return self.obs

    def _sense(self, sel) -> dict[str, np.ndarray]:
        F, T = self.n_followers, self.n_ships
        eta, nu = self.vessels.eta[sel], self.vessels.nu[sel]
        circles, segments, boxes = self.circles[sel], self.segments, self.boxes[sel]
        E = eta.shape[0]
        ships = boxes[:, :T] if T else np.zeros((E, 1, 5))
        obs: dict[str, np.ndarray] = {}
        obs["leader_scan"] = scan(eta[:, :1], circles, segments, ships, np.array([-1]))[:, 0]
        lead_clear = clearance(eta[:, :1, :2], circles, segments, ships, np.array([-1]))[:, 0]
        vel_world = body_to_world(eta[..., 2], nu[..., :2])
        obs["velocity"] = vel_world
        obs["speed"] = np.hypot(nu[..., 0], nu[..., 1])
        obs["leader_clearance"] = lead_clear
        obs["leader_goal_distance"] = np.hypot(*(self.goal[sel] - eta[:, 0, :2]).T)
        chi = fm.path_direction(eta[:, 0], nu[:, 0], self.fp.min_course_speed)
        obs["chi"] = chi
        collided = np.zeros((E, self.n_vessels), dtype=bool)
        collided[:, 0] = lead_clear < self.fp.vessel_radius
        if F:
            obs["follower_scan"] = scan(eta[:, 1:], circles, segments, boxes, self.follower_self_box)
            fclear = clearance(eta[:, 1:, :2], circles, segments, boxes, self.follower_self_box)
            obs["follower_clearance"] = fclear
            # to obstacles, ships and coastlines only (not the other USVs), capped at the lidar
            # range: the d_m of the follower rewards (see tasks.FormationTask)
            obs["follower_obstacle_clearance"] = np.minimum(
                clearance(eta[:, 1:, :2], circles, segments, ships, np.full(F, -1, dtype=np.int64)), MAX_RANGE)
            collided[:, 1:] = fclear < self.fp.vessel_radius
            exp = fm.expected_positions(eta[:, 0, :2], chi, self.scenario.offsets_d, self.scenario.offsets_theta)
            obs["expected"] = exp
            obs["follower_error"] = fm.follower_errors(exp, eta[:, 1:, :2])
            obs["formation_error"] = fm.formation_error(obs["follower_error"])
            if self.with_orca:
                pref, v_new, feasible = self._orca(sel, exp, vel_world)
                obs["pref_velocity"], obs["orca_velocity"], obs["orca_feasible"] = pref, v_new, feasible
        obs["collided"] = collided
        return obs

    def _orca(self, sel, expected: np.ndarray, vel_world: np.ndarray):
        """Eqs. 19-20 for every follower: v_new = argmin over ORCA_F^tau of |v - v_pref|."""
        F, T, C = self.n_followers, self.n_ships, self.n_circles
        fp = self.fp
        eta = self.vessels.eta[sel]
        circles, circle_vel, boxes, ship_vel = self.circles[sel], self.circle_vel[sel], self.boxes[sel], self.ship_vel[sel]
        E = eta.shape[0]
        pos = eta[:, 1:, :2]
        pref = vel_world[:, :1] + fp.pref_gain * (expected - pos)
        sp = np.hypot(pref[..., 0], pref[..., 1])
        pref = pref * np.minimum(1.0, self.max_speed / np.maximum(sp, 1e-12))[..., None]
        r_self = fp.vessel_radius + fp.radius_margin
        # neighbour discs: followers (reciprocal), circles and ship discs (non-reactive)
        disc_pos = [pos, circles[..., :2]]
        disc_vel = [vel_world[:, 1:], circle_vel]
        disc_rad = [np.full((E, F), r_self), circles[..., 2]]
        disc_resp = [np.full((E, F), 0.5), np.ones((E, C))]
        disc_on = [np.ones((E, F), dtype=bool), circles[..., 2] > 0]
        for k, (offs, rad) in enumerate(self._ship_disc):
            hd = boxes[:, k, 2]
            ax = np.stack([np.cos(hd), np.sin(hd)], axis=-1)
            disc_pos.append(boxes[:, k, None, :2] + offs[None, :, None] * ax[:, None, :])
            n = len(offs)
            disc_vel.append(np.broadcast_to(ship_vel[:, k, None, :], (E, n, 2)))
            disc_rad.append(np.full((E, n), rad))
            disc_resp.append(np.ones((E, n)))
            disc_on.append(np.ones((E, n), dtype=bool))
        dpos = np.concatenate(disc_pos, axis=1)
        K = dpos.shape[1]
        nb_pos = np.broadcast_to(dpos[:, None], (E, F, K, 2)).reshape(E * F, K, 2)
        nb_vel = np.broadcast_to(np.concatenate(disc_vel, axis=1)[:, None], (E, F, K, 2)).reshape(E * F, K, 2)
        nb_rad = np.broadcast_to(np.concatenate(disc_rad, axis=1)[:, None], (E, F, K)).reshape(E * F, K)
        nb_resp = np.broadcast_to(np.concatenate(disc_resp, axis=1)[:, None], (E, F, K)).reshape(E * F, K)
        on = np.broadcast_to(np.concatenate(disc_on, axis=1)[:, None], (E, F, K)).copy()
        on[:, np.arange(F), np.arange(F)] = False  # not one's own neighbour
        v_new, feasible = orca_velocities(
            pos.reshape(E * F, 2), vel_world[:, 1:].reshape(E * F, 2), pref.reshape(E * F, 2),
            np.full(E * F, r_self), np.full(E * F, self.max_speed),
            nb_pos, nb_vel, nb_rad, nb_resp, on.reshape(E * F, K),
            self.orca_obstacles, fp.time_horizon, fp.time_horizon_obst, self.dt,
            neighbor_dist=fp.neighbor_dist, max_neighbors=K,
        )
        return pref, v_new.reshape(E, F, 2), feasible.reshape(E, F)

    # ------------------------------------------------------------------ views
    def snapshot(self, env: int = 0) -> dict[str, Any]:
        """Copies of one environment's state, for logging and plots."""
        out = {
            "t": float(self.t[env]),
            "eta": self.vessels.eta[env].copy(),
            "nu": self.vessels.nu[env].copy(),
            "rudder": self.vessels.rudder[env].copy(),
            "circles": self.circles[env].copy(),
            "ships": self.boxes[env, : self.n_ships].copy(),
            "collided": self.obs["collided"][env].copy(),
            "goal": self.goal[env].copy(),
        }
        if self.n_followers:
            out["expected"] = self.obs["expected"][env].copy()
            out["follower_error"] = self.obs["follower_error"][env].copy()
        return out


__all__ = ["World", "FormationParams", "N_BEAMS", "MAX_RANGE"]
