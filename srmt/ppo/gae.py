"""Generalised advantage estimation over (T, B, N) rollouts."""

from __future__ import annotations

import torch


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    ends: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns.

    rewards, values, ends: (T, ...). ``ends[t]`` marks that the agent's episode ended with step t (it
    reached its goal, or its environment finished; truncation is bootstrapped by the caller through
    the reward), so nothing after t flows back into t. ``next_value`` (...) is the value of the
    observation after the last step. Returns (advantages, returns), each (T, ...).
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    keep = 1.0 - ends.float()
    for t in reversed(range(T)):
        nv = next_value if t == T - 1 else values[t + 1]
        delta = rewards[t] + gamma * nv * keep[t] - values[t]
        last = delta + gamma * lam * keep[t] * last
        adv[t] = last
    return adv, adv + values
