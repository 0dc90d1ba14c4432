"""The formation task as a PettingZoo Parallel environment (followers are the agents).

Agents ``follower_1`` .. ``follower_F``; each observes only its own features (36, or 70 with
``features="lidar_orca_motion_fellows"``)
(decentralised execution) and acts with ``Box(-1, 1, (2,))`` mapped as in
:mod:`usv_formation.core.gym_env`. :meth:`state` gives the global state for a centralised
critic. The leader is driven by the task's leader controller (LOS by default). All agents
end together: the episode ends for the team on success, collision or timeout.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .gym_env import check_unit_action, unit_to_command
from .tasks import FormationTask


class FormationParallelEnv(ParallelEnv):
    metadata = {"render_modes": [], "name": "usv_formation_v0"}

    def __init__(self, scenario: str = "random_arena", overrides=None, disturbance: str | None = None,
                 leader_controller=None, features: str = "lidar_orca"):
        self.task = FormationTask(scenario, 1, overrides=overrides, auto_reset=False, disturbance=disturbance,
                                  leader_controller=leader_controller, features=features)
        self.possible_agents = [f"follower_{i + 1}" for i in range(self.task.n_followers)]
        self.agents = []
        self._rng = np.random.default_rng()
        self.state_space = spaces.Box(-np.inf, np.inf, (self.task.observation_size * self.task.n_followers,), np.float32)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return spaces.Box(-np.inf, np.inf, (self.task.observation_size,), np.float32)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        obs = self.task.reset(seeds=np.array([int(self._rng.integers(0, 2**31 - 1))]))[0]
        self.agents = list(self.possible_agents)
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def state(self):
        return self.task.state()[0]

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for agents {missing}")
        unit = np.zeros((self.task.n_followers, 2))
        for i, a in enumerate(self.possible_agents):
            act = np.asarray(actions[a], dtype=float).reshape(2)
            check_unit_action(f"action of {a}", act)
            unit[i] = np.clip(act, -1.0, 1.0)
        cmd = unit_to_command(unit, self.task.rudder_limit, self.task.speed_limit)
        obs, rew, term, trunc, info = self.task.step(cmd[None])
        agents = self.agents
        out_obs = {a: obs[0, i] for i, a in enumerate(agents)}
        rewards = {a: float(rew[0, i]) for i, a in enumerate(agents)}
        terms = {a: bool(term[0]) for a in agents}
        truncs = {a: bool(trunc[0]) for a in agents}
        infos = {a: {"success": bool(info["success"][0]), "collision": bool(info["follower_collision"][0, i])}
                 for i, a in enumerate(agents)}
        if term[0] or trunc[0]:
            self.agents = []
        return out_obs, rewards, terms, truncs, infos
