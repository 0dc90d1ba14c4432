"""Policies driving the engine: senses from a :class:`~usv_formation.core.world.World`, the policy, commands.

:class:`EngineFollowers` and :class:`EngineLeader` are the callables a
:class:`~usv_formation.core.tasks.FormationTask` and the in-process runs take
(``followers(world) -> (E, F, 2)``, ``leader(world) -> (E, 2)``). They add nothing to the
policy: the senses are :func:`usv_formation.core.senses.follower_senses` /
:func:`~usv_formation.core.senses.leader_senses`, the values a node builds from its messages.
"""

from __future__ import annotations

import numpy as np

from ..core.senses import follower_senses, leader_senses
from .base import FollowerPolicy, LeaderPolicy


class EngineFollowers:
    def __init__(self, policy: FollowerPolicy, world=None):
        self.policy = policy
        self.world = world

    def reset(self, env_mask=None) -> None:
        self.policy.reset(env_mask)

    def __call__(self, world=None) -> np.ndarray:
        return self.policy.act(follower_senses(world or self.world))


class EngineLeader:
    """A leader policy as a formation task's ``leader_controller``; ``goal_of(world)`` may replace
    the goal it senses (e.g. a route's pure-pursuit point)."""

    def __init__(self, policy: LeaderPolicy, world=None):
        self.policy = policy
        self.world = world

    def reset(self, env_mask=None) -> None:
        self.policy.reset(env_mask)

    def __call__(self, world=None) -> np.ndarray:
        return self.policy.act(leader_senses(world or self.world))


def engine_followers(name: str, world, **options) -> EngineFollowers:
    """The registered follower policy ``name`` for every follower of ``world``, as a task's
    follower driver (e.g. ``engine_followers("forca", world)``: the engine's F-ORCA)."""
    from .base import FollowerContext
    from .registry import FOLLOWER_POLICIES

    return EngineFollowers(FOLLOWER_POLICIES.get(name)(FollowerContext.from_world(world), world.n_envs, **options), world)
