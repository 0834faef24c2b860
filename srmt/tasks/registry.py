"""The task registry: task names to their modules' layouts, training environments and map sets.
Imported through ``srmt.tasks``, whose names load from here on first use."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..envs.grid import GridEnv
from ..envs.layout import Layout
from . import SUITE_ALIASES, suite_name
from .bottleneck import (
    ENGINE_SETTINGS,
    INSTANCES,
    QUICK_LENGTHS,
    TEST_LENGTHS,
    TEST_SEEDS,
    TRAIN_EPISODE_STEPS,
    TRAIN_LENGTHS,
    bottleneck_layout,
    bottleneck_train_env,
    test_episode_steps,
)
from .case import Case
from .corridor import corridor_train_env
from .crowd import (
    CROWD_TEST_AGENTS,
    CROWD_TEST_LENGTHS,
    CROWD_TRAIN_AGENTS,
    crowd_episode_steps,
    crowd_layout,
    crowd_train_env,
)
from .lifelong import (
    LIFELONG_AGENTS,
    LIFELONG_SETTINGS,
    WAREHOUSE_AGENTS,
    lifelong_layout,
    lifelong_train_env,
    warehouse_layout,
)
from .shapes import FAMILIES, SHAPE_LENGTHS, shape_episode_steps, shape_family, shape_layout

TASKS = ("bottleneck", "crowd", "corridor", "lifelong-mazes", "lifelong-random")
__all__ = [  # the tasks' names that the rest of srmt uses, in one place (through ``srmt.tasks``)
    "CROWD_TEST_AGENTS", "CROWD_TEST_LENGTHS", "CROWD_TRAIN_AGENTS", "ENGINE_SETTINGS", "INSTANCES", "LIFELONG_AGENTS",
    "LIFELONG_SETTINGS", "MAP_SETS", "QUICK_LENGTHS", "TASKS", "TEST_LENGTHS", "TEST_SEEDS", "TRAIN_EPISODE_STEPS",
    "TRAIN_LENGTHS", "Case", "MapSet", "bottleneck_layout", "bottleneck_train_env", "case_layout", "check_observation",
    "check_policy_fits",
    "corridor_train_env",
    "crowd_episode_steps", "crowd_layout", "crowd_train_env", "engine_settings", "eval_env", "lifelong_layout",
    "lifelong_train_env", "make_train_env", "map_set", "suite_name", "task_radius", "test_episode_steps",
    "train_map_cases", "SUITE_ALIASES", "WAREHOUSE_AGENTS", "warehouse_layout",
]  # fmt: skip


def case_layout(case: Case) -> Layout:
    if case.task.startswith("shapes-"):
        return shape_layout(shape_family(case.task), case.length, case.seed, case.max_steps)
    if case.task == "crowd":
        return crowd_layout(case.length, case.agents, case.seed, case.max_steps)
    if case.task == "lifelong-warehouse":
        return warehouse_layout(case.agents, case.seed, case.max_steps)
    if case.task.startswith("lifelong-"):
        return lifelong_layout(case.task.removeprefix("lifelong-"), case.seed, case.agents, case.max_steps)
    return bottleneck_layout(case.length, case.seed, case.max_steps)


def engine_settings(task: str) -> dict:
    return LIFELONG_SETTINGS if task.startswith("lifelong-") else ENGINE_SETTINGS


def task_radius(task: str, observation: str = "srmt") -> int:
    """The observation radius a task's policies see (Follower's observations: their own, e.g. 3)."""
    from ..envs.observe import observation_radius

    return observation_radius(observation, engine_settings(task)["obs_radius"])


def check_observation(task: str, model) -> None:
    """One-line errors where a network (``ModelConfig``) cannot see a task's observation."""
    from ..envs.observe import OBSERVATIONS, PLANNED, observation_channels

    obs = model.observation
    if obs not in OBSERVATIONS or obs == "pogema":
        valid = [name for name in OBSERVATIONS if name != "pogema"]
        raise ValueError(f"observation: unknown value {obs!r}; valid: {', '.join(valid)}")
    if obs in PLANNED and not task.startswith("lifelong-"):
        raise ValueError(f"observation: {obs} (Follower's planner) is for the lifelong tasks, not {task}")
    radius = task_radius(task, obs)
    if model.obs_radius != radius:
        raise ValueError(f"obs_radius: the {_described(task, obs)} observes radius {radius}, got {model.obs_radius}")
    if model.obs_channels != observation_channels(obs):
        raise ValueError(f"obs_channels: the {obs} observation has {observation_channels(obs)} channels, "
                         f"got {model.obs_channels}")  # fmt: skip


def _described(task: str, observation: str) -> str:
    return f"{task} task" + (f" with the {observation} observation" if observation != "srmt" else "")


