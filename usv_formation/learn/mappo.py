"""MAPPO and MHA-MAPPO for the followers (paper Section 3.2.2).

One actor, a GRU (hidden 128) shared by all followers, acts on each follower's own 36
observations (70 with ``features="lidar_orca_motion_fellows"``) (decentralised execution). The critic is centralised during training: it
sees every follower's observation and gives one state value per follower, either from the
concatenation of all observations (``critic="concat"``: MAPPO, Yu et al. 2021, the ablation)
or by multi-head attention over the other followers' embeddings (``critic="mha"``: eqs. 8-12,
4 heads). The value loss is clipped (eq. 13), the policy loss is PPO's clipped surrogate
per follower with an entropy bonus (eq. 15). Eq. 14's soft target belongs to the Q-critic
of Iqbal and Sha; with a state-value critic the targets are GAE returns.

The virtual leader is driven by the trained G-PPO leader (``leader="gppo"``, the shipped
model by default) or by LOS guidance (``leader="los"``), on the same batched engine.
An episode ends for all followers together (success, any collision, or time out).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..core.critic_state import critic_state_size
from ..core.gym_env import unit_to_command
from ..core.rewards import load_reward_params
from ..core.observations import follower_feature_size
from ..core.tasks import FormationTask
from ..policies.networks import GaussianGRUActor, make_critic
from .ppo_losses import clipped_surrogate, clipped_value_loss, gae, masked_imitation_loss, mean_bound_penalty
from .training import (PPOConfig, load_training_state, recent_episodes, save_training_state, sequence_chunks,
                       train_loop)


#: the weights of the masked imitation losses (one teacher at a time: they share one label buffer)
IMITATION_COEFS = ("restart_coef", "park_teacher_coef", "shield_teacher_coef")


@dataclass
class MAPPOConfig(PPOConfig):
    n_followers: int = 6
    layout: str = "ring"
    spacing: float = 20.0
    critic: str = "mha"  # "mha" (MHA-MAPPO) or "concat" (MAPPO)
    heads: int = 4  # Table 1
    leader: str = "gppo"  # "gppo" (trained leader) or "los"
    leader_model: str = ""  # empty: the shipped gppo_leader.pt
    n_envs: int = 64
    value_clip: float = 0.2  # eq. 13's epsilon (on scaled returns)
    total_steps: int = 1_000_000  # environment steps (each moves every follower once)
    # eq. 22 as printed pays less the closer the obstacle (see core/rewards.py); train with the
    # penalty that grows as it closes in, as the text describes
    reward_overrides: dict = field(default_factory=lambda: {"proximity_form": "shaped"})
    pretrain_iterations: int = 4  # DAgger iterations imitating the teacher before MAPPO (0: from scratch)
    teacher: str = "forca"  # the DAgger teacher (learn.imitation.TEACHERS): F-ORCA, or our model-predictive follower
    pretrain_steps: int = 128  # environment steps per DAgger iteration
    init_log_std: float = -1.0  # exploration noise of the actor at the start of MAPPO
    features: str = "lidar_orca"  # the actor's feature set (core.observations.FOLLOWER_FEATURE_SETS)
    # what the centralised critic sees per follower: "observations" (the followers' observations,
    # as before) or "true_state" (ours: those and the nearest circles' true motion, core.critic_state)
    critic_inputs: str = "observations"
    static_fraction: float = 0.0  # share of random-arena obstacles that lie still (core.scenario.RandomArena)
    gather_fraction: float = 0.0  # share of random-arena episodes that are gatherings (core.scenario.RandomArena)
    # an episode cut by the time limit is not an end of the task: bootstrap its last reward with
    # gamma V(final observation) (Pardo et al. 2018) instead of counting the cut as an end (False: as before)
    bootstrap_timeouts: bool = False
    # training only: the formation must hold this long before an episode ends as a success (0:
    # the moment it forms, as in evaluation); without it nothing after the end is ever trained
    success_hold_s: float = 0.0
    # training only (core.tasks.FormationTask): a gathering succeeds only once every follower is
    # parked, within park_error m of its place and below park_speed m/s (0: within d_e^2, as evaluation)
    park_error: float = 0.0
    park_speed: float = 0.2
    # training only: the random arena's episodes end on the park as well, once the leader is home
    # (core.tasks.FormationTask's park_at_goal; needs park_error > 0)
    park_at_goal: bool = False
    # ours (0: off, the paper's loss): weight of ppo_losses.mean_bound_penalty, which keeps the
    # actor's Gaussian mean near the action box so that its samples still explore where it sits
    # at a bound (a follower stopped out of place, its speed mean below the box)
    mean_bound_coef: float = 0.0
    # with --init: the actor's log standard deviation is set to this instead of the model's (None:
    # the model's); a finished model's std (0.1 in the unit box) explores too little to leave a habit
    reset_log_std: float | None = None
    # ours (0: off, the paper's loss): weight of an imitation loss toward learn.imitation.RestartTeacher's
    # labels (the MPC's) on the states where a follower stands still out of its place while the
    # leader is stopped; the loss is the mean over those states only
    restart_coef: float = 0.0
    restart_label: str = "law"  # RestartTeacher's labels: "law" (the MPC's nominal law) or "mpc" (its plan)
    restart_until_formed: bool = False  # RestartTeacher's until_formed: label the whole way back, not the stop only
    # ours (0: off): weight of an imitation loss toward learn.imitation.ParkTeacher's labels, the
    # actions of the follower model park_teacher (a path, or "law": the MPC's nominal law) where the leader holds station and a
    # follower is within park_teacher_radius m of its place; excludes restart_coef (one label buffer)
    park_teacher: str = ""
    park_teacher_coef: float = 0.0
    park_teacher_radius: float = 10.0
    park_teacher_clearance: float = 0.0  # label only where the nearest lidar return is this far (0: everywhere)
    # ours (0: off): weight of an imitation loss toward learn.imitation.ShieldTeacher's speed labels (from
    # the true states, like the rewards), on the states where a follower's straight run at its speed
    # would hit an obstacle circle within shield_horizon s; excludes restart_coef and park_teacher_coef
    shield_teacher_coef: float = 0.0
    shield_horizon: float = 5.0

    def validate(self) -> None:
        super().validate()
        critic_state_size(self.critic_inputs)  # raises on a name it does not know
        if self.critic not in ("mha", "concat"):
            raise ValueError(f"critic must be 'mha' or 'concat', got {self.critic!r}")
        if self.leader not in ("gppo", "los"):
            raise ValueError(f"leader must be 'gppo' or 'los', got {self.leader!r}")
        if self.n_followers < 2:
            raise ValueError(f"n_followers must be >= 2 (a centralised critic over one follower is PPO), got {self.n_followers}")
        follower_feature_size(self.features)
        if not (math.isfinite(self.success_hold_s) and self.success_hold_s >= 0.0):  # as FormationTask checks it
            raise ValueError(f"success_hold_s must be a finite number >= 0 s, got {self.success_hold_s!r}")
        for name in ("park_error", "park_speed", "mean_bound_coef", "restart_coef", "park_teacher_coef",
                     "shield_teacher_coef"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.reset_log_std is not None and not (math.isfinite(self.reset_log_std) and -5.0 <= self.reset_log_std <= 1.0):
            raise ValueError(f"reset_log_std must be a number in [-5, 1] (a standard deviation of 0.007-2.7 in the "
                             f"unit action box), got {self.reset_log_std!r}")
        if not (math.isfinite(self.park_teacher_radius) and self.park_teacher_radius > 0.0):
            raise ValueError(f"park_teacher_radius must be a finite number > 0 m, got {self.park_teacher_radius!r}")
        if not (math.isfinite(self.park_teacher_clearance) and self.park_teacher_clearance >= 0.0):
            raise ValueError(f"park_teacher_clearance must be a finite number >= 0 m, got {self.park_teacher_clearance!r}")
        if self.park_teacher_coef > 0 and not self.park_teacher:
            raise ValueError(f"park_teacher_coef {self.park_teacher_coef!r} needs park_teacher (a follower model's path)")
        teachers = [f"{name} ({getattr(self, name)!r})" for name in IMITATION_COEFS if getattr(self, name) > 0]
        if len(teachers) > 1:
            raise ValueError(f"{' and '.join(teachers)} exclude each other: they label the same imitation buffer")
        if not (math.isfinite(self.shield_horizon) and self.shield_horizon > 0.0):
            raise ValueError(f"shield_horizon must be a finite number > 0 s, got {self.shield_horizon!r}")
        if self.park_at_goal and not self.park_error > 0:
            raise ValueError(f"park_at_goal needs park_error > 0 (the park it ends on), got {self.park_error!r}")
        if not (0.0 <= self.static_fraction <= 1.0):
            raise ValueError(f"static_fraction must be in [0, 1], got {self.static_fraction!r}")
        if not (0.0 <= self.gather_fraction <= 1.0):
            raise ValueError(f"gather_fraction must be in [0, 1], got {self.gather_fraction!r}")
        from .imitation import TEACHERS, RestartTeacher

        if self.restart_label not in RestartTeacher.LABELS:
            raise ValueError(f"restart_label must be one of {list(RestartTeacher.LABELS)}, got {self.restart_label!r}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"teacher must be one of {list(TEACHERS)}, got {self.teacher!r}")
        if self.pretrain_iterations < 0 or self.pretrain_steps < 1:
            raise ValueError(f"pretrain_iterations must be >= 0 and pretrain_steps >= 1, got "
                             f"{self.pretrain_iterations} and {self.pretrain_steps}")

    @property
    def algorithm(self) -> str:
        return "MHA-MAPPO" if self.critic == "mha" else "MAPPO"


def formation_overrides(cfg) -> dict:
    out = {"n_dynamic_obstacles": cfg.n_dynamic_obstacles,
           "formation": {"layout": cfg.layout, "n_followers": cfg.n_followers, "spacing": cfg.spacing}}
    if getattr(cfg, "gather_fraction", 0.0) > 0:  # training only; evaluation draws the arena as shipped
        out["gather_fraction"] = float(cfg.gather_fraction)
    if getattr(cfg, "static_fraction", 0.0) > 0:  # training only, likewise
        out["static_fraction"] = float(cfg.static_fraction)
    out.update(getattr(cfg, "arena_overrides", None) or {})  # scenario keys an evaluation replaces (evaluate_followers' arena)
    return out


def make_formation_task(cfg, n_envs: int, seed: int, auto_reset: bool = True, observations: bool = True,
                        disturbance: str | None = None) -> FormationTask:
    _, fp = load_reward_params()
    fp = replace(fp, **cfg.reward_overrides)
    task = FormationTask(cfg.scenario, n_envs, seed=seed, reward_params=fp, auto_reset=auto_reset,
                         critic_state=getattr(cfg, "critic_inputs", "observations") == "true_state",
                         overrides=formation_overrides(cfg), observations=observations, disturbance=disturbance,
                         features=getattr(cfg, "features", "lidar_orca"),
                         success_hold_s=getattr(cfg, "success_hold_s", 0.0),
                         park_error=getattr(cfg, "park_error", None), park_speed=getattr(cfg, "park_speed", None),
                         park_at_goal=getattr(cfg, "park_at_goal", False))
    if cfg.leader == "gppo":  # the trained leader driving the virtual leader (policies.leaders: speed, slow-down, hold)
        from ..policies import LeaderContext
        from ..policies.engine import EngineLeader
        from ..policies.leaders import GPPOPolicy

        w = task.world
        task.leader = EngineLeader(GPPOPolicy(LeaderContext.from_world(w), w.n_envs, model=cfg.leader_model or ""), w)
    return task


class FollowersModel(nn.Module):
    """Shared actor + centralised critic; the state_dict holds ``actor.*`` and ``critic.*``."""

    def __init__(self, n_agents: int, critic: str, hidden: int = 128, heads: int = 4, n_obs: int = 36,
                 n_critic_extra: int = 0):
        super().__init__()
        self.actor = GaussianGRUActor(n_obs, 2, hidden)
        # the critic's per-follower input: the observation, then n_critic_extra true-state features
        self.critic = make_critic(critic, n_obs + n_critic_extra, n_agents, hidden, heads)


def widen_inputs(weight: torch.Tensor, old_dim: int, new_dim: int, blocks: int = 1) -> torch.Tensor:
    """A first layer's weight (out, blocks * old_dim) re-laid for inputs of ``new_dim`` features a
    block, the old features first in each block and the added ones weighted zero: the layer then
    computes on the wider input exactly what it computed on the old one, and training is free to
    grow the new columns. ``blocks`` > 1 for the concatenating critic's [o_i, o_1..o_N] input."""
    if weight.shape[1] != blocks * old_dim or new_dim < old_dim:
        raise ValueError(f"cannot widen a layer of {weight.shape[1]} inputs ({blocks} x {old_dim}) to "
                         f"{blocks} x {new_dim}")
    out = weight.new_zeros(weight.shape[0], blocks * new_dim)
    for b in range(blocks):
        out[:, b * new_dim:b * new_dim + old_dim] = weight[:, b * old_dim:(b + 1) * old_dim]
    return out


