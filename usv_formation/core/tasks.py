"""Batched tasks over the world: the leader task (G-PPO's) and the formation task (MHA-MAPPO's).

Both follow the gymnasium step convention per environment: ``(obs, reward, terminated,
truncated, info)``, with arrays over environments. Actions are physical: rudder angle in
radians within +-20 deg and commanded speed in m/s within [0, 5]; a NaN, infinite or
out-of-range action raises ``ValueError`` naming the action, the environment and the
allowed range (an RL layer must squash or clip before calling, and say so).

Episodes, as documented in ``docs/environments.md``:

- Leader task: success when the leader comes within ``goal_radius`` of the goal;
  terminated on success or collision; truncated at the scenario's ``duration``.
- Formation task: rewards (eqs. 18-23) take d_m as the distance to the nearest obstacle,
  ship or coastline (``World`` obs ``follower_obstacle_clearance``), not to the other USVs.
- Formation task: the leader is driven by ``leader_controller`` (LOS by default, the
  trained G-PPO later). Success when the leader has reached its goal and every follower is
  within ``max_error`` (d_e^2, Table 1) of its expected position (with ``success_hold_s``, a
  training option: for that long without a break); failure on any collision (leader or
  follower); truncated at ``duration``.

With ``auto_reset`` the environments that finished are reset in the same call; their last
observation is in ``info["final_observation"]`` and ``info["done_mask"]`` marks them.

Observations are built from the vessels' senses only (:mod:`usv_formation.core.senses`,
what the nodes receive over ROS) by :mod:`usv_formation.core.observations`, the functions the
policy nodes call too: leader 31 features, follower 36 (layouts there). The follower's ORCA
feature comes from its own lidar returns, not from the true obstacle states; those (the
world's ``orca_velocity``, clearances) go only into the rewards.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import formation as fm
from .guidance import LOSLeader, wrap_angle
from .observations import FOLLOWER_OBS, LEADER_OBS, FollowerFeatureConfig, FollowerObservation, leader_features
from .params import check_finite_array
from .critic_state import circle_features
from .rewards import (FollowerRewardParams, LeaderRewardParams, collision_course_penalty, fellow_proximity_penalty,
                      follower_reward, leader_reward, load_reward_params)
from .scenario import Scenario, load_scenario
from .senses import follower_senses, leader_senses
from .world import World


def check_actions(name: str, actions: np.ndarray, shape: tuple, rudder_limit: float, speed_limit: float) -> np.ndarray:
    a = np.asarray(actions, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape} ([rudder rad, speed m/s] per agent), got {a.shape}")
    check_finite_array(name, a)
    tol = 1e-9
    bad_r = np.abs(a[..., 0]) > rudder_limit + tol
    bad_s = (a[..., 1] < -tol) | (a[..., 1] > speed_limit + tol)
    if bad_r.any():
        i = tuple(int(k) for k in np.argwhere(bad_r)[0])
        raise ValueError(f"{name} rudder at {i} = {a[i + (0,)]!r} rad is outside the allowed range "
                         f"[-{rudder_limit:.6f}, {rudder_limit:.6f}] rad (+-{math.degrees(rudder_limit):.0f} deg)")
    if bad_s.any():
        i = tuple(int(k) for k in np.argwhere(bad_s)[0])
        raise ValueError(f"{name} speed at {i} = {a[i + (1,)]!r} m/s is outside the allowed range [0, {speed_limit}] m/s")
    return a


def leader_observation(w: World, goal_scale: float = 250.0, goal_xy: np.ndarray | None = None) -> np.ndarray:
    """The leader's 31 features from its senses for every environment of ``w``; the same in the
    leader task and when a trained leader drives the formation task. ``goal_xy`` (E, 2) replaces
    the world's goal, e.g. by a route's pure-pursuit point."""
    return leader_features(leader_senses(w, goal_xy), goal_scale, w.vp.rudder_max)


class _Task:
    world: World

    def _scenario(self, scenario, overrides) -> Scenario:
        return scenario if isinstance(scenario, Scenario) else load_scenario(scenario, overrides)

    @property
    def n_envs(self) -> int:
        return self.world.n_envs

    @property
    def rudder_limit(self) -> float:
        return self.world.vp.action_rudder_max

    @property
    def speed_limit(self) -> float:
        return self.world.max_speed


class LeaderTask(_Task):
    """The virtual leader alone among obstacles, heading for its goal."""

    def __init__(self, scenario: str | Scenario = "random_arena", n_envs: int = 1, *, seed: int = 0,
                 overrides=None, reward_params: LeaderRewardParams | None = None, auto_reset: bool = True,
                 goal_scale: float = 250.0, disturbance: str | None = None):
        sc = self._scenario(scenario, overrides)
        self.world = World(sc, n_envs, with_followers=False, seed=seed, disturbance=disturbance)
        self.rp = reward_params or load_reward_params()[0]
        self.auto_reset = auto_reset
        self.goal_scale = goal_scale
        self.returns = np.zeros(n_envs)
        self.lengths = np.zeros(n_envs, dtype=np.int64)

    def observe(self) -> np.ndarray:
        return leader_observation(self.world, self.goal_scale)

    def reset(self, seeds=None, env_mask=None) -> np.ndarray:
        self.world.reset(env_mask=env_mask, seeds=seeds)
        m = slice(None) if env_mask is None else env_mask
        self.returns[m] = 0.0
        self.lengths[m] = 0
        return self.observe()

    def step(self, actions):
        w = self.world
        a = check_actions("leader action", actions, (w.n_envs, 2), self.rudder_limit, self.speed_limit)
        d_prev = w.obs["leader_goal_distance"].copy()
        w.step(a[:, None, 0], a[:, None, 1])
        eta = w.vessels.eta[:, 0]
        d_now = w.obs["leader_goal_distance"]
        gd = w.goal - eta[:, :2]
        heading_err = wrap_angle(np.arctan2(gd[:, 1], gd[:, 0]) - eta[:, 2])
        reached = d_now < w.scenario.goal_radius
        collided = w.obs["collided"][:, 0].copy()  # a copy: an auto-reset rewrites the world's arrays
        d_m = w.obs["leader_scan"].min(axis=-1)
        reward, parts = leader_reward(d_prev, d_now, heading_err, d_m, collided, reached & ~collided, self.rp)
        terminated = reached | collided
        truncated = (w.t >= w.scenario.duration - 1e-9) & ~terminated
        self.returns += reward
        self.lengths += 1
        done = terminated | truncated
        info = {"success": reached & ~collided, "collision": collided, "reward_terms": parts, "done_mask": done,
                "episode_return": np.where(done, self.returns, np.nan), "episode_length": np.where(done, self.lengths, 0),
                "episode_time": np.where(done, w.t, np.nan)}
        obs = self.observe()
        if self.auto_reset and done.any():
            info["final_observation"] = obs.copy()
            obs = self.reset(env_mask=done)
        return obs, reward.astype(np.float64), terminated, truncated, info


class FormationTask(_Task):
    """Followers keeping formation behind a leader driven by ``leader_controller``.

    ``observations=False``: :meth:`reset` and :meth:`step` return ``None`` for the observation
    (and no ``final_observation``) instead of building the features (``features``: the set,
    :data:`usv_formation.core.observations.FOLLOWER_FEATURE_SETS`), ORCA on every follower's
    lidar included, each step: for drivers that act on the senses themselves (the policy layer's
    followers, ``usv-formation evaluate``); :meth:`observe` still builds them on demand."""

    def __init__(self, scenario: str | Scenario = "random_arena", n_envs: int = 1, *, seed: int = 0,
                 overrides=None, reward_params: FollowerRewardParams | None = None, auto_reset: bool = True,
                 leader_controller: Callable[[World], np.ndarray] | None = None, disturbance: str | None = None,
                 observations: bool = True, features: str = "lidar_orca", success_hold_s: float = 0.0,
                 park_error: float | None = None, park_speed: float | None = None, park_at_goal: bool = False,
                 critic_state: bool = False):
        sc = self._scenario(scenario, overrides)
        self.world = World(sc, n_envs, with_followers=True, seed=seed, disturbance=disturbance)
        if not (math.isfinite(success_hold_s) and success_hold_s >= 0.0):
            raise ValueError(f"success_hold_s must be a finite number >= 0 s, got {success_hold_s!r}")
        # steps the formation must stay formed (leader home, every follower within d_e^2, no
        # collision) before the episode ends as a success; 0: the moment it forms (the paper's
        # end, and evaluation's); training may ask for more so that holding the places is learned
        self.success_hold_steps = int(round(success_hold_s / self.world.dt))
        park_error = sc.park_error if park_error is None else park_error
        park_speed = sc.park_speed if park_speed is None else park_speed
        for name, value in (("park_error", park_error), ("park_speed", park_speed)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        # ours, off (0) unless the scenario sets it (None: the scenario's): where the leader holds
        # station (a gathering episode, or a scenario with cruise_speed 0), "formed" means parked, every
        # follower within park_error m of its place and slower than park_speed m/s. Ending such an
        # episode the moment the followers come within d_e^2 = 2 m (the paper's end) stops them
        # being trained on the stop itself: they arrive at 1-2 m/s and end up 0.5-2.5 m off.
        self.park_error, self.park_speed = float(park_error), float(park_speed)
        self.station_keeping = sc.cruise_speed == 0.0
        # training only (ours, off): the park also ends the random arena's episodes, where the
        # leader stops at its goal and the followers come in behind it. With the paper's end
        # (every follower within d_e^2) an episode succeeds as the last follower crosses 2 m at
        # speed, so the stop is never trained there, and in the timeouts followers that had come
        # within 2 m slid on 1.5-2.6 m after the stop and were left stopped out of place
        # (docs/followers.md, "Where the stopped followers are, and why they stay")
        self.park_at_goal = bool(park_at_goal)
        if self.park_at_goal and not self.park_error > 0:
            raise ValueError("park_at_goal needs park_error > 0 (the park it ends on), got "
                             f"park_error = {self.park_error!r}")
        self.formed_steps = np.zeros(n_envs, dtype=np.int64)
        self.rp = reward_params or load_reward_params()[1]
        self.auto_reset = auto_reset
        self.leader = leader_controller or LOSLeader(self.world)
        self.n_followers = self.world.n_followers
        self.returns = np.zeros((n_envs, self.n_followers))
        self.lengths = np.zeros(n_envs, dtype=np.int64)
        self.leader_reached = np.zeros(n_envs, dtype=bool)
        self.feature_config = FollowerFeatureConfig.from_world(self.world, self.rp.emergency_distance,
                                                               features=features)
        self.follower_observation = FollowerObservation(self.feature_config)
        self.observations = bool(observations)
        # training only: keep each ended episode's true-state critic features (core.critic_state)
        # in info["final_critic_state"], for the bootstrap of an episode cut by the time limit
        self.keep_critic_state = bool(critic_state)
        self._update_reached()

    def critic_state(self) -> np.ndarray:
        """(E, F, 32) true-state circle features for a centralised critic (:mod:`usv_formation.core.critic_state`);
        never an input of a policy."""
        w = self.world
        return circle_features(w.vessels.eta[:, 1:], w.obs["velocity"][:, 1:], w.circles, w.circle_vel)

    def _update_reached(self):
        w = self.world
        self.leader_reached |= w.obs["leader_goal_distance"] < w.scenario.goal_radius

    @property
    def observation_size(self) -> int:
        """Features per follower: 36, or 70 with ``features="lidar_orca_motion_fellows"``."""
        return self.feature_config.size

    def observe(self) -> np.ndarray:
        """(E, F, 36 or 70) follower features from the followers' senses (:mod:`usv_formation.core.observations`)."""
        obs, self.last_scan_orca = self.follower_observation(follower_senses(self.world))
        return obs

    def state(self) -> np.ndarray:
        """Global state for a centralised critic: every follower's observation, concatenated."""
        return self.observe().reshape(self.n_envs, -1)

    def reset(self, seeds=None, env_mask=None) -> np.ndarray:
        self.world.reset(env_mask=env_mask, seeds=seeds)
        m = slice(None) if env_mask is None else np.asarray(env_mask, dtype=bool)
        if hasattr(self.leader, "reset"):
            self.leader.reset(env_mask)
        self.returns[m] = 0.0
        self.lengths[m] = 0
        self.leader_reached[m] = False
        self.formed_steps[m] = 0
        self.follower_observation.reset(env_mask)
        self._update_reached()
        return self.observe() if self.observations else None

    def step(self, actions):
        w = self.world
        E, F = w.n_envs, self.n_followers
        a = check_actions("follower actions", actions, (E, F, 2), self.rudder_limit, self.speed_limit)
        lead = check_actions("leader controller output", self.leader(w), (E, 2), self.rudder_limit, self.speed_limit)
        self.last_leader_command = lead
        rudder = np.concatenate([lead[:, None, 0], a[..., 0]], axis=1)
        speed = np.concatenate([lead[:, None, 1], a[..., 1]], axis=1)
        w.step(rudder, speed)
        self._update_reached()
        o = w.obs
        collided = o["collided"].copy()  # a copy: an auto-reset rewrites the world's arrays
        # d_m of eqs. 18, 21, 22: the nearest obstacle, ship or coastline, not a fellow USV (in a
        # ring of 6 at 20 m the neighbours' hulls are ~18.8 m away, inside S_2 = 20.7 m, which
        # would switch eqs. 18 and 21 off for the whole episode); USV-USV collisions still
        # cost eq. 22's collision reward, and ORCA's v_new keeps the USVs apart
        d_m = o["follower_obstacle_clearance"]
        v_new = np.hypot(o["orca_velocity"][..., 0], o["orca_velocity"][..., 1])
        reward, parts = follower_reward(o["follower_error"], v_new, o["speed"][:, 1:], d_m, collided[:, 1:], self.rp)
        any_collision = collided.any(axis=-1)
        formed = fm.formed(o["follower_error"], o["speed"][:, 1:], self.rp.max_error, self.park_error,
                           self.park_speed, w.gather | self.station_keeping | self.park_at_goal)
        held = self.leader_reached & formed & ~any_collision
        self.formed_steps = np.where(held, self.formed_steps + 1, 0)
        success = held & (self.formed_steps > self.success_hold_steps)
        if self.rp.collision_course_weight:  # ours, 0 by default (core.rewards.collision_course_penalty)
            rel_pos = w.circles[:, None, :, :2] - w.vessels.eta[:, 1:, None, :2]
            rel_vel = w.circle_vel[:, None] - o["velocity"][:, 1:, None]
            course = collision_course_penalty(rel_pos, rel_vel, w.circles[:, None, :, 2], w.fp.vessel_radius, self.rp)
            reward = reward + course
            parts["collision_course"] = course
        if self.rp.fellow_weight:  # ours, 0 by default (core.rewards.fellow_proximity_penalty)
            fellow = fellow_proximity_penalty(w.vessels.eta[..., :2], w.fp.vessel_radius, self.rp)
            reward = reward + fellow
            parts["fellow_proximity"] = fellow
        if self.rp.success_reward:  # ours, 0 by default (core.rewards.FollowerRewardParams)
            bonus = np.where(success, self.rp.success_reward, 0.0)[:, None]
            reward = reward + bonus
            parts["success"] = np.broadcast_to(bonus, reward.shape)
        terminated = success | any_collision
        truncated = (w.t >= w.scenario.duration - 1e-9) & ~terminated
        self.returns += reward
        self.lengths += 1
        done = terminated | truncated
        info = {"success": success, "collision": any_collision, "follower_collision": collided[:, 1:],
                "reward_terms": parts, "done_mask": done, "formation_error": o["formation_error"].copy(),
                "episode_return": np.where(done[:, None], self.returns, np.nan),
                "episode_length": np.where(done, self.lengths, 0), "episode_time": np.where(done, w.t, np.nan)}
        obs = self.observe() if self.observations else None
        if self.auto_reset and done.any():
            if obs is not None:
                info["final_observation"] = obs.copy()
            if self.keep_critic_state:
                info["final_critic_state"] = self.critic_state()
            obs = self.reset(env_mask=done)
        return obs, reward, terminated, truncated, info
