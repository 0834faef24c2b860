"""Rewards by name (the paper's and the reference code's), computed on the batch. Each is a function of ``RewardInputs``
returning (B, N) float32; a new reward is one more function in ``REWARDS``.

All give +1 on the step an agent reaches its goal (POGEMA's env reward) and, on every other step of
an agent that was active, a shaping term:

| name                 | moved along path | otherwise                                          |
|----------------------|------------------|----------------------------------------------------|
| directional          | +0.005           | 0                                                  |
| directional_negative | -0.005           | -0.01                                              |
| moving_negative      | -0.01 for any move action (even a blocked one), -0.005 for stay       |
| dense                | -0.01            | -0.01                                              |
| sparse               | 0                | 0                                                  |

``follower`` (lifelong MAPF, as the benchmark's Follower learns it): +0.01 for a step onto the next
cell of the agent's path to its current goal, nothing else (no arrival bonus: in lifelong runs the
goal is only the path's end).

"Along path": the agent now stands on the next cell of the shortest path it had before the step.
``env`` is POGEMA's own reward for any on_target mode (team reward under ``nothing``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class RewardInputs:
    env_reward: torch.Tensor  # (B, N) POGEMA's reward of this step
    along_path: torch.Tensor  # (B, N) bool
    move_action: torch.Tensor  # (B, N) bool, the action was not "stay"
    was_active: torch.Tensor  # (B, N) bool, active before the step


def _shaped(shaping: Callable[[RewardInputs], torch.Tensor]) -> Callable[[RewardInputs], torch.Tensor]:
    def reward(x: RewardInputs) -> torch.Tensor:
        extra = torch.where(x.was_active & (x.env_reward == 0), shaping(x), 0.0)
        return x.env_reward + extra

    return reward


def _path(along: float, otherwise: float) -> Callable[[RewardInputs], torch.Tensor]:
    return _shaped(lambda x: torch.where(x.along_path, along, otherwise))


REWARDS: dict[str, Callable[[RewardInputs], torch.Tensor]] = {
    "env": lambda x: x.env_reward,
    "sparse": lambda x: x.env_reward,
    "directional": _path(0.005, 0.0),
    "directional_negative": _path(-0.005, -0.01),
    "dense": _shaped(lambda x: torch.full_like(x.env_reward, -0.01)),
    "moving_negative": _shaped(lambda x: torch.where(x.move_action, -0.01, -0.005)),
    "follower": lambda x: torch.where(x.was_active & x.along_path, 0.01, 0.0),
}
NEEDS_PATHS = {"directional", "directional_negative", "follower"}
