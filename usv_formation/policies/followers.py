"""The learned followers: MHA-MAPPO's and MAPPO's shared actor acting on each follower's own senses.

Decentralised execution: each follower's GRU actor sees only the features that
:class:`usv_formation.core.observations.FollowerObservation` builds from its senses, in the set
its checkpoint was trained on: 36 (own odometry, lidar and actual rudder, the leader's odometry;
ORCA's v_new from the own lidar), or 70 (those, each beam's range rate against the previous
scan, and the two nearest fellows' shared states; such a model ``needs_fellows``).
The centralised critic is for training only and is not loaded. Deterministic (the Gaussian's
mean); the GRU memory is carried between steps and cleared per episode by :meth:`reset`.
Actions map to rudder +-20 deg and speed [0, 5] m/s.

The two names differ only in the checkpoint they load by default
(``usv_formation/models/<algorithm>_<F>_followers.pt`` for a formation of F followers): the
actor network is the same.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.gym_env import unit_to_command
from ..core.observations import FollowerFeatureConfig, FollowerObservation
from ..core.params import ParameterError
from ..core.rewards import load_reward_params
from ..core.senses import FollowerSenses
from .base import FollowerContext, FollowerPolicy
from .registry import register_follower_policy

__all__ = ["LearnedFollowerPolicy", "MHAMAPPOPolicy", "MAPPOPolicy"]


class LearnedFollowerPolicy(FollowerPolicy):
    """The shared actor of a MAPPO / MHA-MAPPO checkpoint (module docstring).

    Options (node parameters): ``model`` (checkpoint with its JSON sidecar; default the shipped
    one for the scenario's number of followers), ``spacing`` (m, the position features'
    normaliser; default the context's) and ``emergency_distance`` (m, S_2 of the emergency flag;
    default the model's training value). NaN means "the default"."""

    algorithm = "mha_mappo"
    needs_rudder = True
    options = {"model": ("", str, "checkpoint (.pt with its .json sidecar); default the shipped one for the "
                                  "scenario's number of followers"),
               "spacing": (math.nan, float, "m; normaliser of the position features (default the scenario's)"),
               "emergency_distance": (math.nan, float, "m; S_2 of the emergency flag (default the model's)")}

    def __init__(self, ctx: FollowerContext, n_envs: int = 1, *, model: str | Path | None = None,
                 spacing: float = math.nan, emergency_distance: float = math.nan, **_ignored):
        from .checkpoints import FollowerActorNet, read_sidecar, shipped_follower_model  # torch only when used

        n_formation = ctx.scenario.n_followers if ctx.scenario is not None else ctx.n_followers
        default = shipped_follower_model(n_formation, self.algorithm)
        path = Path(model).expanduser() if model else default
        if not path.is_file():
            algo = "" if self.algorithm == "mha_mappo" else f" --algorithm {self.algorithm}"
            hint = (f"; train one with `usv-formation train followers --followers {n_formation}{algo} --out {path}`"
                    if path == default else "")
            raise ParameterError(f"parameter 'model': {self.algorithm} model file {path} does not exist{hint}")
        if not path.with_suffix(".json").is_file():
            raise ParameterError(f"parameter 'model': {self.algorithm} model {str(path)!r} has no JSON sidecar "
                                 f"{str(path.with_suffix('.json'))!r} (written next to it by training)")
        meta = read_sidecar(path)
        overrides = (meta.get("config") or {}).get("reward_overrides") or {}
        ed = float(overrides.get("emergency_distance", load_reward_params()[1].emergency_distance))
        self.spacing = float(ctx.spacing if math.isnan(spacing) else spacing)
        self.emergency_distance = float(ed if math.isnan(emergency_distance) else emergency_distance)
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise ParameterError(f"parameter 'spacing' must be a number > 0 m, got {self.spacing}")
        if not (math.isfinite(self.emergency_distance) and self.emergency_distance >= 0):
            raise ParameterError(f"parameter 'emergency_distance' must be a number >= 0 m, got {self.emergency_distance}")
        try:
            self.net = FollowerActorNet(path, n_envs=int(n_envs), n_followers=ctx.n_followers)
        except Exception as exc:  # a wrong or corrupt checkpoint
            raise ParameterError(f"parameter 'model': cannot load {self.algorithm} model {str(path)!r}: {exc}") from None
        self.model_path, self.meta, self.ctx = path, meta, ctx
        vp = ctx.vp
        self.features = FollowerFeatureConfig(ctx.offsets_d, ctx.offsets_theta, self.spacing, self.emergency_distance,
                                              ctx.fp, float(vp.action_speed_max), ctx.time_step, ctx.point_radius,
                                              float(vp.rudder_max), self.net.features)
        self.follower_observation = FollowerObservation(self.features)
        # a model trained on the fellows' shared states needs them: a node subscribes to their odometry
        self.needs_fellows = self.features.needs_fellows
        self.rudder_limit, self.speed_limit = float(vp.action_rudder_max), float(vp.action_speed_max)
        self.last_observation: np.ndarray | None = None
        self.last_scan_orca = None

    def reset(self, env_mask=None) -> None:
        self.net.reset(env_mask)
        self.follower_observation.reset(env_mask)

    def observation(self, senses: FollowerSenses) -> np.ndarray:
        """(E, F, 36 or 70) features of ``senses`` (the model's feature set); :class:`ValueError` if the
        rudder angle or, for a model that uses them, the fellows' states are missing, or a feature is not finite."""
        if not np.all(np.isfinite(senses.rudder)):
            raise ValueError("the learned follower needs its actual rudder angle (follower_<i>/joint_states)")
        x, self.last_scan_orca = self.follower_observation(senses)
        if not np.all(np.isfinite(x)):  # a NaN would poison the GRU memory for good
            raise ValueError(f"non-finite follower observation {x[~np.isfinite(x)][:4].tolist()}...")
        self.last_observation = x
        return x

    def act(self, senses: FollowerSenses) -> np.ndarray:
        return unit_to_command(self.net.act_unit(self.observation(senses)), self.rudder_limit, self.speed_limit)


@register_follower_policy("mha_mappo")
class MHAMAPPOPolicy(LearnedFollowerPolicy):
    """MHA-MAPPO's actor; default model ``mha_mappo_<F>_followers.pt``."""

    algorithm = "mha_mappo"


@register_follower_policy("mappo")
class MAPPOPolicy(LearnedFollowerPolicy):
    """MAPPO's actor (the ablation without attention); default model ``mappo_<F>_followers.pt``."""

    algorithm = "mappo"
