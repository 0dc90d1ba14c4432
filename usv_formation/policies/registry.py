"""The policies by name: ``LEADER_POLICIES`` and ``FOLLOWER_POLICIES``.

Importing :mod:`usv_formation.policies` registers every policy; the learned ones import torch
(or stable-baselines3) only when built.
"""

from __future__ import annotations

from .base import Registry

LEADER_POLICIES = Registry("leader")
FOLLOWER_POLICIES = Registry("follower")
register_leader_policy = LEADER_POLICIES.register
register_follower_policy = FOLLOWER_POLICIES.register
