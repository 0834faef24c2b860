"""The task registry: task names to their ``Task`` objects (``task.py``, one per task module) and the map
sets played on them. Imported through ``srmt.tasks``, whose names load from here on first use."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..envs.grid import GridEnv
from ..envs.layout import Layout
from . import SUITE_ALIASES, TRAIN_TASKS, suite_name
from .bottleneck import (
    BOTTLENECK,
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
from .corridor import CORRIDOR_TASK, corridor_train_env
from .crowd import (
    CROWD,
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
    LIFELONG_TASKS,
    WAREHOUSE_AGENTS,
    lifelong_layout,
    lifelong_train_env,
    warehouse_layout,
)
from .shapes import FAMILIES, SHAPE_LENGTHS, SHAPE_TASKS
from .task import Task

# Every task, by name. A new task: its module with its Task object, and the object here.
TASK_OBJECTS: dict[str, Task] = {t.name: t for t in (BOTTLENECK, CROWD, CORRIDOR_TASK, *LIFELONG_TASKS, *SHAPE_TASKS)}
TASKS = tuple(name for name, t in TASK_OBJECTS.items() if t.trainable)  # the values of ``--task``
if TASKS != TRAIN_TASKS:  # the light copy that config.py and the CLI's help read without importing torch
    raise ImportError(f"srmt.tasks.TRAIN_TASKS {TRAIN_TASKS} differs from the trainable tasks {TASKS}")
__all__ = [  # the tasks' names that the rest of srmt uses, in one place (through ``srmt.tasks``)
    "bottleneck_layout", "bottleneck_train_env", "Case", "case_layout", "check_observation", "check_policy_fits",
    "corridor_train_env", "crowd_episode_steps", "crowd_layout", "CROWD_TEST_AGENTS", "CROWD_TEST_LENGTHS",
    "CROWD_TRAIN_AGENTS", "crowd_train_env", "ENGINE_SETTINGS", "engine_settings", "eval_env", "get_task",
    "INSTANCES", "LIFELONG_AGENTS", "lifelong_layout", "LIFELONG_SETTINGS", "lifelong_train_env", "make_train_env",
    "map_set", "MAP_SETS", "MapSet", "QUICK_LENGTHS", "SUITE_ALIASES", "suite_name", "Task", "TASK_OBJECTS",
    "task_radius", "TASKS", "test_episode_steps", "TEST_LENGTHS", "TEST_SEEDS", "TRAIN_EPISODE_STEPS",
    "TRAIN_LENGTHS", "train_map_cases", "WAREHOUSE_AGENTS", "warehouse_layout",
]  # fmt: skip


def get_task(name: str) -> Task:
    """The ``Task`` object of a task name (``bottleneck``, ``lifelong-mazes``, ``shapes-zigzag``, ...)."""
    try:
        return TASK_OBJECTS[name]
    except (KeyError, TypeError):
        raise ValueError(f"task: unknown name {name!r}; valid: {', '.join(TASK_OBJECTS)}") from None


def case_layout(case: Case) -> Layout:
    return get_task(case.task).layout(case)


def engine_settings(task: str) -> dict:
    return get_task(task).settings


def task_radius(task: str, observation: str = "srmt") -> int:
    """The observation radius a task's policies see (Follower's observations: their own, e.g. 3)."""
    return get_task(task).obs_radius(observation)


def check_observation(task: str, model) -> None:
    """One-line errors where a network (``ModelConfig``) cannot see a task's observation."""
    from ..envs.observe import FOLLOWER_RADIUS, OBSERVATIONS, observation_channels

    obs = model.observation
    if obs not in OBSERVATIONS or obs == "pogema":
        valid = [name for name in OBSERVATIONS if name != "pogema"]
        raise ValueError(f"observation: unknown value {obs!r}; valid: {', '.join(valid)}")
    if obs in FOLLOWER_RADIUS and not get_task(task).planned_observation:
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
        from ..envs.observe import FOLLOWER_RADIUS

        seen = observation not in FOLLOWER_RADIUS or get_task(task).planned_observation
        return same and seen and task_radius(task, observation) == obs_radius

    for task in sorted(set(tasks)):
        if not fits(task):
            s = engine_settings(task)
            good = [name for name, ms in MAP_SETS.items() if all(fits(t) for t in ms.case_tasks())]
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
        return self.episode_limit or get_task(task or self.task).episode_steps(length, agents)

    def case_tasks(self) -> list[str]:
        """The tasks of its cases: one per unseen geometry's family, else the set's task."""
        return [f"shapes-{f}" for f in self.families] or [self.task]

    def cases(self) -> list[Case]:
        tasks = self.case_tasks()
        return [Case(L, s, self.episode_steps(L, n, t), n, t) for t in tasks for n in self.agents for L in self.lengths
                for s in self.seeds]  # fmt: skip


MAP_SETS = {
    "bottleneck-test": MapSet("bottleneck-test", TEST_LENGTHS),
    "bottleneck-train": MapSet("bottleneck-train", TRAIN_LENGTHS, episode_limit=TRAIN_EPISODE_STEPS),
    "bottleneck-quick": MapSet("bottleneck-quick", QUICK_LENGTHS),
    # the lifelong sets' episode limits are their tasks' (``episode_limit`` None); the warehouse's seeds
    # are environment seeds on the one map
    "lifelong-mazes": MapSet("lifelong-mazes", (0,), tuple(range(128)), None, LIFELONG_AGENTS, "lifelong-mazes"),
    "lifelong-random": MapSet("lifelong-random", (0,), tuple(range(128)), None, LIFELONG_AGENTS, "lifelong-random"),
    # the first 128 training maps of each kind, played as the validation maps are: a held-in set to tune a
    # setting on without looking at the validation maps (their ``--maps`` numbers are 128-255)
    "lifelong-mazes-train": MapSet(
        "lifelong-mazes-train", (0,), tuple(range(128, 256)), None, LIFELONG_AGENTS, "lifelong-mazes"
    ),  # fmt: skip
    "lifelong-random-train": MapSet(
        "lifelong-random-train", (0,), tuple(range(128, 256)), None, LIFELONG_AGENTS, "lifelong-random"
    ),  # fmt: skip
    "lifelong-warehouse": MapSet(
        "lifelong-warehouse", (0,), tuple(range(128)), None, WAREHOUSE_AGENTS, "lifelong-warehouse"
    ),  # fmt: skip
    "crowd-test": MapSet("crowd-test", CROWD_TEST_LENGTHS, agents=CROWD_TEST_AGENTS, task="crowd"),
    "bottleneck-shapes": MapSet("bottleneck-shapes", SHAPE_LENGTHS, task="shapes", families=FAMILIES),
    "crowd-train": MapSet(
        "crowd-train", TRAIN_LENGTHS, episode_limit=TRAIN_EPISODE_STEPS, agents=CROWD_TRAIN_AGENTS, task="crowd"
    ),
}


def train_map_cases(task: str, seeds: int, episode_steps: int) -> list[Case]:
    """The periodic evaluation of a training run: its task's training maps, test seeds 0..seeds-1
    (none for the corridor smoke task)."""
    return get_task(task).train_cases(seeds, episode_steps)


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
    task = get_task(cfg.task)
    if not task.trainable:
        raise ValueError(f"task: {cfg.task} has no training environments; valid: {', '.join(TASKS)}")
    per_rank = cfg.num_envs // world
    return task.train_env(cfg, per_rank, rank * per_rank, device)
