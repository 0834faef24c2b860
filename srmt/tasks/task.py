"""What the rest of srmt knows of a task: one ``Task`` object per task, defined in the task's own module
and found by name through the registry (``srmt.tasks.get_task``). Adding a task is adding one module with
one subclass (and its name in ``registry.TASK_OBJECTS``); the evaluator, the records, the renderer, the
trainer and the pogema runner ask the object and switch on no task names.

A task answers:
- ``settings``: the engine's rules (collisions, what happens at a goal, observation radius), from which
  the observation radius of its policies follows (``obs_radius``);
- ``layout(case)``: the map, starts and goals of one evaluation case;
- ``episode_steps(length, agents)``: its test protocol's episode limit;
- ``record_grid(case)``: the ``env_grid_search`` fields of its records (pogema-toolbox's format);
- ``pogema_grid(case, layout)``: the same episode as pogema's ``GridConfig`` arguments;
- ``train_env(cfg, ...)`` and ``train_cases(...)``: its training environments and the cases of a
  training run's periodic evaluation (tasks without training environments refuse ``train_env``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .case import Case

if TYPE_CHECKING:
    import torch

    from ..envs.grid import GridEnv
    from ..envs.layout import Layout


class Task:
    name: str = ""
    settings: dict = {}
    trainable: bool = False
    """has training environments (a value of ``--task``)"""

    @property
    def lifelong(self) -> bool:
        """Agents get a new goal on arrival (metric: throughput), rather than finish (CSR, ISR)."""
        return self.settings["on_target"] == "restart"

    @property
    def planned_observation(self) -> bool:
        """Whether Follower's observations (``envs/observe.py``'s FOLLOWER_RADIUS) apply: they are built
        for lifelong goals."""
        return self.lifelong

    def obs_radius(self, observation: str = "srmt") -> int:
        """The observation radius this task's policies see (Follower's observations: their own, e.g. 3)."""
        from ..envs.observe import observation_radius

        return observation_radius(observation, self.settings["obs_radius"])

    def layout(self, case: Case) -> Layout:
        raise NotImplementedError

    def episode_steps(self, length: int, agents: int = 2) -> int:
        raise NotImplementedError

    def record_grid(self, case: Case) -> dict:
        raise NotImplementedError

    def episode_salt(self, case: Case) -> int:
        """Added to a case's per-episode sampling seed (``eval/runner.py``): cases that differ in more
        than length and seed get streams of their own."""
        return 0

    def pogema_grid(self, case: Case, layout: Layout) -> dict:
        """Keyword arguments of pogema's ``GridConfig`` for this case: by default the layout's map, starts
        and first goals."""
        return dict(map=layout.obstacles.astype(int).tolist(), agents_xy=layout.starts.tolist(),
                    targets_xy=layout.goals[:, 0].tolist(), max_episode_steps=case.max_steps, seed=case.seed,
                    **self.settings)  # fmt: skip

    def train_env(self, cfg, num_envs: int, env_offset: int, device: str | torch.device) -> GridEnv:
        """Environments ``env_offset .. env_offset + num_envs - 1`` of the ``cfg.num_envs`` a
        ``TrainConfig`` trains on."""
        raise ValueError(f"task: {self.name} has no training environments")

    def train_cases(self, seeds: int, episode_steps: int) -> list[Case]:
        """The cases of a training run's periodic evaluation (``seeds`` instances per map)."""
        return []

    def __repr__(self) -> str:
        return f"<task {self.name}>"
