"""Scripted policies, the floor of every table: shortest-path following and random moves.

Both read the engine directly (they are not learned, and see the whole map like POGEMA's A* agent).
"""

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


def random_actions(env: GridEnv, generator: torch.Generator | None = None) -> torch.Tensor:
    return torch.randint(0, 5, (env.B, env.N), generator=generator, device=env.device)


SCRIPTED = {"path_following": lambda env, gen: path_following_actions(env), "random": random_actions}
