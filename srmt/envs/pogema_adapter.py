"""Both ways between srmt and the real ``pogema`` package (the ``pogema`` extra).

- ``layout_from_grid_config``: the instance a ``pogema.GridConfig`` describes, built with POGEMA's
  own random streams (no pogema import needed), and ``env_from_grid_configs`` for a batch of them.
- ``run_in_pogema``: drives a real ``pogema_v0`` environment with any policy of ours, so results can
  be checked on the reference implementation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from .grid import GridEnv
from .layout import (
    Layout,
    as_obstacles,
    lifelong_goal_sequences,
    make_layout,
    random_obstacles,
    random_starts_goals,
)


def _get(gc, name):
    return gc[name] if isinstance(gc, dict) else getattr(gc, name)


def layout_from_grid_config(gc) -> Layout:
    """The instance POGEMA 1.4.0 builds for ``gc`` (a GridConfig or a dict of its fields)."""
    if _get(gc, "map_name"):
        raise ValueError("map_name: registered POGEMA maps are not supported; pass the map itself")
    if _get(gc, "possible_agents_xy") and not _get(gc, "agents_xy"):
        raise ValueError("possible_agents_xy: maps with @/$ position markers are not supported")
    seed = _get(gc, "seed")
    grid_map = _get(gc, "map")
    if grid_map is None:
        obstacles = random_obstacles(_get(gc, "height"), _get(gc, "width"), _get(gc, "density"), seed)
    else:
        obstacles = as_obstacles(grid_map)
    obstacles = obstacles.copy()
    n = _get(gc, "num_agents")
    agents_xy, targets_xy = _get(gc, "agents_xy"), _get(gc, "targets_xy")
    steps = _get(gc, "max_episode_steps")
    restart = _get(gc, "on_target") == "restart"
    if agents_xy and targets_xy:
        starts = np.asarray(agents_xy[:n], np.int64)
        seqs = isinstance(targets_xy[0][0], (list, tuple))
        goals = np.asarray(targets_xy[:n], np.int64)
        # POGEMA clears obstacles under given starts and goals (with a warning); so do we.
        first = goals[:, 0] if seqs else goals
        obstacles[starts[:, 0], starts[:, 1]] = False
        obstacles[first[:, 0], first[:, 1]] = False
        if restart and not seqs:
            goals = lifelong_goal_sequences(obstacles, goals, seed, steps + 1)
        elif not seqs:
            goals = goals[:, None, :]
    else:
        starts, first = random_starts_goals(obstacles, n, seed)
        goals = lifelong_goal_sequences(obstacles, first, seed, steps + 1) if restart else first[:, None, :]
    return make_layout(obstacles, starts, goals, max_episode_steps=steps)


def env_from_grid_configs(configs: Sequence, device: str | torch.device = "cpu", **kwargs) -> GridEnv:
    """One batched engine for several GridConfigs sharing obs_radius, collision_system and on_target."""
    keys = ("obs_radius", "collision_system", "on_target")
    first = {k: _get(configs[0], k) for k in keys}
    for gc in configs[1:]:
        for k in keys:
            if _get(gc, k) != first[k]:
                raise ValueError(f"{k}: all configs of one batch must agree, got {first[k]!r} and {_get(gc, k)!r}")
    return GridEnv([layout_from_grid_config(gc) for gc in configs], device=device, **first, **kwargs)


def run_in_pogema(
    grid_config,
    act: Callable[[torch.Tensor, dict], torch.Tensor],
    episodes: int = 1,
) -> list[dict[str, float]]:
    """Plays ``episodes`` episodes of the real ``pogema_v0(grid_config)`` with ``act`` choosing the
    actions: ``act(obs (1, N, 3, S, S) float32, info) -> actions (1, N)``, where ``info`` holds
    ``active`` (1, N) and ``reset`` (1, N), true on an episode's first step. Returns POGEMA's
    metrics of each episode."""
    from pogema import pogema_v0

    env = pogema_v0(grid_config=grid_config)
    results = []
    for _ in range(episodes):
        obs, infos = env.reset()
        first = True
        while True:
            n = len(obs)
            active = torch.tensor([[bool(i["is_active"]) for i in infos]])
            x = torch.from_numpy(np.stack(obs).astype(np.float32))[None]
            acts = act(x, {"active": active, "reset": torch.full((1, n), first)})
            first = False
            obs, _, terminated, truncated, infos = env.step(acts[0].tolist())
            if all(terminated) or all(truncated):
                results.append(dict(infos[0].get("metrics", {})))
                break
    return results
