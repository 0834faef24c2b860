"""The Bottleneck task's map sets and environments (SPEC section 3).

- ``bottleneck-train``: 16 maps, L in {3, 4, 5, 6, 7, 8, 12, 16, 17, 18, 20, 21, 22, 23, 24, 27},
  episode limit 512.
- ``bottleneck-test``: 58 maps, L = 3..50 and 100, 200, ..., 1000; limit 2L + 100; seeds 0..9.
- ``lifelong-mazes`` / ``lifelong-random``: the POGEMA lifelong benchmark's protocol on its 128 validation
  maps (``benchmark_maps.py``): N in {8, 16, 24, 32, 48, 64}, ``restart``, ``soft``, radius 5, starts and goal
  sequences of POGEMA's generator with seed 0, 128 steps (mazes) or 256 (random); metric ``avg_throughput``.
- ``crowd-test``: crowded bottlenecks (``crowd.py``), N in {2, 4, 6, 8, 12, 16} x L in {5, 10, 20, 50} x
  seeds 0..9, limit 2L + 100 + 10 (N - 2); ``crowd-train``: the 16 training lengths x N in {2, 4, 6, 8}.

Training environments draw a fresh instance (start/goal seed) at every episode by default; the
reference fixed one instance per map per environment at construction (``instances="fixed"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from .crowd import CROWD_TEST_AGENTS, CROWD_TEST_LENGTHS, CROWD_TRAIN_AGENTS, crowd_episode_steps, crowd_layout
from .grid import GridEnv
from .layout import Layout
from .maps import bottleneck_layout

TRAIN_LENGTHS = (3, 4, 5, 6, 7, 8, 12, 16, 17, 18, 20, 21, 22, 23, 24, 27)
TEST_LENGTHS = tuple(range(3, 51)) + tuple(range(100, 1001, 100))
TEST_SEEDS = tuple(range(10))
TRAIN_EPISODE_STEPS = 512


def test_episode_steps(length: int) -> int:
    return 2 * length + 100


class Case(NamedTuple):
    """One evaluation episode: a map and instance of a task, and its episode limit."""

    length: int
    seed: int
    max_steps: int
    agents: int = 2
    task: str = "bottleneck"  # bottleneck | crowd | lifelong-mazes | lifelong-random (seed: the map's)


LIFELONG_AGENTS = (8, 16, 24, 32, 48, 64)
LIFELONG_SETTINGS = dict(collision_system="soft", on_target="restart", obs_radius=5)
LIFELONG_ENV_SEED = 0  # the benchmark's environment seed (starts, goals) on every map


def lifelong_map_name(case: Case) -> str:
    """The benchmark map of a lifelong case: seeds 0-127 are the validation maps, higher ones the
    training maps of the same kind."""
    from .benchmark_maps import SETS

    kind = case.task.removeprefix("lifelong-")
    prefix = "validation" if case.seed < 128 else "training"
    digits = len(str(max(SETS[f"{prefix}-{kind}"][1])))
    return f"{prefix}-{kind}-seed-{str(case.seed).zfill(digits)}"


def case_layout(case: Case) -> Layout:
    if case.task == "crowd":
        return crowd_layout(case.length, case.agents, case.seed, case.max_steps)
    if case.task.startswith("lifelong-"):
        from .benchmark_maps import benchmark_map
        from .layout import lifelong_goal_sequences, make_layout, random_starts_goals

        obstacles = benchmark_map(lifelong_map_name(case))
        starts, goals = random_starts_goals(obstacles, case.agents, LIFELONG_ENV_SEED)
        sequences = lifelong_goal_sequences(obstacles, goals, LIFELONG_ENV_SEED, case.max_steps + 1)
        return make_layout(obstacles, starts, sequences, case.max_steps)
    return bottleneck_layout(case.length, case.seed, case.max_steps)


def engine_settings(task: str) -> dict:
    return LIFELONG_SETTINGS if task.startswith("lifelong-") else ENGINE_SETTINGS


def task_radius(task: str) -> int:
    """The observation radius a task's policies see."""
    return engine_settings(task)["obs_radius"]


