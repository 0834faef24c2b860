"""Recording one episode of one environment: every frame's positions and activity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..envs.grid import GridEnv
from ..episodes import EpisodeTracker
from ..eval.runner import ActFn
from ..threads import adapt_threads


@dataclass
class Episode:
    obstacles: np.ndarray  # (H, W) bool
    positions: np.ndarray  # (F, N, 2) row, col per frame (frame 0 = the start)
    active: np.ndarray  # (F, N) bool
    goals: np.ndarray  # (F, N, 2) each agent's current goal per frame (lifelong agents get new ones)
    metrics: dict[str, float]
    memories: np.ndarray | None = None  # (F - 1, N, D) the core's memory per step, when it has one

    @property
    def frames(self) -> int:
        return int(self.positions.shape[0])


@torch.no_grad()
def record_episode(env: GridEnv, act: ActFn, state: torch.Tensor, memory_dim: int = 0, progress=None) -> Episode:
    """Plays environment 0 of ``env`` (built with ``auto_reset=False``) to its end; ``progress`` (a
    tqdm bar) counts steps."""
    if env.auto_reset:
        raise ValueError("env: record_episode needs an engine built with auto_reset=False")
    obs, info = env.reset()
    n = int(env.exists[0].sum())

    def where(cells: torch.Tensor) -> np.ndarray:
        rows, cols = env.rowcol(cells[0, :n])
        return np.stack([rows.cpu().numpy(), cols.cpu().numpy()], 1)

    positions, goals, active, memories = [where(env.pos)], [where(env.goal)], [env.active[0, :n].cpu().numpy()], []
    episodes = EpisodeTracker(env, info)
    step = 0
    while not bool(episodes.recorded[0]):
        adapt_threads()
        actions, state = act(obs, state, episodes.reset, episodes.active, step)
        if memory_dim:
            memories.append(state[0, :n, :memory_dim].cpu().numpy())
        obs, reward, _, _, info = env.step(actions)
        episodes.after_step(reward, info)
        step += 1
        if progress is not None:
            progress.update(1)
        positions.append(where(env.pos))
        goals.append(where(env.goal))
        active.append(env.active[0, :n].cpu().numpy())
    metrics = {key: float(v[0]) for key, v in episodes.results.items()}
    return Episode(
        obstacles=env.layouts[0].obstacles,
        positions=np.stack(positions),
        active=np.stack(active),
        goals=np.stack(goals),
        metrics=metrics,
        memories=np.stack(memories) if memories else None,
    )
