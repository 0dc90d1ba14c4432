"""Trained policies loaded from a checkpoint (state_dict + JSON sidecar), acting
deterministically (the Gaussian's mean), batched, with their GRU memory carried between
steps and cleared where an episode starts.

- ``GPPOLeaderNet``: the leader on the leader task's observations (the leader policy
  ``gppo`` of :mod:`usv_formation.policies.leaders` drives it, in the engine and in the node).
- ``FollowerActorNet``: the followers' shared MAPPO / MHA-MAPPO actor on (E, N, 36) observations.
- ``SB3LeaderNet``: a SAC / DDPG leader (stable-baselines3 zip) on the leader task's observations.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..core.gym_env import unit_to_command
from ..core.observations import LEADER_OBS, follower_feature_size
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


def sidecar_features(meta: dict) -> str:
    """The follower feature set a checkpoint's sidecar names (its training config); ``lidar_orca``
    for sidecars written before there was a choice."""
    return str((meta.get("config") or {}).get("features", "lidar_orca"))


def shipped_model(name: str) -> Path:
    """Path of a model shipped in ``usv_formation/models`` (e.g. 'gppo_leader.pt')."""
    return MODELS_DIR / name


def shipped_follower_model(n_followers: int, algorithm: str = "mha_mappo") -> Path:
    return MODELS_DIR / f"{algorithm}_{n_followers}_followers.pt"


# Inference runs in float64 (the weights trained in float32, cast once): a float32 matrix product
# rounds differently for different batch sizes (measured: 4.8e-7 between a batch of 6 followers
# and 6 batches of 1), and through a GRU's memory and the vessels' dynamics such a difference
# grew to a different episode outcome (seed 5006: a timeout in-process, a collision over DDS,
# where each node runs a batch of 1). In float64 the batch difference is ~1e-15 and the 36
# float32 features absorb it, so a seed ends the same way in-process and in the nodes.
INFERENCE_DTYPE = torch.float64


class GPPOLeaderNet:
    """A trained G-PPO leader acting deterministically, batched over ``n_envs`` (float64 inference)."""

    def __init__(self, path: str | Path, n_envs: int):
        meta = read_sidecar(path)
        self.meta = meta
        self.model = GRUActorCritic(LEADER_OBS, 2, int(meta.get("hidden", 128)))
        self.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        self.model.eval()
        self.model.to(INFERENCE_DTYPE)
        self.state = self.model.initial_state(n_envs).to(INFERENCE_DTYPE)
        self.start = torch.ones(n_envs, dtype=INFERENCE_DTYPE)

    def reset(self, env_mask=None) -> None:
        if env_mask is None:
            self.start[:] = 1.0
        else:
            self.start[torch.as_tensor(np.asarray(env_mask, dtype=bool))] = 1.0

    @torch.no_grad()
    def act_unit(self, obs: np.ndarray) -> np.ndarray:
        """Normalised action in [-1, 1]^2 per environment."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32), dtype=INFERENCE_DTYPE)
        a, self.state = self.model.act_deterministic(x, self.state, self.start)
        self.start = torch.zeros_like(self.start)
        return a.numpy()

    def __call__(self, task, obs: np.ndarray) -> np.ndarray:
        return unit_to_command(self.act_unit(obs), task.rudder_limit, task.speed_limit)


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
    """The followers' shared actor from a MAPPO or MHA-MAPPO checkpoint, for ``n_envs`` x N followers
    (float64 inference, see ``INFERENCE_DTYPE``)."""

    def __init__(self, path: str | Path, n_envs: int, n_followers: int | None = None):
        meta = read_sidecar(path)
        self.meta = meta
        self.n_followers = int(n_followers if n_followers is not None else meta["config"]["n_followers"])
        self.features = sidecar_features(meta)
        self.n_obs = follower_feature_size(self.features)
        self.actor = GaussianGRUActor(self.n_obs, 2, int(meta.get("hidden", 128)))
        state = torch.load(path, map_location="cpu", weights_only=True)
        self.actor.load_state_dict({k[len("actor."):]: v for k, v in state.items() if k.startswith("actor.")})
        self.actor.eval()
        self.actor.to(INFERENCE_DTYPE)
        self.n_envs = n_envs
        self.h = self.actor.initial_state(n_envs * self.n_followers).to(INFERENCE_DTYPE)
        self.start = torch.ones(n_envs * self.n_followers, dtype=INFERENCE_DTYPE)
        # a diagnostic's draw from the actor's own Gaussian (bench/policy_noise_ceiling.py): None, as in
        # evaluate and the nodes, acts on the mean; a generator samples mean + noise_scale x std, clamped
        self.sampler: torch.Generator | None = None
        self.noise_scale = 1.0

    def reset(self, env_mask=None) -> None:
        if env_mask is None:
            self.start[:] = 1.0
        else:
            m = torch.as_tensor(np.repeat(np.asarray(env_mask, dtype=bool), self.n_followers))
            self.start[m] = 1.0

    @torch.no_grad()
    def act_unit(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` (E, N, 36 or 70: the checkpoint's feature set) -> normalised actions (E, N, 2)."""
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32).reshape(-1, self.n_obs), dtype=INFERENCE_DTYPE)
        if self.sampler is None:
            a, self.h = self.actor.act_deterministic(o, self.h, self.start)
        else:
            dist, self.h = self.actor.step(o, self.h, self.start)
            noise = torch.randn(dist.mean.shape, generator=self.sampler, dtype=dist.mean.dtype)
            a = (dist.mean + self.noise_scale * dist.stddev * noise).clamp(-1.0, 1.0)
        self.start = torch.zeros_like(self.start)
        return a.numpy().reshape(self.n_envs, self.n_followers, 2)

    def __call__(self, task, obs: np.ndarray) -> np.ndarray:
        return unit_to_command(self.act_unit(obs), task.rudder_limit, task.speed_limit)
