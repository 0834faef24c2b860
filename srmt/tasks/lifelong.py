"""Lifelong MAPF on the POGEMA benchmark's maps (``benchmark_maps.py``): agents get a new goal on
arrival. Protocol: ``restart``, ``soft`` collisions, radius 5, metric ``avg_throughput``.

- mazes and random: 128 maps each, starts and goal sequences of POGEMA's generator with seed 0,
  N in {8, 16, 24, 32, 48, 64}, 128 steps (mazes) or 256 (random);
- warehouse: the one ``wfi_warehouse`` map (33 x 46), environment seeds 0..127, N in {32, 64, ..., 192},
  256 steps; agents start on the map's start cells and draw goals from its goal cells, as POGEMA does
  for maps that list them.

Training: a random map of the benchmark's training set each episode.
"""

from __future__ import annotations

import numpy as np
import torch

from ..envs.grid import GridEnv
from ..envs.layout import Layout
from .bottleneck import TRAIN_EPISODE_STEPS
from .case import Case
from .task import Task

LIFELONG_AGENTS = (8, 16, 24, 32, 48, 64)
LIFELONG_SETTINGS = dict(collision_system="soft", on_target="restart", obs_radius=5)
LIFELONG_ENV_SEED = 0  # the benchmark's environment seed (starts, goals) on every map
WAREHOUSE_AGENTS = (32, 64, 96, 128, 160, 192)
WAREHOUSE = "wfi_warehouse"
VALIDATION_STEPS = {"mazes": 128, "random": 256}  # the benchmark's episode limits per map set
WAREHOUSE_STEPS = 256


def lifelong_map_name(kind: str, map_seed: int) -> str:
    """The benchmark map of a ``kind`` (mazes or random) seed: seeds 0-127 are the validation maps,
    higher ones the training maps of the same kind."""
    from .benchmark_maps import SETS

    prefix = "validation" if map_seed < 128 else "training"
    digits = len(str(max(SETS[f"{prefix}-{kind}"][1])))
    return f"{prefix}-{kind}-seed-{str(map_seed).zfill(digits)}"


def lifelong_layout(kind: str, map_seed: int, agents: int, max_steps: int) -> Layout:
    """A lifelong instance: the benchmark map (``kind`` mazes or random; seeds 0-127 the validation maps,
    higher ones the training maps), POGEMA's starts and goal sequences for ``agents`` agents."""
    from ..envs.layout import lifelong_goal_sequences, make_layout, random_starts_goals
    from .benchmark_maps import benchmark_map

    obstacles = benchmark_map(lifelong_map_name(kind, map_seed))
    starts, goals = random_starts_goals(obstacles, agents, LIFELONG_ENV_SEED)
    sequences = lifelong_goal_sequences(obstacles, goals, LIFELONG_ENV_SEED, max_steps + 1)
    return make_layout(obstacles, starts, sequences, max_steps)


def warehouse_layout(agents: int, seed: int, max_steps: int) -> Layout:
    """POGEMA's instance of the warehouse for an environment seed: ``default_rng(seed)`` shuffles the
    possible starts, then the possible goals (each in row-major order), and the first ``agents`` of each
    are the starts and first goals; later goals are drawn from the shuffled goal cells."""
    from ..envs.layout import lifelong_goal_sequences, make_layout
    from .benchmark_maps import WFI_WAREHOUSE

    rows = WFI_WAREHOUSE.split()
    starts = [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch in ".@"]
    goals = [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch in ".$"]
    if agents > min(len(starts), len(goals)):
        raise ValueError(f"agents: the warehouse has room for {min(len(starts), len(goals))}, got {agents}")
    rng = np.random.default_rng(seed)
    rng.shuffle(starts)  # Python lists, shuffled in place exactly as POGEMA shuffles its own
    rng.shuffle(goals)
    obstacles = np.array([[ch == "#" for ch in row] for row in rows])
    targets = np.array(goals, dtype=np.int64)
    sequences = lifelong_goal_sequences(obstacles, targets[:agents], seed, max_steps + 1, targets=targets,
                                        obs_radius=LIFELONG_SETTINGS["obs_radius"])  # fmt: skip
    return make_layout(obstacles, np.array(starts[:agents], dtype=np.int64), sequences, max_steps)


