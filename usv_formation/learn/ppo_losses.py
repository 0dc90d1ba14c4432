"""PPO's advantage estimate and loss terms, shared by G-PPO, (MHA-)MAPPO and ``trainer_node``,
as functions that tests can check by hand.

- ``gae``: generalised advantage estimation and the returns the critic regresses on.
- ``clipped_surrogate``: eqs. 6-7 / 15, -E[min(eta A, clip(eta, 1-eps, 1+eps) A)], eta the
  probability ratio.
- ``clipped_value_loss``: eq. 13, E[max((V - y)^2, (clip(V, V_old - eps, V_old + eps) - y)^2)].
- ``mean_bound_penalty`` (ours, not the paper's): E[max(|mu| - 1, 0)^2] over the Gaussian's mean in
  the normalised action box [-1, 1].
- ``masked_imitation_loss`` (ours): the mean over the marked samples of ||mu - label||^2, 0 where
  none is marked.
"""

from __future__ import annotations

import torch


def clipped_surrogate(ratio: torch.Tensor, adv: torch.Tensor, clip: float) -> torch.Tensor:
    return -torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv).mean()


def clipped_value_loss(value: torch.Tensor, old_value: torch.Tensor, target: torch.Tensor, clip: float) -> torch.Tensor:
    v_clipped = old_value + (value - old_value).clamp(-clip, clip)
    return torch.max((value - target).pow(2), (v_clipped - target).pow(2)).mean()


def mean_bound_penalty(mu: torch.Tensor, bound: float = 1.0) -> torch.Tensor:
    """E[max(|mu| - bound, 0)^2]: how far the policy's mean lies outside the action box.

    The environment clips a sampled action to the box, so a mean well outside it (with a small
    standard deviation) makes every sample the same clipped action: the returns then tell the
    policy nothing about moving back inside, and PPO's gradient there is noise. The shipped
    followers' speed mean sat at a median -1.19 (std 0.1) in the followers stopped out of place
    at a timeout, 18 of 19 of them below -1, so almost no sample ever moved the hull
    (docs/followers.md, "Where the stopped followers are, and why they stay")."""
    return torch.relu(mu.abs() - bound).pow(2).mean()


def masked_imitation_loss(mu: torch.Tensor, label: torch.Tensor, mask: torch.Tensor,
                          weights: torch.Tensor | None = None) -> torch.Tensor:
    """Sum over the marked samples of ||mu - label||^2 (the last axis; with ``weights`` (A,), each
    component's square times its weight), over their number; 0 (with a gradient of 0) where ``mask``
    marks none. ``mu``, ``label`` (..., A); ``mask`` (...) of 0 / 1."""
    sq = (mu - label).pow(2)
    sq = (sq * weights).sum(-1) if weights is not None else sq.sum(-1)
    return (sq * mask).sum() / mask.sum().clamp(min=1.0)


def gae(rew: torch.Tensor, val: torch.Tensor, done: torch.Tensor, last_val: torch.Tensor, gamma: float,
        lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages A_t = sum_k (gamma lam)^k delta_{t+k}, delta_t = r_t + gamma V_{t+1} (1 - done_t) - V_t,
    and returns A_t + V_t, over a rollout of T steps.

    ``rew`` and ``val`` are (T, E, ...) (one value per agent for followers), ``done`` is (T, E):
    an episode ends for every agent of an environment at once; ``last_val`` is V of the state
    after the last step. A step with ``done`` does not bootstrap (time limits count as ends).
    """
    T = rew.shape[0]
    extra = (1,) * (rew.dim() - done.dim())
    adv = torch.zeros_like(rew)
    running = torch.zeros_like(rew[0])
    for t in reversed(range(T)):
        nxt = last_val if t == T - 1 else val[t + 1]
        nonterminal = (1.0 - done[t]).reshape(done[t].shape + extra)
        delta = rew[t] + gamma * nxt * nonterminal - val[t]
        running = delta + gamma * lam * nonterminal * running
        adv[t] = running
    return adv, adv + val
