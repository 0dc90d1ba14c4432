"""SAC and DDPG leader baselines (paper Fig. 7 and Fig. 9) from stable-baselines3.

The algorithms are stable-baselines3's own (``stable_baselines3.SAC`` / ``DDPG``); what is
ours is the environment adapter, the bookkeeping and the files:

- :class:`LeaderVecEnv`: an SB3 ``VecEnv`` over the batched :class:`LeaderTask` (all
  environments step in one numpy call: measured with 16 environments and 10 obstacles,
  36,000 transitions/s against 2,700 for a ``DummyVecEnv`` of :class:`LeaderEnv` s). Same observations (31 features), actions (``[-1, 1]^2`` through
  :func:`unit_to_command`) and rewards as G-PPO: the reward parameters are the defaults of
  ``params/training.yaml`` with the overrides that ``usv-formation train leader`` applies
  (``shaped`` safety form and its weights, :data:`DEFAULT_REWARD_OVERRIDES`), and rewards are
  multiplied by ``reward_scale`` (0.01, G-PPO's) for learning while returns are recorded
  unscaled. An episode cut by the time limit is marked ``TimeLimit.truncated`` with its
  ``terminal_observation``, so SB3 bootstraps it rather than treating it as a terminal state.
- :func:`train_sb3_leader`: trains and records the same per-episode records and history rows
  as G-PPO (:func:`usv_formation.learn.training.recent_episodes`, last 200 episodes), shows a
  progress bar, optionally writes TensorBoard curves, checkpoints periodically, and saves the
  model as an SB3 zip (without the replay buffer) plus a JSON sidecar and ``.history.json``.

Hyper-parameters (``**hyper`` overrides any of them):

================  =========  ================================================================
learning_rate     3e-4       Table 1 (actor and critic learning rate)
gamma             0.95       Table 1 (discount)
buffer_size       50,000     Table 1 (replay memory N_R)
batch_size        256        SB3 default, not Table 1's B = 2000 (Table 1 lists MHA-MAPPO's
                             settings; at 2000 one SAC gradient step costs ~165 ms on one core
                             against ~18 ms at 256, i.e. ~6,000 instead of ~55,000 updates in
                             the 15-20 min budget the shipped models had)
learning_starts   2000       ours: ~20 episodes of uniformly random actions fill the replay
                             memory before the first update
train_freq        1          SB3 default (one vector step = ``n_envs`` transitions)
gradient_steps    1          SB3 default (per vector step)
tau               0.005      SB3 default
net_arch          SB3        SB3 defaults: SAC [256, 256], DDPG [400, 300] MLPs
ent_coef          'auto'     SAC, SB3 default (automatic entropy tuning from 1.0). Measured: starting
                             it at 0.01 instead (the same 450k-step run otherwise) gave a policy
                             that avoided obstacles but orbited the goal: 0 % deterministic
                             success against 82 % at 10 obstacles with SB3's default
action_noise      N(0, 0.1)  DDPG: Gaussian exploration noise, sigma 0.1 of the action range
                             (SB3 has none by default, which leaves DDPG without exploration)
================  =========  ================================================================

Table 1's GRU size does not apply (SB3's SAC and DDPG use MLP policies: no memory).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from ..core.gym_env import check_unit_action, unit_to_command
from ..core.rewards import load_reward_params
from ..core.tasks import LEADER_OBS, LeaderTask
from .training import recent_episodes

ALGORITHMS = ("sac", "ddpg")
# the overrides ``usv-formation train leader`` applies by default (its --safety-form,
# --safety-weight, --distance-weight, --yaw-weight), so that SAC and DDPG learn G-PPO's rewards
DEFAULT_REWARD_OVERRIDES = {"safety_form": "shaped", "safety_weight": 0.01, "distance_weight": 1.0, "yaw_weight": 0.2}
TABLE1 = {"learning_rate": 3e-4, "gamma": 0.95, "buffer_size": 50_000}
OBSERVATION = "LeaderTask (31 features, see usv_formation/core/tasks.py)"
ACTION = "normalised [-1,1]^2 -> rudder +-20 deg, speed [0,5] m/s (gym_env.unit_to_command)"


def _check_algorithm(algorithm: str) -> str:
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm {algorithm!r} is unknown; allowed: {list(ALGORITHMS)}")
    return algorithm


def _sb3():
    try:
        import stable_baselines3
    except ImportError as exc:  # an optional dependency: say how to get it
        raise ImportError("the SAC / DDPG leaders need stable-baselines3 (pip install -r requirements.txt)") from exc
    return stable_baselines3


def episode_seed(seed: int) -> int:
    """The episode seed :class:`LeaderEnv` draws after ``reset(seed=seed)``: the adapter draws
    the same, so that environment i of a VecEnv seeded with s meets LeaderEnv(seed=s + i)'s arena."""
    rng, _ = seeding.np_random(int(seed))
    return int(rng.integers(0, 2**31 - 1))


