"""The smoke task: one agent walking a 5-cell corridor (the tests' learning checks)."""

from __future__ import annotations

import torch

from ..envs.grid import GridEnv
from .bottleneck import ENGINE_SETTINGS

CORRIDOR = "a...A"


def corridor_train_env(
    num_envs: int,
    *,
    reward: str = "sparse",
    episode_steps: int = 6,
    device: str | torch.device = "cpu",
    env_offset: int = 0,
) -> GridEnv:
    """One agent walking a 5-cell corridor to its far end: the smallest task that needs learning (a
    random policy rarely gets there within ``episode_steps``)."""
    from ..envs.layout import make_layout

    layout = make_layout(CORRIDOR, max_episode_steps=episode_steps)
    return GridEnv([layout] * num_envs, reward=reward, observation="srmt", device=device, env_offset=env_offset,
                   **ENGINE_SETTINGS)  # fmt: skip
