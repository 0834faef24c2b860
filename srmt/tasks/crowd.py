"""Crowded bottlenecks: the Bottleneck's corridor with N agents (more than the paper's two), half
starting in each room, every goal in the opposite room. With two agents a memory-less convention
solves the Bottleneck; with many per room, conventions run out.

Geometry: 9 cells wide, a top room of R free rows, the corridor (L rows of ``####.####``), a bottom
room of R free rows; ``R = 2`` (the Bottleneck's rooms) for N <= 8, 3 for N <= 12, 4 for N <= 16, so
a room holds its N/2 starting agents and the N/2 arriving ones with free cells to spare.

Instance for (L, N, seed): with ``default_rng(seed)``, N/2 distinct cells of the top room (the starts
of agents 0 .. N/2-1), N/2 of the bottom room (the starts of the others), then N/2 distinct goal
cells in the bottom room and N/2 in the top room, each a ``choice`` without replacement. A start may
be another agent's goal, as in the Bottleneck.

Episode limit: ``2L + 100 + 10 (N - 2)`` (the Bottleneck's 2L + 100 for two agents, ten more steps
per extra agent: agents heading one way can pass the corridor as a convoy, but the two directions
must take turns).
"""

from __future__ import annotations

import numpy as np
import torch

from ..envs.grid import GridEnv
from ..envs.layout import Layout, make_layout
from .bottleneck import BOTTLENECK_WIDTH, CORRIDOR_COL, ENGINE_SETTINGS, TRAIN_EPISODE_STEPS, TRAIN_LENGTHS
from .case import Case
from .task import Task

CROWD_TRAIN_AGENTS = (2, 4, 6, 8)
CROWD_TEST_AGENTS = (2, 4, 6, 8, 12, 16)
CROWD_TEST_LENGTHS = (5, 10, 20, 50)
MAX_CROWD = 16


def room_rows(agents: int) -> int:
    return 2 if agents <= 8 else 3 if agents <= 12 else 4


def check_crowd(length: int, agents: int) -> None:
    """The one-line error for a crowded corridor no episode can have."""
    if not isinstance(length, (int, np.integer)) or length < 1:
        raise ValueError(f"length: the corridor length must be an integer >= 1, got {length!r}")
    if not isinstance(agents, (int, np.integer)) or agents < 2 or agents % 2 or agents > MAX_CROWD:
        raise ValueError(f"agents: an even number from 2 to {MAX_CROWD}, got {agents!r}")


def crowd_obstacles(length: int, agents: int) -> np.ndarray:
    """(L + 2R, 9) bool obstacles: two rooms of R rows joined by the one-cell corridor."""
    check_crowd(length, agents)
    R = room_rows(agents)
    grid = np.zeros((length + 2 * R, BOTTLENECK_WIDTH), dtype=bool)
    grid[R : R + length, :] = True
    grid[R : R + length, CORRIDOR_COL] = False
    return grid


def crowd_starts_goals(length: int, agents: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    check_crowd(length, agents)
    R, half = room_rows(agents), agents // 2
    rng = np.random.default_rng(seed)
    top = np.array([(r, c) for r in range(R) for c in range(BOTTLENECK_WIDTH)], np.int64)
    bottom = top + np.array([R + length, 0])

    def pick(room: np.ndarray) -> np.ndarray:
        return room[rng.choice(len(room), half, replace=False)]

    starts = np.concatenate([pick(top), pick(bottom)])
    goals = np.concatenate([pick(bottom), pick(top)])
    return starts, goals


def crowd_episode_steps(length: int, agents: int) -> int:
    return 2 * length + 100 + 10 * (agents - 2)


def crowd_layout(length: int, agents: int, seed: int | None, max_episode_steps: int | None = None) -> Layout:
    starts, goals = crowd_starts_goals(length, agents, seed)
    steps = max_episode_steps or crowd_episode_steps(length, agents)
    return make_layout(crowd_obstacles(length, agents), starts, goals, max_episode_steps=steps)


def crowd_train_env(
    num_envs: int,
    *,
    reward: str = "sparse",
    seed: int = 0,
    episode_steps: int = TRAIN_EPISODE_STEPS,
    device: str | torch.device = "cpu",
    env_offset: int = 0,
) -> GridEnv:
    """Crowded training bottlenecks, a fresh instance every episode: environment g has
    ``CROWD_TRAIN_AGENTS[g % 4]`` agents on the training length ``TRAIN_LENGTHS[(g // 4) % 16]``, so one
    batch mixes 2, 4, 6 and 8 agents (fewer than 8 are padded with inactive agents)."""
    if num_envs < 1:
        raise ValueError(f"num_envs: must be >= 1, got {num_envs}")
    slots = [(TRAIN_LENGTHS[(g // 4) % len(TRAIN_LENGTHS)], CROWD_TRAIN_AGENTS[g % 4])
             for g in range(env_offset, env_offset + num_envs)]  # fmt: skip
    first = np.random.default_rng(seed).integers(0, 2**31, size=env_offset + num_envs)[env_offset:]
    layouts = [crowd_layout(L, n, int(s), episode_steps) for (L, n), s in zip(slots, first)]

    def fresh(b: int, rng: np.random.Generator):
        L, n = slots[b]
        return crowd_layout(L, n, int(rng.integers(0, 2**31)), episode_steps)

    return GridEnv(layouts, layout_fn=fresh, reward=reward, observation="srmt", device=device, env_offset=env_offset,
                   num_agents=max(CROWD_TRAIN_AGENTS), **ENGINE_SETTINGS)  # fmt: skip


class CrowdTask(Task):
    """N agents through the Bottleneck's corridor."""

    name = "crowd"
    settings = ENGINE_SETTINGS
    trainable = True

    def layout(self, case: Case) -> Layout:
        return crowd_layout(case.length, case.agents, case.seed, case.max_steps)

    def episode_steps(self, length: int, agents: int = 2) -> int:
        return crowd_episode_steps(length, agents)

    def record_grid(self, case: Case) -> dict:
        return {"map_name": f"crowd-N{case.agents}-L{case.length}", "corridor_length": case.length,
                "num_agents": case.agents, "seed": case.seed}  # fmt: skip

    def episode_salt(self, case: Case) -> int:
        return case.agents * 100_003 + 17  # crowds of different sizes on one corridor: other streams

    def train_env(self, cfg, num_envs: int, env_offset: int, device: str | torch.device) -> GridEnv:
        return crowd_train_env(num_envs, reward=cfg.reward, seed=cfg.seed, episode_steps=cfg.episode_steps,
                               device=device, env_offset=env_offset)  # fmt: skip

    def train_cases(self, seeds: int, episode_steps: int) -> list[Case]:
        return [Case(L, s, episode_steps, n, self.name) for n in CROWD_TRAIN_AGENTS for L in TRAIN_LENGTHS
                for s in range(seeds)]  # fmt: skip


CROWD = CrowdTask()
