"""Trained policies loaded from a checkpoint (state_dict + JSON sidecar), acting
deterministically (the Gaussian's mean), batched, with their GRU memory carried between
steps and cleared where an episode starts.

- ``GPPOLeaderNet``: the leader on the leader task's observations.
- ``GPPOLeaderController``: the same network driving the virtual leader of a formation task
  (it builds the leader's 31 features from the world itself).
- ``FollowerActorNet``: the followers' shared MAPPO / MHA-MAPPO actor on (E, N, 36) observations.
- ``SB3LeaderNet``: a SAC / DDPG leader (stable-baselines3 zip) on the leader task's observations.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..core.gym_env import unit_to_command
from ..core.route import RouteTracker, scenario_route
from ..core.tasks import FOLLOWER_OBS, LEADER_OBS, leader_observation
from .networks import GaussianGRUActor, GRUActorCritic

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


def read_sidecar(path: str | Path) -> dict:
    path = Path(path)
    side = path.with_suffix(".json")
    if not path.exists():
        raise FileNotFoundError(f"model {path} does not exist")
    if not side.exists():
        raise FileNotFoundError(f"model {path} has no JSON sidecar {side}")
    return json.loads(side.read_text())


def shipped_model(name: str) -> Path:
    """Path of a model shipped in ``usv_formation/models`` (e.g. 'gppo_leader.pt')."""
    return MODELS_DIR / name


def shipped_follower_model(n_followers: int, algorithm: str = "mha_mappo") -> Path:
    return MODELS_DIR / f"{algorithm}_{n_followers}_followers.pt"


class GPPOLeaderNet:
    """A trained G-PPO leader acting deterministically, batched over ``n_envs``."""

    def __init__(self, path: str | Path, n_envs: int):
        meta = read_sidecar(path)
        self.meta = meta
        self.model = GRUActorCritic(LEADER_OBS, 2, int(meta.get("hidden", 128)))
        self.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        self.model.eval()
        self.state = self.model.initial_state(n_envs)
        self.start = torch.ones(n_envs)

    def reset(self, env_mask=None) -> None:
        if env_mask is None:
            self.start[:] = 1.0
        else:
            self.start[torch.as_tensor(np.asarray(env_mask, dtype=bool))] = 1.0

    @torch.no_grad()
    def act_unit(self, obs: np.ndarray) -> np.ndarray:
        """Normalised action in [-1, 1]^2 per environment."""
        a, self.state = self.model.act_deterministic(torch.as_tensor(obs, dtype=torch.float32), self.state, self.start)
        self.start = torch.zeros_like(self.start)
        return a.numpy()

    def __call__(self, task, obs: np.ndarray) -> np.ndarray:
        return unit_to_command(self.act_unit(obs), task.rudder_limit, task.speed_limit)


class GPPOLeaderController(GPPOLeaderNet):
    """The trained leader as a formation task's ``leader_controller``: ``controller(world)``.

    Its speed range is scaled to [0, ``speed_limit``], by default the scenario's leader
    ``cruise_speed`` (4 m/s): a virtual leader at the followers' own top speed (5 m/s) leaves
    them nothing to catch up with (measured: F-ORCA followers 27 m behind on average, no
    success), while the leader alone keeps its success rate at 4 m/s (93.0% vs 93.3% on 300
    arenas with 10 obstacles).

    Near the goal it slows down as the LOS leader does (speed at most cruise_speed x
    distance / ``slow_down_distance``), and once within its goal radius it holds there
    (rudder 0, speed 0): the policy was trained on episodes that end at the goal and would
    otherwise circle it, dragging the formation around, and a leader braking from 4 m/s to 0
    at the goal makes the followers overshoot their places (measured with F-ORCA followers).

    A scenario with a waypoint path (Panama) is followed by pure pursuit: the goal the policy
    observes is the path point ``route_lookahead`` metres ahead (:mod:`usv_formation.core.route`);
    slowing down and holding still refer to the true goal."""

    def __init__(self, path: str | Path, world, speed_limit: float | None = None, slow_down_distance: float = 30.0,
                 route_lookahead: float = 150.0):
        super().__init__(path, world.n_envs)
        self.world = world
        self.goal_scale = float(self.meta.get("goal_scale", 250.0))
        self.speed_limit = float(world.scenario.cruise_speed if speed_limit is None else speed_limit)
        # 0 is allowed: a leader that keeps still (Fig. 10's hexagon forms around a stationary leader)
        if not 0.0 <= self.speed_limit <= world.max_speed:
            raise ValueError(f"leader speed_limit = {self.speed_limit!r} m/s is outside [0, {world.max_speed}] m/s")
        self.arrived = np.zeros(world.n_envs, dtype=bool)
        self.slow_down_distance = float(slow_down_distance)
        route = scenario_route(world.scenario)
        self.route = None if route is None else RouteTracker(route, world.n_envs, route_lookahead)

    def reset(self, env_mask=None) -> None:
        super().reset(env_mask)
        self.arrived[slice(None) if env_mask is None else np.asarray(env_mask, dtype=bool)] = False
        if self.route is not None:
            self.route.reset(env_mask)

    def __call__(self, world=None) -> np.ndarray:
        w = world or self.world
        self.arrived |= w.obs["leader_goal_distance"] < w.scenario.goal_radius
        target = None if self.route is None else self.route.target(w.vessels.eta[:, 0, :2])
        cmd = unit_to_command(self.act_unit(leader_observation(w, self.goal_scale, target)), w.vp.action_rudder_max,
                              self.speed_limit)
        if self.slow_down_distance > 0:
            near = self.speed_limit * np.clip(w.obs["leader_goal_distance"] / self.slow_down_distance, 0.0, 1.0)
            cmd[:, 1] = np.minimum(cmd[:, 1], near)
        cmd[self.arrived] = 0.0
        if self.speed_limit == 0.0:
            cmd[:] = 0.0
        return cmd


class SB3LeaderNet:
    """A SAC or DDPG leader trained with stable-baselines3 (:mod:`usv_formation.learn.sb3_leader`):
    an SB3 ``.zip`` with its JSON sidecar, acting deterministically (SAC: the squashed mean;
    DDPG: the actor, no noise) on the leader task's 31 features, batched over ``n_envs``. The
    MLP policies have no memory, so :meth:`reset` has nothing to clear (it exists so that any
    leader policy can be reset alike)."""

    ALGORITHMS = ("SAC", "DDPG")

    def __init__(self, path: str | Path, n_envs: int = 1):
        meta = read_sidecar(path)
        self.meta = meta
        algorithm = str(meta.get("algorithm", ""))
        if algorithm not in self.ALGORITHMS:
            raise ValueError(f"model {path}: sidecar algorithm {algorithm!r} is not an SB3 leader; "
                             f"allowed: {list(self.ALGORITHMS)}")
        import stable_baselines3 as sb3  # an optional dependency: only when such a model is loaded

        cls = sb3.SAC if algorithm == "SAC" else sb3.DDPG
        # the saved learning-rate schedule is a pickled closure: not needed to act, so replaced
        self.model = cls.load(str(path), device="cpu", custom_objects={"learning_rate": 0.0, "lr_schedule": lambda _: 0.0})
        self.model.policy.set_training_mode(False)
        self.algorithm = algorithm.lower()
        self.n_envs = int(n_envs)
        self.goal_scale = float(meta.get("goal_scale", 250.0))

    def reset(self, env_mask=None) -> None:
        """Nothing to forget: the policy is a feed-forward MLP."""

    def act_unit(self, obs: np.ndarray) -> np.ndarray:
        """Normalised action in [-1, 1]^2 per environment (``obs``: (n, 31))."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != LEADER_OBS:
            raise ValueError(f"observation must have shape (n, {LEADER_OBS}), got {obs.shape}")
        a, _ = self.model.predict(obs, deterministic=True)
        return np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)

    def __call__(self, task, obs: np.ndarray) -> np.ndarray:
        return unit_to_command(self.act_unit(obs), task.rudder_limit, task.speed_limit)


