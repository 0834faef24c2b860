"""The PPO loss on a minibatch of whole environments, masked to the agents that acted."""

from __future__ import annotations

from typing import NamedTuple

import torch


class LossParts(NamedTuple):
    total: torch.Tensor
    policy: torch.Tensor
    value: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clip_frac: torch.Tensor


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def ppo_loss(
    log_prob: torch.Tensor,
    entropy: torch.Tensor,
    value: torch.Tensor,
    old_log_prob: torch.Tensor,
    old_value: torch.Tensor,
    advantages: torch.Tensor,
    returns: torch.Tensor,
    mask: torch.Tensor,
    *,
    clip: float,
    value_clip: float,
    value_coef: float,
    entropy_coef: float,
    normalize_advantages: bool,
) -> LossParts:
    """All tensors (T, B, N); ``mask`` (float) selects the agents that were active when acting."""
    if normalize_advantages:
        mean = masked_mean(advantages, mask)
        std = masked_mean((advantages - mean) ** 2, mask).sqrt()
        advantages = (advantages - mean) / (std + 1e-8)
    log_ratio = log_prob - old_log_prob
    ratio = log_ratio.exp()
    policy = masked_mean(-torch.minimum(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages), mask)
    clipped_value = old_value + (value - old_value).clamp(-value_clip, value_clip)
    value_loss = 0.5 * masked_mean(torch.maximum((value - returns) ** 2, (clipped_value - returns) ** 2), mask)
    ent = masked_mean(entropy, mask)
    with torch.no_grad():
        approx_kl = masked_mean((ratio - 1) - log_ratio, mask)
        clip_frac = masked_mean(((ratio - 1).abs() > clip).float(), mask)
    total = policy + value_coef * value_loss - entropy_coef * ent
    return LossParts(total, policy, value_loss, ent, approx_kl, clip_frac)