class MAPPOTrainer:
    def __init__(self, cfg: MAPPOConfig):
        cfg.validate()
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        self.task = make_formation_task(cfg, cfg.n_envs, cfg.seed)
        self.N = cfg.n_followers
        self.n_obs = self.task.observation_size
        self.n_critic_extra = critic_state_size(cfg.critic_inputs)
        self.model = FollowersModel(self.N, cfg.critic, cfg.hidden, cfg.heads, self.n_obs, self.n_critic_extra)
        with torch.no_grad():
            self.model.actor.log_std.fill_(cfg.init_log_std)
        self.pretrain_losses: list[float] = []
        self.opt = torch.optim.Adam([{"params": self.model.actor.parameters(), "lr": cfg.actor_lr},
                                     {"params": self.model.critic.parameters(), "lr": cfg.critic_lr}], eps=1e-5)
        self.imitation_teacher = None  # RestartTeacher, ParkTeacher or ShieldTeacher: the masked imitation loss's labels
        if cfg.restart_coef > 0:
            from .imitation import RestartTeacher

            self.imitation_teacher = RestartTeacher(self.task.world, max_error=self.task.rp.max_error,
                                                  rudder_limit=self.task.rudder_limit, speed_limit=self.task.speed_limit,
                                                  label=cfg.restart_label, until_formed=cfg.restart_until_formed)
        elif cfg.park_teacher_coef > 0:
            from .imitation import ParkTeacher

            self.imitation_teacher = ParkTeacher(self.task.world, cfg.park_teacher, cfg.features, cfg.park_teacher_radius,
                                               rudder_limit=self.task.rudder_limit, speed_limit=self.task.speed_limit,
                                               clearance=cfg.park_teacher_clearance)
        elif cfg.shield_teacher_coef > 0:
            from .imitation import ShieldTeacher

            self.imitation_teacher = ShieldTeacher(self.task.world, horizon=cfg.shield_horizon,
                                                   speed_limit=self.task.speed_limit)
        self.obs = torch.as_tensor(self.task.reset())
        self.cobs = self._critic_state()
        self.h = self.model.actor.initial_state(cfg.n_envs * self.N)
        self.start = torch.ones(cfg.n_envs)
        self.steps = 0
        self.episodes: list[dict] = []
        self.history: list[dict] = []

    def load_init(self, state: dict, features: str = "lidar_orca") -> list[str]:
        """Start from a follower checkpoint's ``state`` (``--init``), trained on the feature set
        ``features``; returns what was loaded. The actor is shared and independent of the number
        of followers, so it always loads; the critic loads too where it fits (same kind and
        followers), so a fine-tune starts from the model's values. A checkpoint on a feature set
        that this one extends (``lidar_orca`` under ``lidar_orca_motion_fellows``: the 36 come
        first) has its input layers widened with zero weights (:func:`widen_inputs`), so the
        model starts out acting exactly as the checkpoint did."""
        old_dim, new_dim = follower_feature_size(features), self.n_obs
        if old_dim != new_dim and not (features == "lidar_orca" and self.cfg.features == "lidar_orca_motion_fellows"):
            raise ValueError(f"--init: a model on the feature set {features!r} ({old_dim}) cannot start a "
                             f"training on {self.cfg.features!r} ({new_dim})")
        loaded = self.load_widened(state, old_dim)
        if self.cfg.reset_log_std is not None:
            with torch.no_grad():
                self.model.actor.log_std.fill_(self.cfg.reset_log_std)
            loaded.append(f"log std reset to {self.cfg.reset_log_std:g}")
        return loaded

    def load_widened(self, state: dict, old_dim: int) -> list[str]:
        """Start from a follower checkpoint's ``state`` whose observation is the first ``old_dim``
        of this trainer's (no check of what the added ones mean: :meth:`load_init` makes that for
        ``--init``); returns what was loaded. Input layers are widened with zero weights
        (:func:`widen_inputs`), the critic loads where it then fits, and the DAgger warm start is
        switched off: a fine-tune must not imitate a teacher over the loaded weights."""
        new_dim = self.n_obs
        actor = {k[6:]: v for k, v in state.items() if k.startswith("actor.")}
        critic = {k[7:]: v for k, v in state.items() if k.startswith("critic.")}
        loaded = ["actor"]
        if old_dim != new_dim:
            key = "trunk.encoder.0.weight"
            actor[key] = widen_inputs(actor[key], old_dim, new_dim)
            self._widen_critic(critic, old_dim, new_dim)
            loaded.append(f"input layers widened {old_dim} -> {new_dim}")
        self.model.actor.load_state_dict(actor)
        # a critic of observations only starts the true-state one: its new columns weighted 0
        if self.n_critic_extra and self._widen_critic(critic, self.n_obs, self.n_obs + self.n_critic_extra):
            loaded.append(f"critic input widened {self.n_obs} -> {self.n_obs + self.n_critic_extra} (true state)")
        own = self.model.critic.state_dict()
        if critic.keys() == own.keys() and all(critic[k].shape == own[k].shape for k in own):
            self.model.critic.load_state_dict(critic)
            loaded.append("critic")
        self.cfg.pretrain_iterations = 0
        return loaded

    def _widen_critic(self, critic: dict, old_dim: int, new_dim: int) -> bool:
        """Widen the first layer of a critic's ``state`` (the MHA's embedding or the concatenating
        critic's [o_i, o_1..o_N] layer) from ``old_dim`` to ``new_dim`` inputs a follower, in place,
        where it has ``old_dim``; True if it did."""
        first = {"embed.0.weight": 1, "net.0.weight": self.N + 1}  # the MHA and the concatenating critic
        widened = False
        for key, blocks in first.items():
            if key in critic and critic[key].shape[1] == blocks * old_dim:
                critic[key] = widen_inputs(critic[key], old_dim, new_dim, blocks)
                widened = True
        return widened

    def _critic_state(self) -> torch.Tensor:
        """(E, N, extra) true-state critic features of the task's present state (empty without them)."""
        if not self.n_critic_extra:
            return torch.zeros(self.cfg.n_envs, self.N, 0)
        return torch.as_tensor(self.task.critic_state())

    def value(self, obs: torch.Tensor, cobs: torch.Tensor | None) -> torch.Tensor:
        """The centralised critic's V_i from the observations (..., N, n_obs) and the true-state features."""
        if not self.n_critic_extra:  # cobs may be None (trainer_node's rollouts over topics carry no true state)
            return self.model.critic(obs)
        return self.model.critic(torch.cat([obs, cobs], dim=-1))

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def collect(self):
        cfg, T, E, N, H = self.cfg, self.cfg.rollout_steps, self.cfg.n_envs, self.N, self.cfg.hidden
        buf = {"obs": torch.zeros(T, E, N, self.n_obs), "act": torch.zeros(T, E, N, 2), "logp": torch.zeros(T, E, N),
               "val": torch.zeros(T, E, N), "rew": torch.zeros(T, E, N), "done": torch.zeros(T, E),
               "start": torch.zeros(T, E), "h": torch.zeros(T, E, N, H), "cobs": torch.zeros(T, E, N, self.n_critic_extra)}
        teacher = self.imitation_teacher
        if teacher is not None:
            buf["stuck"], buf["label"] = torch.zeros(T, E, N), torch.zeros(T, E, N, 2)
        for t in range(T):
            buf["h"][t] = self.h.view(E, N, H)
            buf["start"][t] = self.start
            if teacher is not None:  # the world is in the state self.obs observes
                stuck, label = teacher.labels(self.task.world, new_episode=self.start.numpy() > 0, obs=self.obs.numpy())
                buf["stuck"][t], buf["label"][t] = torch.as_tensor(stuck, dtype=torch.float32), torch.as_tensor(label)
            dist, self.h = self.model.actor.step(self.obs.view(E * N, -1), self.h, self.start.repeat_interleave(N))
            act = dist.sample()
            val = self.value(self.obs, self.cobs)
            cmd = unit_to_command(act.clamp(-1.0, 1.0).numpy().reshape(E, N, 2), self.task.rudder_limit, self.task.speed_limit)
            obs, rew, term, trunc, info = self.task.step(cmd)
            done = term | trunc
            buf["obs"][t], buf["act"][t], buf["cobs"][t] = self.obs, act.view(E, N, 2), self.cobs
            buf["logp"][t], buf["val"][t] = dist.log_prob(act).sum(-1).view(E, N), val
            buf["rew"][t] = torch.as_tensor(rew * cfg.reward_scale, dtype=torch.float32)
            cut = trunc & ~term
            if cfg.bootstrap_timeouts and cut.any():
                final = torch.as_tensor(info["final_observation"][cut])
                final_c = torch.as_tensor(info["final_critic_state"][cut]) if self.n_critic_extra else None
                buf["rew"][t, torch.as_tensor(cut)] += cfg.gamma * self.value(final, final_c)
            buf["done"][t] = torch.as_tensor(done, dtype=torch.float32)
            for e in np.flatnonzero(done):
                self.episodes.append({"success": bool(info["success"][e]), "collision": bool(info["collision"][e]),
                                      "return": float(np.mean(info["episode_return"][e])),
                                      "time": float(info["episode_time"][e]), "steps": self.steps + (t + 1) * E})
            self.obs = torch.as_tensor(obs)
            self.cobs = self._critic_state()
            self.start = buf["done"][t].clone()
        last_val = self.value(self.obs, self.cobs)
        buf["adv"], buf["ret"] = gae(buf["rew"], buf["val"], buf["done"], last_val, cfg.gamma, cfg.gae_lambda)
        self.steps += T * E
        return buf

    # ------------------------------------------------------------------ update
    def update(self, buf) -> dict:
        cfg = self.cfg
        T, E, L, N = cfg.rollout_steps, cfg.n_envs, cfg.seq_len, self.N
        n_chunk = T // L

        data = {k: sequence_chunks(v, L) for k, v in buf.items()}
        n_seq = n_chunk * E
        stats, restarts = [], []
        teacher = self.imitation_teacher
        imitation_coef = max(getattr(cfg, name) for name in IMITATION_COEFS)  # at most one is set (validate)
        dim_weights = None if teacher is None or teacher.dim_weights is None else torch.tensor(teacher.dim_weights)
        for _ in range(cfg.epochs):
            perm = torch.randperm(n_seq)
            for mb in perm.chunk(cfg.minibatches):
                B = mb.numel()
                h = data["h"][0, mb].reshape(B * N, -1)
                logps, ents, mus = [], [], []
                for t in range(L):
                    dist, h = self.model.actor.step(data["obs"][t, mb].reshape(B * N, -1), h,
                                                    data["start"][t, mb].repeat_interleave(N))
                    logps.append(dist.log_prob(data["act"][t, mb].reshape(B * N, 2)).sum(-1).view(B, N))
                    ents.append(dist.entropy().sum(-1))
                    mus.append(dist.loc)
                logp, ent = torch.stack(logps), torch.stack(ents)
                cobs = data["cobs"][:, mb].reshape(L * B, N, -1) if self.n_critic_extra else None
                val = self.value(data["obs"][:, mb].reshape(L * B, N, -1), cobs).view(L, B, N)
                adv = data["adv"][:, mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                ratio = (logp - data["logp"][:, mb]).exp()
                policy_loss = clipped_surrogate(ratio, adv, cfg.clip)  # eq. 15
                value_loss = clipped_value_loss(val, data["val"][:, mb], data["ret"][:, mb], cfg.value_clip)  # eq. 13
                loss = policy_loss + value_loss - cfg.entropy_coef * ent.mean()
                if cfg.mean_bound_coef:
                    loss = loss + cfg.mean_bound_coef * mean_bound_penalty(torch.stack(mus))
                if imitation_coef:
                    restart = masked_imitation_loss(torch.stack(mus).view(L, B, N, 2), data["label"][:, mb],
                                                    data["stuck"][:, mb], dim_weights)
                    loss = loss + imitation_coef * restart
                    restarts.append(restart.item())
                self.opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.model.parameters(), cfg.max_grad_norm)
                self.opt.step()
                stats.append((policy_loss.item(), value_loss.item(), ent.mean().item(),
                              ((ratio - 1).abs() > cfg.clip).float().mean().item()))
        pl, vl, en, cf = np.mean(stats, axis=0)
        out = {"policy_loss": pl, "value_loss": vl, "entropy": en, "clip_fraction": cf}
        if restarts:  # how far the actor is from the teacher's labels, and how often the teacher labelled
            loss_name, fraction_name = teacher.stat_names
            out[loss_name] = float(np.mean(restarts))
            out[fraction_name] = float(buf["stuck"].mean())
        return out

    # ------------------------------------------------------------------ loop
    def recent(self, n: int = 200) -> dict:
        return recent_episodes(self.episodes, n)

    def pretrain(self, progress: bool = True) -> None:
        """DAgger from the teacher (``learn.imitation``), once, before the first MAPPO update."""
        from .imitation import dagger

        if self.cfg.pretrain_iterations > 0 and self.steps == 0 and not self.pretrain_losses:
            self.pretrain_losses = dagger(self, self.cfg.pretrain_iterations, self.cfg.pretrain_steps,
                                          progress=progress, teacher=self.cfg.teacher)

    def train(self, progress=True, checkpoint: str | Path | None = None, checkpoint_every: int = 20,
              tensorboard: str | Path | None = None) -> list[dict]:
        self.pretrain(progress)
        return train_loop(self, self.cfg.algorithm, progress, checkpoint, checkpoint_every, tensorboard)

    def resume(self, path: str | Path) -> None:
        load_training_state(self, path)
        cfg = self.cfg
        self.obs = torch.as_tensor(self.task.reset(seeds=cfg.seed * 1_000_003 + self.steps + np.arange(cfg.n_envs)))
        self.cobs = self._critic_state()
        self.h = self.model.actor.initial_state(cfg.n_envs * self.N)
        self.start = torch.ones(cfg.n_envs)

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(self.model.state_dict(), path)
        sidecar = {"algorithm": self.cfg.algorithm,
                   "observation": f"FormationTask, per follower ({self.n_obs} features, the set {self.cfg.features!r}, see "
                                  "usv_formation/core/observations.py)",
                   "action": "normalised [-1,1]^2 -> rudder +-20 deg, speed [0,5] m/s (gym_env.unit_to_command)",
                   "hidden": self.cfg.hidden, "config": asdict(self.cfg), "steps": self.steps,
                   "pretrain_mse": self.pretrain_losses, **(extra or {})}
        path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2, default=str))
        save_training_state(self, path)