def make_leader_vec_env(*args, **kwargs):
    """A :class:`LeaderVecEnv` (the class is built on first use, so importing this module does
    not need stable-baselines3)."""
    return _vec_env_class()(*args, **kwargs)


_VEC_ENV_CLASS = None


def _vec_env_class():
    global _VEC_ENV_CLASS
    if _VEC_ENV_CLASS is not None:
        return _VEC_ENV_CLASS
    from stable_baselines3.common.vec_env import VecEnv

    class LeaderVecEnv(VecEnv):
        """SB3 ``VecEnv`` over one batched :class:`LeaderTask` with ``n_envs`` environments.

        Ended environments are reset in the same step (the task's auto-reset); their last
        observation is ``infos[i]["terminal_observation"]``. ``infos[i]`` of an ended episode
        also holds ``success``, ``collision`` and SB3's ``episode`` record (unscaled return,
        length, wall time), and the episode is appended to :attr:`episodes` (G-PPO's record:
        success, collision, return, time, steps)."""

        render_mode = None

        def __init__(self, n_envs: int = 16, *, scenario: str = "random_arena", n_dynamic_obstacles: int = 10,
                     seed: int = 0, reward_overrides: dict | None = None, reward_scale: float = 0.01,
                     disturbance: str | None = None):
            if not 1 <= int(n_dynamic_obstacles) <= 10:
                raise ValueError(f"n_dynamic_obstacles must be in 1..10, got {n_dynamic_obstacles}")
            if int(n_envs) < 1:
                raise ValueError(f"n_envs must be >= 1, got {n_envs}")
            if not (math.isfinite(reward_scale) and reward_scale > 0):
                raise ValueError(f"reward_scale must be a number > 0, got {reward_scale}")
            lp = replace(load_reward_params()[0],
                         **(DEFAULT_REWARD_OVERRIDES if reward_overrides is None else reward_overrides))
            self.task = LeaderTask(scenario, int(n_envs), seed=seed, reward_params=lp, auto_reset=True,
                                   overrides={"n_dynamic_obstacles": int(n_dynamic_obstacles)}, disturbance=disturbance)
            self.reward_scale = float(reward_scale)
            self.episodes: list[dict] = []
            self.steps = 0  # transitions over all environments
            self._actions = None
            self._t0 = time.time()
            super().__init__(int(n_envs), gym.spaces.Box(-np.inf, np.inf, (LEADER_OBS,), np.float32),
                             gym.spaces.Box(-1.0, 1.0, (2,), np.float32))

        def reset(self):
            seeds = self._seeds
            if all(s is not None for s in seeds):
                obs = self.task.reset(seeds=np.array([episode_seed(s) for s in seeds]))
            else:  # unseeded: the task's own stream (seeded by its constructor's seed)
                obs = self.task.reset()
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            a = np.asarray(actions, dtype=float).reshape(self.num_envs, 2)
            check_unit_action("action", a)  # SB3 squashes (SAC) or clips (DDPG) before stepping
            self._actions = np.clip(a, -1.0, 1.0)

        def step_wait(self):
            task = self.task
            cmd = unit_to_command(self._actions, task.rudder_limit, task.speed_limit)
            obs, rew, term, trunc, info = task.step(cmd)
            self.steps += self.num_envs
            done = term | trunc
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            for e in np.flatnonzero(done):
                rec = {"success": bool(info["success"][e]), "collision": bool(info["collision"][e]),
                       "return": float(info["episode_return"][e]), "time": float(info["episode_time"][e]),
                       "steps": self.steps}
                self.episodes.append(rec)
                infos[e] = {"success": rec["success"], "collision": rec["collision"],
                            "terminal_observation": info["final_observation"][e],
                            "TimeLimit.truncated": bool(trunc[e] and not term[e]),
                            "episode": {"r": rec["return"], "l": int(info["episode_length"][e]),
                                        "t": round(time.time() - self._t0, 6)}}
            return obs, (rew * self.reward_scale).astype(np.float32), done, infos

        def close(self) -> None:
            pass

        def get_attr(self, attr_name: str, indices=None) -> list:
            return [getattr(self, attr_name) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value, indices=None) -> None:
            setattr(self, attr_name, value)

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
            raise AttributeError(f"LeaderVecEnv has no per-environment method {method_name!r}")

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            return [False for _ in self._get_indices(indices)]

    _VEC_ENV_CLASS = LeaderVecEnv
    return LeaderVecEnv


