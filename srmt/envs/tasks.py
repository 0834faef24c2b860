"""The Bottleneck task's map sets and environments (SPEC section 3).

- ``bottleneck-train``: 16 maps, L in {3, 4, 5, 6, 7, 8, 12, 16, 17, 18, 20, 21, 22, 23, 24, 27},
  episode limit 512.
- ``bottleneck-test``: 58 maps, L = 3..50 and 100, 200, ..., 1000; limit 2L + 100; seeds 0..9.

Training environments draw a fresh instance (start/goal seed) at every episode by default; the
reference fixed one instance per map per environment at construction (``instances="fixed"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from .grid import GridEnv
from .maps import bottleneck_layout

TRAIN_LENGTHS = (3, 4, 5, 6, 7, 8, 12, 16, 17, 18, 20, 21, 22, 23, 24, 27)
TEST_LENGTHS = tuple(range(3, 51)) + tuple(range(100, 1001, 100))
TEST_SEEDS = tuple(range(10))
TRAIN_EPISODE_STEPS = 512


def test_episode_steps(length: int) -> int:
    return 2 * length + 100


@dataclass(frozen=True)
class MapSet:
    name: str
    lengths: tuple[int, ...]
    seeds: tuple[int, ...] = TEST_SEEDS
    episode_limit: int | None = None
    """a fixed episode limit, or None for the test protocol's 2L + 100"""

    def episode_steps(self, length: int) -> int:
        return self.episode_limit or test_episode_steps(length)


QUICK_LENGTHS = (5, 20, 50, 100, 200)
MAP_SETS = {
    "bottleneck-test": MapSet("bottleneck-test", TEST_LENGTHS),
    "bottleneck-train": MapSet("bottleneck-train", TRAIN_LENGTHS, episode_limit=TRAIN_EPISODE_STEPS),
    "bottleneck-quick": MapSet("bottleneck-quick", QUICK_LENGTHS),
}
INSTANCES = ("fresh", "fixed")
ENGINE_SETTINGS = dict(collision_system="block_both", on_target="finish", obs_radius=2)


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


def bottleneck_eval_env(
    cases: Sequence[tuple[int, int, int]],
    *,
    observation: str = "srmt",
    reward: str = "sparse",
    device: str | torch.device = "cpu",
) -> GridEnv:
    """One environment per ``(length, seed, episode limit)`` case, each run once (no auto-reset)."""
    for L, _, _ in cases:
        if not isinstance(L, (int, np.integer)) or L < 1:
            raise ValueError(f"length: the corridor length must be an integer >= 1, got {L!r}")
    layouts = [bottleneck_layout(int(L), int(s), int(steps)) for L, s, steps in cases]
    return GridEnv(layouts, auto_reset=False, observation=observation, reward=reward, device=device, **ENGINE_SETTINGS)


CORRIDOR = "a...A"
TASKS = ("bottleneck", "corridor")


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
    if cfg.task == "corridor":
        return corridor_train_env(per_rank, reward=cfg.reward, episode_steps=cfg.episode_steps, device=device,
                                  env_offset=offset)  # fmt: skip
    raise ValueError(f"task: unknown name {cfg.task!r}; valid: {', '.join(TASKS)}")
