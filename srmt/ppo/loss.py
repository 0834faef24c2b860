"""The PPO loss on a minibatch of whole environments, masked to the agents that acted."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch


class LossParts(NamedTuple):
    total: torch.Tensor
    policy: torch.Tensor
    value: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clip_frac: torch.Tensor


def _identity(x: torch.Tensor) -> torch.Tensor:
    return x


def masked_mean(x: torch.Tensor, mask: torch.Tensor, all_sum: Callable = _identity) -> torch.Tensor:
    """Mean of ``x`` over the masked samples; with ``all_sum`` (a sum over processes) this process's
    share of the mean over all processes' samples."""
    return (x * mask).sum() / all_sum(mask.sum()).clamp(min=1.0)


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
    form: str = "ppo",
    all_sum: Callable = _identity,
) -> LossParts:
    """All tensors (T, B, N); ``mask`` (float) selects the agents that were active when acting.
    ``all_sum`` sums a tensor over the processes of a distributed run: every mean is then over the
    union of their minibatches (and each process's parts add up to it). ``form``: ``ppo`` or
    ``sample-factory`` (TrainConfig.loss: its ratio bounds and its value term's scale)."""
    mean_of = lambda x: masked_mean(x, mask, all_sum)  # noqa: E731
    if normalize_advantages:
        mean = all_sum(masked_mean(advantages, mask, all_sum))
        std = all_sum(masked_mean((advantages - mean) ** 2, mask, all_sum)).sqrt()
        advantages = (advantages - mean) / (std + 1e-8)
    log_ratio = log_prob - old_log_prob
    ratio = log_ratio.exp()
    if form == "sample-factory":
        # its learner bounds the ratio to [0.05, 20] before the clip, clips to bounds whose product is 1,
        # and weighs the squared value error without the customary half
        scored, low, half = ratio.clamp(0.05, 20.0), 1 / (1 + clip), 1.0
    else:
        scored, low, half = ratio, 1 - clip, 0.5
    policy = mean_of(-torch.minimum(scored * advantages, scored.clamp(low, 1 + clip) * advantages))
    clipped_value = old_value + (value - old_value).clamp(-value_clip, value_clip)
    value_loss = half * mean_of(torch.maximum((value - returns) ** 2, (clipped_value - returns) ** 2))
    ent = mean_of(entropy)
    with torch.no_grad():
        approx_kl = mean_of((ratio - 1) - log_ratio)
        clip_frac = mean_of(((ratio < low) | (ratio > 1 + clip)).float())
    total = policy + value_coef * value_loss - entropy_coef * ent
    return LossParts(total, policy, value_loss, ent, approx_kl, clip_frac)
