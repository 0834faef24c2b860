"""Scripted shortest-path following, a floor for every table (the random floor draws from the
evaluation's per-episode streams, see ``eval/runner.py``). It reads the engine directly: it is not
learned and sees the whole map, like POGEMA's A* agent."""

from __future__ import annotations

import torch

from .envs.grid import GridEnv
from .envs.paths import PathFields


def path_following_actions(env: GridEnv) -> torch.Tensor:
    """Each agent steps to the next cell of its shortest path to its goal, ignoring other agents (the
    engine makes it wait when blocked). (B, N) long."""
    if env.paths is None:
        env.paths = PathFields(env)
        b, n = env.exists.nonzero(as_tuple=True)
        env.paths.refresh(b, n)
    delta = env.paths.step_target(env.pos) - env.pos
    actions = torch.zeros_like(delta)
    for action, d in ((1, -env.W), (2, env.W), (3, -1), (4, 1)):
        actions = torch.where(delta == d, action, actions)
    return actions