@dataclass(frozen=True)
class MapSet:
    name: str
    lengths: tuple[int, ...]
    seeds: tuple[int, ...] = TEST_SEEDS
    episode_limit: int | None = None
    """a fixed episode limit, or None for the test protocol's (2L + 100, or its crowd form)"""
    agents: tuple[int, ...] = (2,)
    task: str = "bottleneck"

    def episode_steps(self, length: int, agents: int = 2) -> int:
        if self.episode_limit:
            return self.episode_limit
        return crowd_episode_steps(length, agents) if self.task == "crowd" else test_episode_steps(length)

    def cases(self) -> list[Case]:
        return [Case(L, s, self.episode_steps(L, n), n, self.task) for n in self.agents for L in self.lengths
                for s in self.seeds]  # fmt: skip


QUICK_LENGTHS = (5, 20, 50, 100, 200)
MAP_SETS = {
    "bottleneck-test": MapSet("bottleneck-test", TEST_LENGTHS),
    "bottleneck-train": MapSet("bottleneck-train", TRAIN_LENGTHS, episode_limit=TRAIN_EPISODE_STEPS),
    "bottleneck-quick": MapSet("bottleneck-quick", QUICK_LENGTHS),
    "lifelong-mazes": MapSet("lifelong-mazes", (0,), tuple(range(128)), 128, LIFELONG_AGENTS, "lifelong-mazes"),
    "lifelong-random": MapSet("lifelong-random", (0,), tuple(range(128)), 256, LIFELONG_AGENTS, "lifelong-random"),
    "crowd-test": MapSet("crowd-test", CROWD_TEST_LENGTHS, agents=CROWD_TEST_AGENTS, task="crowd"),
    "crowd-train": MapSet(
        "crowd-train", TRAIN_LENGTHS, episode_limit=TRAIN_EPISODE_STEPS, agents=CROWD_TRAIN_AGENTS, task="crowd"
    ),
}
INSTANCES = ("fresh", "fixed")
ENGINE_SETTINGS = dict(collision_system="block_both", on_target="finish", obs_radius=2)


def train_map_cases(task: str, seeds: int, episode_steps: int) -> list[Case]:
    """The periodic evaluation of a training run: its task's training maps, test seeds 0..seeds-1
    (none for the corridor smoke task)."""
    if task == "bottleneck":
        return [Case(L, s, episode_steps) for L in TRAIN_LENGTHS for s in range(seeds)]
    if task == "crowd":
        return [Case(L, s, episode_steps, n, "crowd") for n in CROWD_TRAIN_AGENTS for L in TRAIN_LENGTHS
                for s in range(seeds)]  # fmt: skip
    if task.startswith("lifelong-"):  # the first training maps (never the validation maps), 64 agents
        return [Case(0, 128 + s, episode_steps, 64, task) for s in range(8 * seeds)]
    return []


def map_set(name: str) -> MapSet:
    if name not in MAP_SETS:
        raise ValueError(f"map set: unknown name {name!r}; valid: {', '.join(MAP_SETS)}")
    return MAP_SETS[name]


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
) -> GridEnv:
    """Training environments ``env_offset .. env_offset + num_envs - 1`` of ``total_envs`` (all, by
    default): environment g runs map ``lengths[g % len(lengths)]``. A process of a distributed run
    holds one slice; the slices together are exactly the environments of a one-process run."""
    if instances not in INSTANCES:
        raise ValueError(f"instances: unknown value {instances!r}; valid: {', '.join(INSTANCES)}")
    if num_envs < 1:
        raise ValueError(f"num_envs: must be >= 1, got {num_envs}")
    total_envs = total_envs or num_envs
    slot_length = [lengths[(env_offset + b) % len(lengths)] for b in range(num_envs)]
    first_seeds = np.random.default_rng(seed).integers(0, 2**31, size=total_envs)[env_offset : env_offset + num_envs]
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


