"""The leader task as a gymnasium environment (one environment, normalised actions).

Action: ``Box(-1, 1, (2,))``; ``a[0]`` scales to the rudder (+-20 deg), ``a[1]`` maps
[-1, 1] linearly onto the commanded speed [0, 5] m/s. Observation: the 31 features of
:class:`usv_formation.core.tasks.LeaderTask`. An action outside [-1, 1] or non-finite is
refused with ``ValueError`` (stable-baselines3 and our learners clip before stepping).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from .tasks import LEADER_OBS, LeaderTask


def unit_to_command(a: np.ndarray, rudder_limit: float, speed_limit: float) -> np.ndarray:
    """Map normalised actions in [-1, 1] to [rudder rad, speed m/s]."""
    a = np.asarray(a, dtype=float)
    return np.stack([a[..., 0] * rudder_limit, (a[..., 1] + 1.0) * 0.5 * speed_limit], axis=-1)


def check_unit_action(name: str, a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a!r}")
    if np.any(np.abs(a) > 1.0 + 1e-6):
        raise ValueError(f"{name} = {a!r} is outside the action space [-1, 1]")


class LeaderEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scenario: str = "random_arena", overrides=None, disturbance: str | None = None):
        super().__init__()
        self.task = LeaderTask(scenario, 1, overrides=overrides, auto_reset=False, disturbance=disturbance)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (LEADER_OBS,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(0, 2**31 - 1))
        obs = self.task.reset(seeds=np.array([episode_seed]))
        return obs[0], {}

    def step(self, action):
        a = np.asarray(action, dtype=float).reshape(2)
        check_unit_action("action", a)
        cmd = unit_to_command(np.clip(a, -1.0, 1.0), self.task.rudder_limit, self.task.speed_limit)
        obs, rew, term, trunc, info = self.task.step(cmd[None])
        out = {"success": bool(info["success"][0]), "collision": bool(info["collision"][0])}
        return obs[0], float(rew[0]), bool(term[0]), bool(trunc[0]), out
