"""Both ways between srmt and the real ``pogema`` package (the ``pogema`` extra).

- ``layout_from_grid_config``: the instance a ``pogema.GridConfig`` describes, built with POGEMA's
  own random streams (no pogema import needed), and ``env_from_grid_configs`` for a batch of them.
- ``PogemaMirror``: a one-environment engine of ours kept in step with a real pogema environment, so
  that a policy sees, inside pogema, the observation it was trained on (computed by our one observation
  code, Follower's planner included); ``srmt eval --backend pogema`` and the pogema-toolbox algorithms
  (``integrations/toolbox.py``) both play through it.
- ``play_in_pogema``: the one loop that plays an episode of a real ``pogema_v0`` with any policy of ours,
  on the mirror's observations or on pogema's own.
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


class PogemaMirror:
    """A one-environment srmt engine that follows a pogema environment (``env``, a ``pogema_v0`` or a
    wrapper of one). ``start()``, after pogema's reset, builds it from pogema's grid (map, starts, first
    goals, its rules) and plans the first step; ``sync()``, after each of pogema's steps, copies the
    positions, goals, activity and agent board, refreshes the shortest-path fields of agents with new
    goals and moves the planner on, as the engine's own step would. ``engine.observe()`` is then what a
    policy of ours sees."""

    def __init__(self, env, observation: str):
        self.env, self.observation = env, observation
        self.engine: GridEnv | None = None

    def start(self) -> GridEnv:
        pogema = self.env.unwrapped
        gc, grid = pogema.grid_config, pogema.grid
        obstacles = np.asarray(grid.get_obstacles(ignore_borders=True), dtype=bool)
        starts = np.asarray(grid.get_agents_xy(ignore_borders=True), dtype=np.int64)
        goals = np.asarray(grid.get_targets_xy(ignore_borders=True), dtype=np.int64)[:, None]  # (N, 1, 2)
        layout = make_layout(obstacles, starts, goals, max_episode_steps=gc.max_episode_steps)
        self.engine = GridEnv([layout], obs_radius=gc.obs_radius, collision_system=gc.collision_system,
                              on_target=gc.on_target, auto_reset=False, observation=self.observation)  # fmt: skip
        self.engine.reset()  # the planner (if any) plans the first step here, later ones in sync()
        self._copy(grid, plan=False)
        return self.engine

    def sync(self) -> None:
        self._copy(self.env.unwrapped.grid, plan=True)

    def _copy(self, grid, plan: bool) -> None:
        engine = self.engine
        W = engine.W
        pos = np.asarray(grid.positions_xy, dtype=np.int64)  # pogema's coordinates include its border, as ours
        engine.pos = torch.from_numpy(pos[:, 0] * W + pos[:, 1])[None]
        goal = np.asarray(grid.finishes_xy, dtype=np.int64)
        goal = torch.from_numpy(goal[:, 0] * W + goal[:, 1])[None]
        moved = (goal != engine.goal).nonzero(as_tuple=True)  # lifelong: agents pogema gave a new goal
        engine.goal = goal
        if engine.paths is not None:
            engine.paths.refresh(*moved)
        engine.active = torch.tensor([[bool(grid.is_active[i]) for i in range(len(pos))]])
        board = np.asarray(grid.positions, dtype=np.float32).reshape(-1)
        engine.board[0, : board.size] = torch.from_numpy(board)
        if plan and engine.planner is not None:
            engine.planner.update()


# act(obs (1, N, C, S, S), state, reset (1, N), active (1, N), step) -> (actions (1, N), new state)
PogemaAct = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, int], tuple[torch.Tensor, torch.Tensor]]


@torch.no_grad()
def play_in_pogema(grid_config, act: PogemaAct, state: torch.Tensor, observation: str | None = None) -> dict:
    """One episode of the real ``pogema_v0(grid_config)``, its actions chosen by ``act`` (the evaluator's
    signature, ``eval/runner.py``) from ``state``; ``reset`` is true on the episode's first step. The
    policy sees ``observation`` as our engine computes it on a ``PogemaMirror`` of pogema's grid, or,
    with None, pogema's own observations stacked to (1, N, 3, S, S). Returns pogema's metrics."""
    from pogema import pogema_v0

    env = pogema_v0(grid_config=grid_config)
    raw, infos = env.reset()
    mirror = PogemaMirror(env, observation) if observation is not None else None
    engine = mirror.start() if mirror is not None else None
    step = 0
    while True:
        if engine is not None:
            obs, active = engine.observe(), engine.active
        else:
            obs = torch.from_numpy(np.stack(raw).astype(np.float32))[None]
            active = torch.tensor([[bool(i["is_active"]) for i in infos]])
        reset = torch.full(active.shape, step == 0)
        actions, state = act(obs, state, reset, active, step)
        raw, _, terminated, truncated, infos = env.step(actions[0].tolist())
        step += 1
        if all(terminated) or all(truncated):
            return {k: float(v) for k, v in infos[0].get("metrics", {}).items()}
        if mirror is not None:
            mirror.sync()