def lifelong_train_env(
    num_envs: int,
    *,
    task: str = "lifelong-mazes",
    agents: int = 64,
    reward: str = "follower",
    observation: str = "srmt",
    seed: int = 0,
    episode_steps: int = TRAIN_EPISODE_STEPS,
    device: str | torch.device = "cpu",
    env_offset: int = 0,
    collisions: str = "",
) -> GridEnv:
    """Lifelong training on the benchmark's training maps (``training-mazes`` or ``training-random``):
    every episode a random training map with fresh POGEMA starts and goal sequences for ``agents``
    agents, on a 21 x 21 canvas (the largest map). ``observation``: srmt (shortest paths) or one of Follower's
    (``follower``: its planner's paths, radius 3; see ``envs/observe.py``). ``collisions``: a collision system
    other than the benchmark's soft one (Follower trained with priority)."""
    from .benchmark_maps import SETS

    seeds = list(SETS["training-" + task.removeprefix("lifelong-")][1])

    def draw(rng: np.random.Generator) -> Layout:
        return lifelong_layout(task.removeprefix("lifelong-"), int(rng.choice(seeds)), agents, episode_steps)

    rngs = [np.random.default_rng([seed, env_offset + b]) for b in range(num_envs)]
    settings = dict(LIFELONG_SETTINGS, collision_system=collisions or LIFELONG_SETTINGS["collision_system"])
    return GridEnv([draw(r) for r in rngs], layout_fn=lambda b, rng: draw(rng), reward=reward, observation=observation,
                   device=device, env_offset=env_offset, canvas_shape=(21, 21), num_agents=agents,
                   **settings)  # fmt: skip


class LifelongTask(Task):
    """The benchmark's mazes or random maps (``kind``): seeds 0-127 of a case are the validation maps,
    higher ones the training maps; every map has the benchmark's environment seed 0."""

    settings = LIFELONG_SETTINGS
    trainable = True

    def __init__(self, kind: str):
        self.kind = kind
        self.name = f"lifelong-{kind}"

    def layout(self, case: Case) -> Layout:
        return lifelong_layout(self.kind, case.seed, case.agents, case.max_steps)

    def episode_steps(self, length: int = 0, agents: int = 64) -> int:
        return VALIDATION_STEPS[self.kind]

    def record_grid(self, case: Case) -> dict:
        return {"map_name": lifelong_map_name(self.kind, case.seed), "num_agents": case.agents}

    def pogema_grid(self, case: Case, layout: Layout) -> dict:
        # pogema draws the starts and goals from the map and environment seed, as ours replicate
        from .benchmark_maps import benchmark_map, to_ascii

        grid = to_ascii(benchmark_map(lifelong_map_name(self.kind, case.seed)))
        return dict(map=grid, num_agents=case.agents, seed=LIFELONG_ENV_SEED, max_episode_steps=case.max_steps,
                    **self.settings)  # fmt: skip

    def train_env(self, cfg, num_envs: int, env_offset: int, device: str | torch.device) -> GridEnv:
        return lifelong_train_env(num_envs, task=self.name, agents=cfg.agents, reward=cfg.reward, seed=cfg.seed,
                                  observation=cfg.model.observation, episode_steps=cfg.episode_steps, device=device,
                                  env_offset=env_offset, collisions=cfg.collisions)  # fmt: skip

    def train_cases(self, seeds: int, episode_steps: int) -> list[Case]:
        # The first training maps (never the validation maps), 64 agents, episodes as long as the
        # benchmark's validation episodes of this map set (128 steps on mazes), not the training
        # episodes: 8 environments make a small batch, slow per agent-step, and a throughput needs
        # no long episode.
        return [Case(0, 128 + s, self.episode_steps(), 64, self.name) for s in range(8 * seeds)]


class WarehouseTask(Task):
    """The one ``wfi_warehouse`` map; a case's seed is the environment's (starts and goals). Zero-shot only."""

    name = "lifelong-warehouse"
    settings = LIFELONG_SETTINGS

    def layout(self, case: Case) -> Layout:
        return warehouse_layout(case.agents, case.seed, case.max_steps)

    def episode_steps(self, length: int = 0, agents: int = 192) -> int:
        return WAREHOUSE_STEPS

    def record_grid(self, case: Case) -> dict:  # the benchmark's records keep the seed
        return {"map_name": WAREHOUSE, "num_agents": case.agents, "seed": case.seed}

    def pogema_grid(self, case: Case, layout: Layout) -> dict:
        from .benchmark_maps import WFI_WAREHOUSE

        return dict(map=WFI_WAREHOUSE, num_agents=case.agents, seed=case.seed, max_episode_steps=case.max_steps,
                    **self.settings)  # fmt: skip


LIFELONG_TASKS = (LifelongTask("mazes"), LifelongTask("random"), WarehouseTask())
