"""G-PPO: PPO with GRU actor and critic for the virtual leader (paper Section 3.2.1).

Clipped surrogate objective (eqs. 6-7), generalised advantage estimation, value loss and
an entropy bonus, trained on the batched leader task in-process. Recurrent training uses
chunks of ``seq_len`` consecutive steps that start from the hidden state stored during the
rollout, with memory reset at episode starts inside a chunk.

Actions are sampled from the Gaussian in the normalised space; the environment receives
them clipped to [-1, 1] (the log-probability is that of the unclipped sample, as in
stable-baselines3). Episodes cut by the time limit are treated as ended (no bootstrap):
with gamma = 0.95 the missing tail is worth less than 1e-4 of a reward 200 steps later.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..core.gym_env import unit_to_command
from ..core.rewards import load_reward_params
from ..core.tasks import LEADER_OBS, LeaderTask
from ..policies.networks import GRUActorCritic
from .ppo_losses import clipped_surrogate, gae
from .training import (PPOConfig, load_training_state, recent_episodes, save_training_state, sequence_chunks,
                       train_loop)


@dataclass
class GPPOConfig(PPOConfig):
    value_coef: float = 0.5
    reward_overrides: dict = field(default_factory=dict)


class GPPOTrainer:
    def __init__(self, cfg: GPPOConfig):
        cfg.validate()
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        lp, _ = load_reward_params()
        lp = replace(lp, **cfg.reward_overrides)
        self.task = LeaderTask(cfg.scenario, cfg.n_envs, seed=cfg.seed, reward_params=lp,
                               overrides={"n_dynamic_obstacles": cfg.n_dynamic_obstacles})
        self.model = GRUActorCritic(LEADER_OBS, 2, cfg.hidden)
        actor_params = list(self.model.actor.parameters()) + list(self.model.mu.parameters()) + [self.model.log_std]
        critic_params = list(self.model.critic.parameters()) + list(self.model.value.parameters())
        self.opt = torch.optim.Adam([{"params": actor_params, "lr": cfg.actor_lr},
                                     {"params": critic_params, "lr": cfg.critic_lr}], eps=1e-5)
        self.obs = torch.as_tensor(self.task.reset())
        self.state = self.model.initial_state(cfg.n_envs)
        self.start = torch.ones(cfg.n_envs)
        self.steps = 0
        self.episodes: list[dict] = []
        self.history: list[dict] = []

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def collect(self):
        cfg, T, E = self.cfg, self.cfg.rollout_steps, self.cfg.n_envs
        buf = {k: torch.zeros((T, E) + s) for k, s in
               (("obs", (LEADER_OBS,)), ("act", (2,)), ("logp", ()), ("val", ()), ("rew", ()), ("done", ()),
                ("start", ()))}
        buf["state"] = torch.zeros(T, E, 2, cfg.hidden)
        for t in range(T):
            buf["state"][t] = self.state
            buf["start"][t] = self.start
            dist, val, self.state = self.model.step(self.obs, self.state, self.start)
            act = dist.sample()
            cmd = unit_to_command(act.clamp(-1.0, 1.0).numpy(), self.task.rudder_limit, self.task.speed_limit)
            obs, rew, term, trunc, info = self.task.step(cmd)
            done = term | trunc
            buf["obs"][t], buf["act"][t] = self.obs, act
            buf["logp"][t], buf["val"][t] = dist.log_prob(act).sum(-1), val
            buf["rew"][t] = torch.as_tensor(rew * cfg.reward_scale, dtype=torch.float32)
            buf["done"][t] = torch.as_tensor(done, dtype=torch.float32)
            for e in np.flatnonzero(done):
                self.episodes.append({"success": bool(info["success"][e]), "collision": bool(info["collision"][e]),
                                      "return": float(info["episode_return"][e]), "time": float(info["episode_time"][e]),
                                      "steps": self.steps + (t + 1) * E})
            self.obs = torch.as_tensor(obs)
            self.start = buf["done"][t].clone()
        _, last_val, _ = self.model.step(self.obs, self.state, self.start)
        buf["adv"], buf["ret"] = gae(buf["rew"], buf["val"], buf["done"], last_val, cfg.gamma, cfg.gae_lambda)
        self.steps += T * E
        return buf

    # ------------------------------------------------------------------ update
    def update(self, buf) -> dict:
        cfg = self.cfg
        T, E, L = cfg.rollout_steps, cfg.n_envs, cfg.seq_len
        n_chunk = T // L

        data = {k: sequence_chunks(v, L) for k, v in buf.items()}
        init_state = data["state"][0]
        n_seq = n_chunk * E
        stats = []
        for _ in range(cfg.epochs):
            perm = torch.randperm(n_seq)
            for mb in perm.chunk(cfg.minibatches):
                state = init_state[mb]
                logps, vals, ents = [], [], []
                for t in range(L):
                    dist, val, state = self.model.step(data["obs"][t, mb], state, data["start"][t, mb])
                    logps.append(dist.log_prob(data["act"][t, mb]).sum(-1))
                    vals.append(val)
                    ents.append(dist.entropy().sum(-1))
                logp, val, ent = torch.stack(logps), torch.stack(vals), torch.stack(ents)
                adv = data["adv"][:, mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                ratio = (logp - data["logp"][:, mb]).exp()  # eq. 7
                policy_loss = clipped_surrogate(ratio, adv, cfg.clip)  # eq. 6
                value_loss = 0.5 * (val - data["ret"][:, mb]).pow(2).mean()
                loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * ent.mean()
                self.opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
                self.opt.step()
                stats.append((policy_loss.item(), value_loss.item(), ent.mean().item(),
                              ((ratio - 1).abs() > cfg.clip).float().mean().item()))
        pl, vl, en, cf = np.mean(stats, axis=0)
        return {"policy_loss": pl, "value_loss": vl, "entropy": en, "clip_fraction": cf}

    # ------------------------------------------------------------------ loop
    def recent(self, n: int = 200) -> dict:
        return recent_episodes(self.episodes, n)

    def train(self, progress=True, checkpoint: str | Path | None = None, checkpoint_every: int = 20,
              tensorboard: str | Path | None = None) -> list[dict]:
        """Train to ``total_steps``; with ``checkpoint`` the model, its sidecar, the optimiser
        state (for ``resume``) and the history are saved every ``checkpoint_every`` updates and
        at the end (a crash loses little). ``tensorboard`` is a log directory for the curves."""
        return train_loop(self, "G-PPO", progress, checkpoint, checkpoint_every, tensorboard)

    def load_weights(self, path: str | Path) -> None:
        """Start from a trained model's weights (fine-tuning); optimiser and counters start fresh."""
        self.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))

    def resume(self, path: str | Path) -> None:
        """Continue a run saved by ``train(checkpoint=path)``: weights, optimiser, step count,
        history. The environments start fresh episodes (seeded by the step count)."""
        load_training_state(self, path)
        self.obs = torch.as_tensor(self.task.reset(seeds=self.cfg.seed * 1_000_003 + self.steps + np.arange(self.cfg.n_envs)))
        self.state = self.model.initial_state(self.cfg.n_envs)
        self.start = torch.ones(self.cfg.n_envs)

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(self.model.state_dict(), path)
        sidecar = {"algorithm": "G-PPO", "observation": "LeaderTask (31 features, see usv_formation/core/tasks.py)",
                   "action": "normalised [-1,1]^2 -> rudder +-20 deg, speed [0,5] m/s (gym_env.unit_to_command)",
                   "hidden": self.cfg.hidden, "config": asdict(self.cfg), "steps": self.steps, **(extra or {})}
        path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2))
        save_training_state(self, path)