def default_hyper(algorithm: str) -> dict:
    """The keyword arguments given to SB3's constructor (see the module docstring)."""
    _check_algorithm(algorithm)
    hyper = dict(TABLE1, batch_size=256, learning_starts=2000, train_freq=1, gradient_steps=1, tau=0.005)
    if algorithm == "sac":
        hyper["ent_coef"] = "auto"
    if algorithm == "ddpg":
        hyper["action_noise_sigma"] = 0.1
    return hyper


def _make_model(algorithm: str, env, seed: int, hyper: dict, tensorboard):
    sb3 = _sb3()
    from stable_baselines3.common.noise import NormalActionNoise

    kw = dict(hyper)
    sigma = kw.pop("action_noise_sigma", None)
    if sigma is not None:  # SB3 wraps it in a VectorizedActionNoise: one draw per environment
        kw["action_noise"] = NormalActionNoise(np.zeros(2), float(sigma) * np.ones(2))
    cls = sb3.SAC if algorithm == "sac" else sb3.DDPG
    return cls("MlpPolicy", env, seed=seed, verbose=0, device="cpu",
               tensorboard_log=None if tensorboard is None else str(tensorboard), **kw)


def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class HistoryCallback(BaseCallback):
        """G-PPO's history rows every ``log_every`` transitions, the progress bar, TensorBoard
        curves and checkpoints every ``checkpoint_every`` transitions."""

        def __init__(self, run: "_Run"):
            super().__init__()
            self.run = run

        def _on_step(self) -> bool:
            self.run.on_step()
            return True

    return HistoryCallback


