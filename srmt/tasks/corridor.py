"""The smoke task: one agent walking a 5-cell corridor (the tests' learning checks)."""

from __future__ import annotations

import torch

from ..envs.grid import GridEnv
from ..envs.layout import Layout, make_layout
from .bottleneck import ENGINE_SETTINGS
from .case import Case
from .task import Task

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
    layout = make_layout(CORRIDOR, max_episode_steps=episode_steps)
    return GridEnv([layout] * num_envs, reward=reward, observation="srmt", device=device, env_offset=env_offset,
                   **ENGINE_SETTINGS)  # fmt: skip


class CorridorTask(Task):
    """The smoke task. Its periodic evaluation has no cases: the corridor is its own training map."""

    name = "corridor"
    settings = ENGINE_SETTINGS
    trainable = True

    def layout(self, case: Case) -> Layout:
        return make_layout(CORRIDOR, max_episode_steps=case.max_steps)

    def episode_steps(self, length: int, agents: int = 1) -> int:
        return 6

    def record_grid(self, case: Case) -> dict:
        return {"map_name": "corridor", "seed": case.seed}

    def train_env(self, cfg, num_envs: int, env_offset: int, device: str | torch.device) -> GridEnv:
        return corridor_train_env(num_envs, reward=cfg.reward, episode_steps=cfg.episode_steps, device=device,
                                  env_offset=env_offset)  # fmt: skip


CORRIDOR_TASK = CorridorTask()
