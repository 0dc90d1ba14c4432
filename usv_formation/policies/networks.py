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


class GaussianGRUActor(nn.Module):
    """The followers' shared actor (decentralised execution): own observation -> GRU -> mean,
    with a learned state-independent log standard deviation, as in ``GRUActorCritic``."""

    def __init__(self, obs_dim: int, act_dim: int = 2, hidden: int = 128, init_log_std: float = -0.5):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, hidden
        self.trunk = GRUTrunk(obs_dim, hidden)
        self.mu = _init(nn.Linear(hidden, act_dim), 0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.hidden)

    def step(self, obs, h, start):
        """``obs`` (B, obs_dim), ``h`` (B, hidden), ``start`` (B,): (Normal, new h)."""
        h = self.trunk(obs, h, start)
        return torch.distributions.Normal(self.mu(h), self.log_std.exp().expand(obs.shape[0], -1)), h

    def act_deterministic(self, obs, h, start):
        h = self.trunk(obs, h, start)
        return self.mu(h).clamp(-1.0, 1.0), h


class ConcatCritic(nn.Module):
    """MAPPO's centralised state-value critic: V_i from follower i's own observation and the
    concatenation of every follower's observation (Yu et al.'s agent-specific global state)."""

    def __init__(self, obs_dim: int, n_agents: int, hidden: int = 128):
        super().__init__()
        self.n_agents = n_agents
        self.net = nn.Sequential(_init(nn.Linear(obs_dim * (n_agents + 1), hidden), 2**0.5), nn.Tanh(),
                                 _init(nn.Linear(hidden, hidden), 2**0.5), nn.Tanh(), _init(nn.Linear(hidden, 1), 1.0))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` (B, N, obs_dim) -> values (B, N)."""
        B, N, D = obs.shape
        joint = obs.reshape(B, 1, N * D).expand(B, N, N * D)
        return self.net(torch.cat([obs, joint], dim=-1)).squeeze(-1)


class AttentionCritic(nn.Module):
    """MHA-MAPPO's centralised critic (eqs. 8-12), after Iqbal and Sha's attention critic, as a
    state-value critic for PPO: V_i = f(g(o_i), x_i), where g is a single fully connected layer
    (the embedding e_j = g(o_j)), x_i = MultiHead(query e_i, keys and values e_j, j != i) with
    ``heads`` heads (eqs. 9-11; the softmax weights are eq. 12's a_j), and f is two fully
    connected layers. Actions are not inputs because a state value, not Q, is estimated."""

    def __init__(self, obs_dim: int, n_agents: int, hidden: int = 128, heads: int = 4):
        super().__init__()
        if n_agents < 2:
            raise ValueError(f"the attention critic needs at least 2 followers to attend over, got {n_agents}")
        self.n_agents = n_agents
        self.embed = nn.Sequential(_init(nn.Linear(obs_dim, hidden), 2**0.5), nn.LeakyReLU())
        self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.value_nonlinearity = nn.LeakyReLU()  # eq. 9's h(.)
        self.head = nn.Sequential(_init(nn.Linear(2 * hidden, hidden), 2**0.5), nn.LeakyReLU(), _init(nn.Linear(hidden, 1), 1.0))
        # True = may not attend: each follower attends only over the others (eq. 9, j != i)
        self.register_buffer("self_mask", torch.eye(n_agents, dtype=torch.bool), persistent=False)
        self.last_weights: torch.Tensor | None = None

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` (B, N, obs_dim) -> values (B, N); the attention weights (B, N, N) stay in ``last_weights``."""
        e = self.embed(obs)
        x, w = self.attention(e, e, e, attn_mask=self.self_mask, need_weights=True)
        self.last_weights = w.detach()
        return self.head(torch.cat([e, self.value_nonlinearity(x)], dim=-1)).squeeze(-1)


def make_critic(kind: str, obs_dim: int, n_agents: int, hidden: int = 128, heads: int = 4) -> nn.Module:
    if kind == "mha":
        return AttentionCritic(obs_dim, n_agents, hidden, heads)
    if kind == "concat":
        return ConcatCritic(obs_dim, n_agents, hidden)
    raise ValueError(f"critic {kind!r} is unknown; allowed: ['mha', 'concat']")
