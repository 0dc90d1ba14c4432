"""Recurrent actor-critic networks (paper Fig. 6): an encoder, a GRU (hidden 128), heads.

The actor outputs the mean of a diagonal Gaussian over the normalised action [-1, 1]^2
(rudder, speed; see ``usv_formation.core.gym_env.unit_to_command``) with a learned,
state-independent log standard deviation. Actor and critic have their own GRUs, so the
value loss does not shape the policy's memory. Hidden states are reset by multiplying with
``1 - done`` at episode starts.
"""

from __future__ import annotations

import torch
from torch import nn


def _init(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class GRUTrunk(nn.Module):
    """Linear-tanh encoder followed by a GRU cell; one step at a time, masks reset memory."""

    def __init__(self, obs_dim: int, hidden: int = 128):
        super().__init__()
        self.encoder = nn.Sequential(_init(nn.Linear(obs_dim, hidden), 2**0.5), nn.Tanh())
        self.cell = nn.GRUCell(hidden, hidden)
        self.hidden = hidden

    def forward(self, obs: torch.Tensor, h: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
        """One step: ``obs`` (B, obs_dim), ``h`` (B, hidden), ``start`` (B,) 1 where an episode begins."""
        h = h * (1.0 - start).unsqueeze(-1)
        return self.cell(self.encoder(obs), h)


class GRUActorCritic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int = 2, hidden: int = 128, init_log_std: float = -0.5):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, hidden
        self.actor = GRUTrunk(obs_dim, hidden)
        self.critic = GRUTrunk(obs_dim, hidden)
        self.mu = _init(nn.Linear(hidden, act_dim), 0.01)
        self.value = _init(nn.Linear(hidden, 1), 1.0)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def initial_state(self, batch: int) -> torch.Tensor:
        """Zero memory for ``batch`` environments: (batch, 2, hidden) = actor and critic."""
        return torch.zeros(batch, 2, self.hidden)

    def step(self, obs, state, start):
        """One step for acting: returns (Normal distribution, value (B,), new state)."""
        ha = self.actor(obs, state[:, 0], start)
        hc = self.critic(obs, state[:, 1], start)
        dist = torch.distributions.Normal(self.mu(ha), self.log_std.exp().expand(obs.shape[0], -1))
        return dist, self.value(hc).squeeze(-1), torch.stack([ha, hc], dim=1)

    def act_deterministic(self, obs, state, start):
        ha = self.actor(obs, state[:, 0], start)
        return self.mu(ha).clamp(-1.0, 1.0), torch.stack([ha, state[:, 1]], dim=1)
