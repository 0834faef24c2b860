"""Sampling actions from a fixed per-episode random stream, independent of how episodes are batched.

The reference evaluates each episode with its own torch seed. Batched, a shared generator would tie
an episode's actions to the other episodes in its batch; instead each (episode seed, step, agent,
action) gets its own uniform number from a counter-based hash, and the action is drawn by the
Gumbel-max trick. The same episode seed gives the same actions in any batch, on any backend.
"""

from __future__ import annotations

import torch

_M32 = 0xFFFFFFFF


def _mix32(x: torch.Tensor) -> torch.Tensor:
    """A 32-bit integer hash (lowbias32) on int64 tensors holding values < 2^32."""
    x = x & _M32
    x = (x ^ (x >> 16)) * 0x7FEB352D & _M32
    x = (x ^ (x >> 15)) * 0x846CA68B & _M32
    return x ^ (x >> 16)


def episode_uniforms(episode_seeds: torch.Tensor, step: int | torch.Tensor, num_agents: int,
                     num_actions: int) -> torch.Tensor:  # fmt: skip
    """(B, N, A) uniforms in (0, 1) for episodes ``episode_seeds`` (B,) at ``step``; a (T,) tensor of
    steps gives (T, B, N, A), the same values in one call (a rollout's T steps: the hash is ~20 small
    integer ops, whose per-call cost dominated at one step)."""
    dev = episode_seeds.device
    agent = torch.arange(num_agents, device=dev)[None, :, None]
    action = torch.arange(num_actions, device=dev)[None, None, :]
    if isinstance(step, torch.Tensor):
        step = step.to(dev, torch.long).view(-1, 1, 1, 1)
    x = _mix32(episode_seeds.long()[:, None, None] * 0x9E3779B1 + step)
    x = _mix32(x * 0x85EBCA77 + agent)
    x = _mix32(x * 0xC2B2AE3D + action)
    return (x.double() + 0.5) / 2**32


def gumbel_noise(episode_seeds: torch.Tensor, step: int | torch.Tensor, num_agents: int,
                 num_actions: int) -> torch.Tensor:  # fmt: skip
    """Gumbel(0, 1) noise from ``episode_uniforms`` (same arguments and shapes)."""
    u = episode_uniforms(episode_seeds, step, num_agents, num_actions)
    return (-torch.log(-torch.log(u))).float()