class _Run:
    def __init__(self, algorithm, model, env, total_steps, out, log_every, checkpoint_every, progress, tensorboard,
                 sidecar_extra, max_episodes=None):
        from tqdm import tqdm

        self.algorithm, self.model, self.env = algorithm, model, env
        self.total_steps, self.out = total_steps, out
        self.max_episodes = max_episodes
        self.log_every, self.checkpoint_every = log_every, checkpoint_every
        self.history: list[dict] = []
        self.sidecar_extra = sidecar_extra
        self.t0 = time.time()
        self.next_row = log_every
        self.next_checkpoint = checkpoint_every
        # an episode budget counts episodes on the bar, a step budget steps
        self.bar = tqdm(total=max_episodes or total_steps, unit="ep" if max_episodes else "step", disable=not progress,
                        smoothing=0.1, desc=algorithm.upper())
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(Path(tensorboard) / "history"))

    def row(self) -> dict:
        # before the first episode ends recent_episodes has no rates: NaN keeps every row's keys alike
        rec = {"collision_rate": math.nan, "time": math.nan, **recent_episodes(self.env.episodes)}
        row = {"steps": self.env.steps, "wall_s": time.time() - self.t0, "obstacles": self.sidecar_extra["obstacles"],
               **rec}
        self.history.append(row)
        self.bar.set_postfix(ep=rec["episodes"], success=f"{rec['success_rate']:.2f}", ret=f"{rec['return']:.0f}")
        if self.writer:
            for k, v in row.items():
                if k != "steps" and isinstance(v, (int, float)) and v == v:
                    self.writer.add_scalar("train/" + k, v, row["steps"])
        return row

    def on_step(self) -> None:
        if self.max_episodes:
            self.bar.update(min(len(self.env.episodes), self.max_episodes) - self.bar.n)
        else:
            self.bar.update(self.env.num_envs)
        if self.env.steps >= self.next_row:
            self.row()
            self.next_row += self.log_every
        if self.out and self.checkpoint_every and self.env.steps >= self.next_checkpoint:
            self.save()
            self.next_checkpoint += self.checkpoint_every

    def save(self) -> dict:
        out = Path(self.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        self.model.save(out)  # SB3 zip: policy, optimisers, hyper-parameters; not the replay buffer
        last = self.history[-1] if self.history else {"wall_s": time.time() - self.t0}
        meta = {"algorithm": self.algorithm.upper(), "library": f"stable-baselines3 {_sb3().__version__}",
                "observation": OBSERVATION, "action": ACTION, "deterministic_action": "the policy's mean (predict deterministic=True)",
                **self.sidecar_extra, "steps": self.env.steps, "episodes": len(self.env.episodes),
                "train_wall_s": last["wall_s"],
                "training_success_rate_last_200": recent_episodes(self.env.episodes)["success_rate"],
                "history": out.with_suffix(".history.json").name, "episodes_file": out.with_suffix(".episodes.json").name}
        out.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=float))
        out.with_suffix(".history.json").write_text(json.dumps(self.history, default=float))
        # every episode (G-PPO's record: success, collision, return, time, steps) for curves over episodes
        out.with_suffix(".episodes.json").write_text(json.dumps(self.env.episodes, default=float))
        return meta

    def close(self) -> None:
        self.bar.close()
        if self.writer:
            self.writer.close()