def eval_env(
    cases: Sequence[Case | tuple[int, int, int]],
    *,
    observation: str = "srmt",
    reward: str = "sparse",
    device: str | torch.device = "cpu",
) -> GridEnv:
    """One environment per case (a ``Case``, or ``(length, seed, episode limit)`` of the Bottleneck),
    each run once (no auto-reset); fewer agents than the batch's most are padded."""
    cases = [c if isinstance(c, Case) else Case(*c) for c in cases]
    for c in cases:
        if c.task.startswith("lifelong-"):
            continue  # no corridor
        if not isinstance(c.length, (int, np.integer)) or c.length < 1:
            raise ValueError(f"length: the corridor length must be an integer >= 1, got {c.length!r}")
    tasks = {c.task for c in cases}
    if len(tasks) > 1:
        raise ValueError(f"cases: one task per batch, got {', '.join(sorted(tasks))}")
    layouts = [case_layout(c) for c in cases]
    settings = engine_settings(tasks.pop())
    return GridEnv(layouts, auto_reset=False, observation=observation, reward=reward, device=device, **settings)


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


def lifelong_train_env(
    num_envs: int,
    *,
    task: str = "lifelong-mazes",
    agents: int = 64,
    reward: str = "follower",
    seed: int = 0,
    episode_steps: int = TRAIN_EPISODE_STEPS,
    device: str | torch.device = "cpu",
    env_offset: int = 0,
) -> GridEnv:
    """Lifelong training on the benchmark's training maps (``training-mazes`` or ``training-random``):
    every episode a random training map with fresh POGEMA starts and goal sequences for ``agents``
    agents, on a 21 x 21 canvas (the largest map)."""
    from .benchmark_maps import SETS

    seeds = list(SETS["training-" + task.removeprefix("lifelong-")][1])

    def draw(rng: np.random.Generator) -> Layout:
        return case_layout(Case(0, int(rng.choice(seeds)), episode_steps, agents, task))

    rngs = [np.random.default_rng([seed, env_offset + b]) for b in range(num_envs)]
    return GridEnv([draw(r) for r in rngs], layout_fn=lambda b, rng: draw(rng), reward=reward, observation="srmt",
                   device=device, env_offset=env_offset, canvas_shape=(21, 21), num_agents=agents,
                   **LIFELONG_SETTINGS)  # fmt: skip


CORRIDOR = "a...A"
TASKS = ("bottleneck", "crowd", "corridor", "lifelong-mazes", "lifelong-random")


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
    from .layout import make_layout

    layout = make_layout(CORRIDOR, max_episode_steps=episode_steps)
    return GridEnv([layout] * num_envs, reward=reward, observation="srmt", device=device, env_offset=env_offset,
                   **ENGINE_SETTINGS)  # fmt: skip


def make_train_env(cfg, device: str | torch.device = "cpu", rank: int = 0, world: int = 1) -> GridEnv:
    """The training environments a ``TrainConfig`` asks for; with ``world`` processes, process
    ``rank``'s equal slice of them."""
    per_rank = cfg.num_envs // world
    offset = rank * per_rank
    if cfg.task == "bottleneck":
        return bottleneck_train_env(per_rank, reward=cfg.reward, instances=cfg.instances, seed=cfg.seed,
                                    episode_steps=cfg.episode_steps, device=device, env_offset=offset,
                                    total_envs=cfg.num_envs)  # fmt: skip
    if cfg.task == "crowd":
        return crowd_train_env(per_rank, reward=cfg.reward, seed=cfg.seed, episode_steps=cfg.episode_steps,
                               device=device, env_offset=offset)  # fmt: skip
    if cfg.task == "corridor":
        return corridor_train_env(per_rank, reward=cfg.reward, episode_steps=cfg.episode_steps, device=device,
                                  env_offset=offset)  # fmt: skip
    if cfg.task.startswith("lifelong-"):
        return lifelong_train_env(per_rank, task=cfg.task, agents=cfg.agents, reward=cfg.reward, seed=cfg.seed,
                                  episode_steps=cfg.episode_steps, device=device, env_offset=offset)  # fmt: skip
    raise ValueError(f"task: unknown name {cfg.task!r}; valid: {', '.join(TASKS)}")
