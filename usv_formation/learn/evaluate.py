"""Evaluation of leader policies on the Fig. 9 family: success, navigation time, reward, collisions.

Every episode has its own seed (``seed + k`` for episode k), so two policies evaluated with
the same seed meet exactly the same arenas. Episodes run batched (one environment each).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..core.controllers import LOSLeader
from ..core.gym_env import unit_to_command
from ..core.tasks import LEADER_OBS, LeaderTask
from .networks import GRUActorCritic


class GPPOLeaderPolicy:
    """A trained G-PPO leader acting deterministically (the Gaussian's mean), batched."""

    def __init__(self, path: str | Path, n_envs: int):
        path = Path(path)
        meta = json.loads(path.with_suffix(".json").read_text())
        self.model = GRUActorCritic(LEADER_OBS, 2, int(meta.get("hidden", 128)))
        self.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        self.model.eval()
        self.state = self.model.initial_state(n_envs)
        self.start = torch.ones(n_envs)

    @torch.no_grad()
    def __call__(self, task: LeaderTask, obs: np.ndarray) -> np.ndarray:
        a, self.state = self.model.act_deterministic(torch.as_tensor(obs), self.state, self.start)
        self.start = torch.zeros_like(self.start)
        return unit_to_command(a.numpy(), task.rudder_limit, task.speed_limit)


def evaluate_leader(policy: str, *, model: str | None = None, obstacles: int = 10, episodes: int = 500,
                    seed: int = 10_000, scenario: str = "random_arena") -> dict:
    """Run ``episodes`` episodes of ``policy`` ('gppo' with ``model``, or 'los')."""
    task = LeaderTask(scenario, episodes, seed=seed, auto_reset=False, overrides={"n_dynamic_obstacles": obstacles})
    obs = task.reset(seeds=seed + np.arange(episodes))
    if policy == "gppo":
        if not model:
            raise ValueError("policy 'gppo' needs --model PATH (a .pt with its .json sidecar)")
        act = GPPOLeaderPolicy(model, episodes)
    elif policy == "los":
        los = LOSLeader(task.world)
        act = lambda task, obs: los()  # noqa: E731
    else:
        raise ValueError(f"policy {policy!r} is unknown; allowed: ['gppo', 'los']")
    done = np.zeros(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    collision = np.zeros(episodes, dtype=bool)
    ret = np.zeros(episodes)
    t_end = np.full(episodes, np.nan)
    max_steps = int(np.ceil(task.world.scenario.duration / task.world.dt)) + 1
    for _ in range(max_steps):
        obs, rew, term, trunc, info = task.step(act(task, obs))
        live = ~done
        ret[live] += rew[live]
        new = (term | trunc) & live
        success |= new & info["success"]
        collision |= new & info["collision"]
        t_end[new] = task.world.t[new]
        done |= new
        if done.all():
            break
    return {"policy": policy, "model": model, "obstacles": obstacles, "episodes": episodes, "seed": seed,
            "success_rate": float(success.mean()), "collision_rate": float(collision.mean()),
            "timeout_rate": float((done & ~success & ~collision).mean()),
            "navigation_time_s": float(np.nanmean(np.where(success, t_end, np.nan))) if success.any() else None,
            "average_reward": float(ret.mean())}