class FollowerActorNet:
    """The followers' shared actor from a MAPPO or MHA-MAPPO checkpoint, for ``n_envs`` x N followers."""

    def __init__(self, path: str | Path, n_envs: int, n_followers: int | None = None):
        meta = read_sidecar(path)
        self.meta = meta
        self.n_followers = int(n_followers if n_followers is not None else meta["config"]["n_followers"])
        self.actor = GaussianGRUActor(FOLLOWER_OBS, 2, int(meta.get("hidden", 128)))
        state = torch.load(path, map_location="cpu", weights_only=True)
        self.actor.load_state_dict({k[len("actor."):]: v for k, v in state.items() if k.startswith("actor.")})
        self.actor.eval()
        self.n_envs = n_envs
        self.h = self.actor.initial_state(n_envs * self.n_followers)
        self.start = torch.ones(n_envs * self.n_followers)

    def reset(self, env_mask=None) -> None:
        if env_mask is None:
            self.start[:] = 1.0
        else:
            m = torch.as_tensor(np.repeat(np.asarray(env_mask, dtype=bool), self.n_followers))
            self.start[m] = 1.0

    @torch.no_grad()
    def act_unit(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` (E, N, 36) -> normalised actions (E, N, 2)."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32).reshape(-1, FOLLOWER_OBS))
        a, self.h = self.actor.act_deterministic(o, self.h, self.start)
        self.start = torch.zeros_like(self.start)
        return a.numpy().reshape(self.n_envs, self.n_followers, 2)

    def __call__(self, task, obs: np.ndarray) -> np.ndarray:
        return unit_to_command(self.act_unit(obs), task.rudder_limit, task.speed_limit)
