"""The Bottleneck task (the paper's two rooms joined by a corridor one cell wide): its map generator and
instances, its map sets' protocol and its training environments.

- ``bottleneck-train``: 16 maps, L in {3, 4, 5, 6, 7, 8, 12, 16, 17, 18, 20, 21, 22, 23, 24, 27},
  episode limit 512.
- ``bottleneck-test``: 58 maps, L = 3..50 and 100, 200, ..., 1000; limit 2L + 100; seeds 0..9.

Training environments draw a fresh instance (start/goal seed) at every episode by default; the
reference fixed one instance per map per environment at construction (``instances="fixed"``).

The Bottleneck map is 9 cells wide: two free rows (the top room), ``L`` rows of ``####.####`` (a
corridor one cell wide at column 4), two free rows (the bottom room); ``L + 4`` rows in all.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..envs.grid import GridEnv
from ..envs.layout import Layout, make_layout
from .case import Case
from .task import Task

BOTTLENECK_WIDTH = 9
CORRIDOR_COL = 4


# The longest corridor srmt plays: an episode of L cells lasts up to 2L + 100 steps, and the engine keeps
# canvas-sized fields per agent, so 10^5 cells already take minutes per episode on a CPU while 10^8
# ran for ten minutes into 8 GB before failing (measured).
MAX_LENGTH = 100_000


def check_length(length: int) -> None:
    """The one-line error for a corridor length no episode can use."""
    if not isinstance(length, (int, np.integer)) or length < 1:
        raise ValueError(f"length: the corridor length must be an integer >= 1, got {length!r}")
    if length > MAX_LENGTH:
        raise ValueError(f"length: at most {MAX_LENGTH:,} cells (an episode lasts 2L + 100 steps), got {length:,}")


def bottleneck_obstacles(length: int) -> np.ndarray:
    """(L + 4, 9) bool obstacle array of the Bottleneck map with corridor length ``length``."""
    check_length(length)
    grid = np.zeros((length + 4, BOTTLENECK_WIDTH), dtype=bool)
    grid[2 : length + 2, :] = True
    grid[2 : length + 2, CORRIDOR_COL] = False
    return grid


def bottleneck_ascii(length: int) -> str:
    return "\n".join("".join("#" if v else "." for v in row) for row in bottleneck_obstacles(length))


def bottleneck_starts_goals(length: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The reference's instance for ``seed``: agent 0 from the top room to the bottom room, agent 1
    the other way. Drawn with ``default_rng(seed)``, one ``choice`` per coordinate in the order
    a0.row, a0.col, a1.row, a1.col, g0.row, g0.col, g1.row, g1.col."""
    rng = np.random.default_rng(seed)
    top, bottom, cols = range(0, 2), range(length + 2, length + 4), range(BOTTLENECK_WIDTH)

    def draw(rows: range) -> list[int]:
        return [int(rng.choice(rows, 1)[0]), int(rng.choice(cols, 1)[0])]

    a0, a1, g0, g1 = draw(top), draw(bottom), draw(bottom), draw(top)
    return np.array([a0, a1], np.int64), np.array([g0, g1], np.int64)


def bottleneck_layout(length: int, seed: int | None, max_episode_steps: int) -> Layout:
    starts, goals = bottleneck_starts_goals(length, seed)
    return make_layout(bottleneck_obstacles(length), starts, goals, max_episode_steps=max_episode_steps)


TRAIN_LENGTHS = (3, 4, 5, 6, 7, 8, 12, 16, 17, 18, 20, 21, 22, 23, 24, 27)
TEST_LENGTHS = tuple(range(3, 51)) + tuple(range(100, 1001, 100))
TEST_SEEDS = tuple(range(10))
TRAIN_EPISODE_STEPS = 512


def test_episode_steps(length: int) -> int:
    return 2 * length + 100


QUICK_LENGTHS = (5, 20, 50, 100, 200)
INSTANCES = ("fresh", "fixed")
ENGINE_SETTINGS = dict(collision_system="block_both", on_target="finish", obs_radius=2)


def bottleneck_train_env(
    num_envs: int = 16,
    *,
    reward: str = "sparse",
    observation: str = "srmt",
    instances: str = "fresh",
    seed: int = 0,
    lengths: Sequence[int] = TRAIN_LENGTHS,
    episode_steps: int = TRAIN_EPISODE_STEPS,
    device: str | torch.device = "cpu",
    env_offset: int = 0,
    total_envs: int | None = None,
    instances_per_map: int = 0,
) -> GridEnv:
    """Training environments ``env_offset .. env_offset + num_envs - 1`` of ``total_envs`` (all, by
    default): environment g runs map ``lengths[g % len(lengths)]``. A process of a distributed run
    holds one slice; the slices together are exactly the environments of a one-process run. With
    ``instances_per_map`` k > 0 the first instances come from k per map (environment g: the
    ``(g // len(lengths)) % k``-th of its map), so that fixed instances repeat across environments."""
    if instances not in INSTANCES:
        raise ValueError(f"instances: unknown value {instances!r}; valid: {', '.join(INSTANCES)}")
    if num_envs < 1:
        raise ValueError(f"num_envs: must be >= 1, got {num_envs}")
    total_envs = total_envs or num_envs
    slot_length = [lengths[(env_offset + b) % len(lengths)] for b in range(num_envs)]
    if instances_per_map:
        pool = np.random.default_rng(seed).integers(0, 2**31, size=(len(lengths), instances_per_map))
        g = np.arange(env_offset, env_offset + num_envs)
        first_seeds = pool[g % len(lengths), (g // len(lengths)) % instances_per_map]
    else:
        first_seeds = np.random.default_rng(seed).integers(0, 2**31, size=total_envs)[
            env_offset : env_offset + num_envs
        ]
    layouts = [bottleneck_layout(L, int(s), episode_steps) for L, s in zip(slot_length, first_seeds)]

    def fresh(b: int, rng: np.random.Generator):
        return bottleneck_layout(slot_length[b], int(rng.integers(0, 2**31)), episode_steps)

    return GridEnv(
        layouts,
        layout_fn=fresh if instances == "fresh" else None,
        reward=reward,
        observation=observation,
        device=device,
        env_offset=env_offset,
        **ENGINE_SETTINGS,
    )


class BottleneckTask(Task):
    """The paper's task: two agents, two rooms, one corridor."""

    name = "bottleneck"
    settings = ENGINE_SETTINGS
    trainable = True

    def layout(self, case: Case) -> Layout:
        return bottleneck_layout(case.length, case.seed, case.max_steps)

    def episode_steps(self, length: int, agents: int = 2) -> int:
        return test_episode_steps(length)

    def record_grid(self, case: Case) -> dict:
        return {"map_name": f"bottleneck-L{case.length}", "corridor_length": case.length, "seed": case.seed}

    def train_env(self, cfg, num_envs: int, env_offset: int, device: str | torch.device) -> GridEnv:
        return bottleneck_train_env(num_envs, reward=cfg.reward, instances=cfg.instances, seed=cfg.seed,
                                    episode_steps=cfg.episode_steps, device=device, env_offset=env_offset,
                                    total_envs=cfg.num_envs, instances_per_map=cfg.instances_per_map)  # fmt: skip

    def train_cases(self, seeds: int, episode_steps: int) -> list[Case]:
        return [Case(L, s, episode_steps) for L in TRAIN_LENGTHS for s in range(seeds)]


BOTTLENECK = BottleneckTask()