def train_sb3_leader(algorithm: str, total_steps: int | None, seed: int = 0, out: str | Path | None = None, *,
                     n_dynamic_obstacles: int = 10, n_envs: int = 16, progress: bool = True,
                     tensorboard: str | Path | None = None, scenario: str = "random_arena",
                     reward_overrides: dict | None = None, reward_scale: float = 0.01, log_every: int = 5_000,
                     checkpoint_every: int = 100_000, command: str | None = None, max_episodes: int | None = None,
                     **hyper) -> dict:
    """Train SB3's ``algorithm`` ('sac' or 'ddpg') for ``total_steps`` transitions (over all
    ``n_envs`` environments) on the leader task with ``n_dynamic_obstacles`` obstacles.

    With ``max_episodes`` the budget is episodes, as G-PPO's in Fig. 7: training stops once that
    many have ended over all environments (SB3's ``StopTrainingOnMaxEpisodes``, which counts per
    environment, so the total is rounded up to a multiple of ``n_envs``), and ``total_steps``
    is only a cap (None: as many steps as that many episodes could take at the scenario's
    duration).

    ``hyper`` overrides :func:`default_hyper` (SB3 constructor arguments; ``action_noise_sigma``
    for DDPG's Gaussian noise). ``reward_overrides`` default to G-PPO's
    (:data:`DEFAULT_REWARD_OVERRIDES`). With ``out`` (the ``.zip`` path) the model, its JSON
    sidecar and ``.history.json`` are written every ``checkpoint_every`` transitions and at the
    end, and every episode's record in ``.episodes.json``. A history row (G-PPO's: steps, wall_s, obstacles, episodes, success_rate,
    collision_rate, return, time over the last 200 episodes) is added every ``log_every``
    transitions and at the end.

    Returns ``{"model", "history", "episodes", "meta"}`` (``meta``: the sidecar's content).
    """
    import torch

    _check_algorithm(algorithm)
    if max_episodes is not None and int(max_episodes) < 1:
        raise ValueError(f"max_episodes must be >= 1 (or None for a step budget), got {max_episodes}")
    if total_steps is None and max_episodes is None:
        raise ValueError("total_steps must be given when max_episodes is None")
    for name, v in (("total_steps", 1 if total_steps is None else total_steps), ("n_envs", n_envs),
                    ("log_every", log_every)):
        if int(v) < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    if int(checkpoint_every) < 0:
        raise ValueError(f"checkpoint_every must be >= 0 (0: only at the end), got {checkpoint_every}")
    if out is not None and Path(out).suffix != ".zip":
        raise ValueError(f"out must be a .zip path (SB3's format), got {str(out)!r}")
    params = default_hyper(algorithm)
    import inspect

    sb3 = _sb3()
    cls = sb3.SAC if algorithm == "sac" else sb3.DDPG
    allowed = (set(inspect.signature(cls.__init__).parameters) | set(params)) - {"self", "policy", "env", "seed",
                                                                                 "device", "tensorboard_log", "verbose"}
    unknown = set(hyper) - allowed
    if unknown:
        raise ValueError(f"unknown {algorithm.upper()} hyper-parameter(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    params.update(hyper)
    overrides = dict(DEFAULT_REWARD_OVERRIDES if reward_overrides is None else reward_overrides)
    env = make_leader_vec_env(n_envs, scenario=scenario, n_dynamic_obstacles=n_dynamic_obstacles, seed=seed,
                              reward_overrides=overrides, reward_scale=reward_scale)
    model = _make_model(algorithm, env, seed, params, tensorboard)
    per_env_episodes = total_episodes = None
    if max_episodes is not None:
        per_env_episodes = -(-int(max_episodes) // int(n_envs))
        total_episodes = per_env_episodes * int(n_envs)
        if total_steps is None:  # no episode outlasts the scenario's duration
            w = env.task.world
            total_steps = total_episodes * (int(round(w.scenario.duration / w.dt)) + 1)
    config = {"scenario": scenario, "n_dynamic_obstacles": int(n_dynamic_obstacles), "n_envs": int(n_envs),
              "total_steps": int(total_steps), "seed": int(seed), "reward_scale": reward_scale,
              "max_episodes": total_episodes,
              "reward_overrides": overrides, "log_every": int(log_every), "hyper": params,
              "policy_net_arch": _net_arch(model)}
    from ..version import code_version  # the helper G-PPO's sidecar uses

    extra = {"config": config, "obstacles": int(n_dynamic_obstacles), "reproduce": command,
             "code_version": code_version(), "torch_threads": torch.get_num_threads()}
    run = _Run(algorithm, model, env, int(total_steps), out, int(log_every), int(checkpoint_every), progress,
               tensorboard, extra, max_episodes=total_episodes)
    callback = _callback_class()(run)
    if per_env_episodes is not None:
        from stable_baselines3.common.callbacks import CallbackList, StopTrainingOnMaxEpisodes

        callback = CallbackList([callback, StopTrainingOnMaxEpisodes(per_env_episodes)])
    try:
        # SB3's own curves (losses, entropy coefficient) are dumped every log_interval episodes
        model.learn(total_timesteps=int(total_steps), callback=callback,
                    log_interval=50 if tensorboard else None,
                    tb_log_name=algorithm, progress_bar=False)
        if not run.history or run.history[-1]["steps"] != env.steps:
            run.row()
        meta = run.save() if out else None
    finally:
        run.close()
    return {"model": model, "history": run.history, "episodes": env.episodes, "meta": meta}


def _net_arch(model) -> list:
    """Hidden layer sizes of the actor and of each critic (SB3's defaults unless ``policy_kwargs`` says)."""
    na = model.policy.net_arch
    return dict(na) if isinstance(na, dict) else list(na)