def check_policy_fits(trained_task: str, obs_radius: int, tasks: Sequence[str], what: str,
                      observation: str = "srmt") -> None:  # fmt: skip
    """Refuses, before any episode runs, a policy trained on ``trained_task`` with ``obs_radius`` for
    tasks whose engine settings (collisions, what happens at a goal) or observation radius differ;
    the error names the suites that do fit."""

    def fits(task: str) -> bool:
        same = engine_settings(task) == engine_settings(trained_task)
        return same and task_radius(task, observation) == obs_radius and (observation == "srmt" or
                                                                         task.startswith("lifelong-"))  # fmt: skip

    for task in sorted(set(tasks)):
        if not fits(task):
            s = engine_settings(task)
            good = [name for name, ms in MAP_SETS.items() if fits(ms.task)]
            seen = f"the {observation} observation at radius" if observation != "srmt" else "observation radius"
            raise ValueError(
                f"{what}: trained on {trained_task} with {seen} {obs_radius}, it cannot play {task} "
                f"(radius {task_radius(task, observation)}, {s['collision_system']} collisions, "
                f"{s['on_target']} at goals); it fits {', '.join(good) or 'no suite of srmt'}"
            )


@dataclass(frozen=True)
class MapSet:
    name: str
    lengths: tuple[int, ...]
    seeds: tuple[int, ...] = TEST_SEEDS
    episode_limit: int | None = None
    """a fixed episode limit, or None for the test protocol's (2L + 100, or its crowd form)"""
    agents: tuple[int, ...] = (2,)
    task: str = "bottleneck"
    families: tuple[str, ...] = ()
    """the unseen geometries' families (task ``shapes``): one case per family x length x seed"""

    def episode_steps(self, length: int, agents: int = 2, task: str | None = None) -> int:
        task = task or self.task
        if self.episode_limit:
            return self.episode_limit
        if task.startswith("shapes-"):
            return shape_episode_steps(shape_family(task), length)
        return crowd_episode_steps(length, agents) if task == "crowd" else test_episode_steps(length)

    def cases(self) -> list[Case]:
        tasks = [f"shapes-{f}" for f in self.families] or [self.task]
        return [Case(L, s, self.episode_steps(L, n, t), n, t) for t in tasks for n in self.agents for L in self.lengths
                for s in self.seeds]  # fmt: skip


MAP_SETS = {
    "bottleneck-test": MapSet("bottleneck-test", TEST_LENGTHS),
    "bottleneck-train": MapSet("bottleneck-train", TRAIN_LENGTHS, episode_limit=TRAIN_EPISODE_STEPS),
    "bottleneck-quick": MapSet("bottleneck-quick", QUICK_LENGTHS),
    "lifelong-mazes": MapSet("lifelong-mazes", (0,), tuple(range(128)), 128, LIFELONG_AGENTS, "lifelong-mazes"),
    "lifelong-random": MapSet("lifelong-random", (0,), tuple(range(128)), 256, LIFELONG_AGENTS, "lifelong-random"),
    "lifelong-warehouse": MapSet(
        "lifelong-warehouse", (0,), tuple(range(128)), 256, WAREHOUSE_AGENTS, "lifelong-warehouse"
    ),  # the seeds are environment seeds on the one map
    "crowd-test": MapSet("crowd-test", CROWD_TEST_LENGTHS, agents=CROWD_TEST_AGENTS, task="crowd"),
    "bottleneck-shapes": MapSet("bottleneck-shapes", SHAPE_LENGTHS, task="shapes", families=FAMILIES),
    "crowd-train": MapSet(
        "crowd-train", TRAIN_LENGTHS, episode_limit=TRAIN_EPISODE_STEPS, agents=CROWD_TRAIN_AGENTS, task="crowd"
    ),
}


def train_map_cases(task: str, seeds: int, episode_steps: int) -> list[Case]:
    """The periodic evaluation of a training run: its task's training maps, test seeds 0..seeds-1
    (none for the corridor smoke task)."""
    if task == "bottleneck":
        return [Case(L, s, episode_steps) for L in TRAIN_LENGTHS for s in range(seeds)]
    if task == "crowd":
        return [Case(L, s, episode_steps, n, "crowd") for n in CROWD_TRAIN_AGENTS for L in TRAIN_LENGTHS
                for s in range(seeds)]  # fmt: skip
    if task.startswith("lifelong-"):
        # The first training maps (never the validation maps), 64 agents, episodes as long as the
        # benchmark's validation episodes of that map set (128 steps on mazes), not the training
        # episodes: 8 environments make a small batch, slow per agent-step, and a throughput needs
        # no long episode.
        steps = MAP_SETS[task].episode_steps(0, 64) if task in MAP_SETS else episode_steps
        return [Case(0, 128 + s, steps, 64, task) for s in range(8 * seeds)]
    return []


def map_set(name: str) -> MapSet:
    name = suite_name(name)
    if name not in MAP_SETS:
        raise ValueError(f"map set: unknown name {name!r}; valid: {', '.join(MAP_SETS)}")
    return MAP_SETS[name]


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
    tasks = sorted({c.task for c in cases})
    if len({tuple(sorted(engine_settings(t).items())) for t in tasks}) > 1:  # the shapes' families share one
        raise ValueError(f"cases: one engine setting per batch, got the tasks {', '.join(tasks)}")
    layouts = [case_layout(c) for c in cases]
    settings = engine_settings(tasks[0])
    return GridEnv(layouts, auto_reset=False, observation=observation, reward=reward, device=device, **settings)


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
                                  observation=cfg.model.observation, episode_steps=cfg.episode_steps, device=device,
                                  env_offset=offset)  # fmt: skip
    raise ValueError(f"task: unknown name {cfg.task!r}; valid: {', '.join(TASKS)}")
