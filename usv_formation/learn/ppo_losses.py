"""PPO's loss terms, shared by G-PPO and (MHA-)MAPPO, as functions that tests can check by hand.

- ``clipped_surrogate``: eqs. 6-7 / 15, -E[min(eta A, clip(eta, 1-eps, 1+eps) A)], eta the
  probability ratio.
- ``clipped_value_loss``: eq. 13, E[max((V - y)^2, (clip(V, V_old - eps, V_old + eps) - y)^2)].
"""

from __future__ import annotations

import torch


def clipped_surrogate(ratio: torch.Tensor, adv: torch.Tensor, clip: float) -> torch.Tensor:
    return -torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv).mean()


def clipped_value_loss(value: torch.Tensor, old_value: torch.Tensor, target: torch.Tensor, clip: float) -> torch.Tensor:
    v_clipped = old_value + (value - old_value).clamp(-clip, clip)
    return torch.max((value - target).pow(2), (v_clipped - target).pow(2)).mean()
