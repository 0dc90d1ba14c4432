"""What every trainer here shares: the training loop with its progress bar, TensorBoard
curves, periodic checkpoints, and saving / resuming the optimiser state.

A trainer provides ``cfg.total_steps``, ``cfg.rollout_steps``, ``cfg.n_envs``, ``steps``,
``history``, ``episodes``, ``collect()``, ``update(buf)``, ``recent()``, ``save(path, extra)``,
``model`` and ``opt``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch


@dataclass
class PPOConfig:
    """What G-PPO and (MHA-)MAPPO share: the arena, the rollout shape and PPO's constants
    (Table 1's learning rates, discount and GRU size). Rewards are multiplied by
    ``reward_scale`` for learning (returns are reported unscaled)."""

    scenario: str = "random_arena"
    n_dynamic_obstacles: int = 10
    n_envs: int = 128
    rollout_steps: int = 64
    seq_len: int = 16
    epochs: int = 4
    minibatches: int = 4
    actor_lr: float = 3e-4  # Table 1
    critic_lr: float = 3e-4  # Table 1
    gamma: float = 0.95  # Table 1
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.0  # eq. 15's alpha
    max_grad_norm: float = 0.5
    hidden: int = 128  # Table 1
    reward_scale: float = 0.01
    total_steps: int = 2_000_000  # environment steps
    seed: int = 0
    # "linear": both learning rates fall linearly from actor_lr / critic_lr to 0 at total_steps
    lr_schedule: str = "constant"

    def validate(self) -> None:
        if self.rollout_steps % self.seq_len:
            raise ValueError(f"rollout_steps ({self.rollout_steps}) must be a multiple of seq_len ({self.seq_len})")
        n_seq = self.n_envs * self.rollout_steps // self.seq_len
        if n_seq % self.minibatches:
            raise ValueError(f"minibatches ({self.minibatches}) must divide the {n_seq} sequences per rollout")
        if not 1 <= self.n_dynamic_obstacles <= 10:
            raise ValueError(f"n_dynamic_obstacles must be in 1..10, got {self.n_dynamic_obstacles}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {list(LR_SCHEDULES)}, got {self.lr_schedule!r}")


LR_SCHEDULES = ("constant", "linear")


def scheduled_lr(base_lr: float, schedule: str, steps: int, total_steps: int) -> float:
    """The learning rate after ``steps`` of ``total_steps``: ``base_lr`` throughout (constant) or
    ``base_lr * (1 - steps / total_steps)`` (linear, 0 at the end; the usual PPO annealing)."""
    if schedule == "constant":
        return base_lr
    return base_lr * max(0.0, 1.0 - steps / total_steps)


def apply_lr_schedule(trainer) -> None:
    """Set the optimiser's two groups (actor, critic) to the schedule's rate at ``trainer.steps``."""
    cfg = trainer.cfg
    for group, base in zip(trainer.opt.param_groups, (cfg.actor_lr, cfg.critic_lr)):
        group["lr"] = scheduled_lr(base, cfg.lr_schedule, trainer.steps, cfg.total_steps)


def sequence_chunks(x: torch.Tensor, seq_len: int) -> torch.Tensor:
    """A rollout (T, E, ...) cut into chunks of ``seq_len`` consecutive steps for recurrent
    minibatches: (seq_len, T // seq_len * E, ...), chunk c of environment e at column c * E + e."""
    T, E = x.shape[0], x.shape[1]
    n_chunk = T // seq_len
    x = x.reshape((n_chunk, seq_len, E) + x.shape[2:])
    return x.transpose(0, 1).reshape((seq_len, n_chunk * E) + x.shape[3:])


def recent_episodes(episodes: list[dict], n: int = 200) -> dict:
    """Success, collision rate, return and navigation time (successes only) of the last ``n`` episodes."""
    ep = episodes[-n:]
    if not ep:
        return {"episodes": 0, "success_rate": float("nan"), "return": float("nan")}
    return {"episodes": len(episodes), "success_rate": float(np.mean([e["success"] for e in ep])),
            "collision_rate": float(np.mean([e["collision"] for e in ep])),
            "return": float(np.mean([e["return"] for e in ep])),
            "time": float(np.mean([e["time"] for e in ep if e["success"]] or [math.nan]))}


def training_state_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".train_state.pt")


def save_training_state(trainer, path: str | Path) -> None:
    """Optimiser, counters and torch RNG next to the checkpoint, so ``resume`` continues the run."""
    torch.save({"optimizer": trainer.opt.state_dict(), "steps": trainer.steps, "history": trainer.history,
                "episodes": trainer.episodes, "torch_rng": torch.get_rng_state()},
               training_state_path(path))


def load_training_state(trainer, path: str | Path) -> None:
    path = Path(path)
    state_file = training_state_path(path)
    if not state_file.exists():
        raise FileNotFoundError(f"cannot resume from {path}: {state_file} (optimiser state) is missing; "
                                "use the weights as a starting point instead (--init)")
    trainer.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    st = torch.load(state_file, map_location="cpu", weights_only=False)
    trainer.opt.load_state_dict(st["optimizer"])
    # the learning rates are the config's (so a resumed run can change them), not the saved ones
    for group, lr in zip(trainer.opt.param_groups, (trainer.cfg.actor_lr, trainer.cfg.critic_lr)):
        group["lr"] = lr
    trainer.steps = int(st["steps"])
    trainer.history = list(st["history"])
    trainer.episodes = list(st["episodes"])
    torch.set_rng_state(st["torch_rng"])


def train_loop(trainer, name: str, progress: bool, checkpoint, checkpoint_every: int, tensorboard) -> list[dict]:
    from tqdm import tqdm

    cfg = trainer.cfg
    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(tensorboard))
    t0 = time.time() - (trainer.history[-1]["wall_s"] if trainer.history else 0.0)
    bar = tqdm(total=cfg.total_steps, initial=trainer.steps, unit="step", disable=not progress, smoothing=0.1, desc=name)
    try:
        while trainer.steps < cfg.total_steps:
            apply_lr_schedule(trainer)  # set from the step count, so a resumed run continues the schedule
            buf = trainer.collect()
            stats = trainer.update(buf)
            rec = trainer.recent()
            row = {"steps": trainer.steps, "wall_s": time.time() - t0, "obstacles": cfg.n_dynamic_obstacles,
                   "actor_lr": trainer.opt.param_groups[0]["lr"], **rec, **stats}
            trainer.history.append(row)
            bar.update(cfg.rollout_steps * cfg.n_envs)
            bar.set_postfix(ep=rec["episodes"], success=f"{rec['success_rate']:.2f}", ret=f"{rec['return']:.0f}")
            if writer:
                for k, v in row.items():
                    if k != "steps" and isinstance(v, (int, float)) and v == v:
                        writer.add_scalar(("train/" if k in rec else "loss/") + k, v, trainer.steps)
            last = trainer.steps >= cfg.total_steps
            if checkpoint and (len(trainer.history) % checkpoint_every == 0 or last):
                trainer.save(checkpoint, {"train_wall_s": row["wall_s"],
                                          "training_success_rate_last_200": rec["success_rate"]})
                Path(checkpoint).with_suffix(".history.json").write_text(json.dumps(trainer.history, default=float))
    finally:
        bar.close()
        if writer:
            writer.close()
    return trainer.history
