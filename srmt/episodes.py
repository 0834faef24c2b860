"""Episode bookkeeping that every loop over an auto-resetting ``GridEnv`` shares: which agents act,
which cores start afresh, each environment's running return, and the finished episodes' metrics."""

from __future__ import annotations

import torch

from .envs.grid import GridEnv


def episode_keys(env: GridEnv) -> tuple[str, ...]:
    """The metrics a finished episode of ``env`` reports: throughput for lifelong tasks, success and
    length for episodic ones."""
    return ("avg_throughput",) if env.on_target == "restart" else ("CSR", "ISR", "ep_length")


class EpisodeStats:
    """Running sums of finished episodes' metrics (``keys``, and the mean per-agent return), read and
    cleared by the logger."""

    def __init__(self, device: torch.device | str = "cpu", keys: tuple[str, ...] = ("CSR", "ISR", "ep_length")):
        self.device, self.keys = device, (*keys, "reward")
        self.clear()

    def clear(self) -> None:
        self.count = 0
        self.sums: dict[str, float] = {}

    def add(self, episode: dict[str, torch.Tensor], returns: torch.Tensor) -> None:
        self.count += len(episode["env_ids"])
        for key in self.keys[:-1]:
            self.sums[key] = self.sums.get(key, 0.0) + float(episode[key].sum())
        self.sums["reward"] = self.sums.get("reward", 0.0) + float(returns.sum())

    def means(self) -> dict[str, float]:
        return {k: v / self.count for k, v in self.sums.items()} if self.count else {}

    def global_means(self, all_sum) -> tuple[dict[str, float], int]:
        """Means and count over the episodes of every process (``all_sum`` sums over processes)."""
        values = [float(self.count)] + [self.sums.get(k, 0.0) for k in self.keys]
        totals = all_sum(torch.tensor(values, dtype=torch.float64, device=self.device)).cpu()
        count = int(totals[0])
        return ({k: float(v) / count for k, v in zip(self.keys, totals[1:])} if count else {}), count


class EpisodeTracker:
    """The flags every loop over the engine feeds its policy (collectors, the evaluator, the recorder),
    kept across steps.

    Before a step, ``active`` (B, N) are the agents that act and ``reset`` (B, N) the agents whose core
    starts afresh (every agent at its episode's first step). ``after_step`` takes the step's reward
    (B, N) and ``info``, adds the acting agents' mean reward to each environment's return, closes the
    episodes that finished into ``stats`` (its own, or one kept across trackers) and moves the flags
    on; it returns how many finished. Each environment's first finished episode also stays in
    ``results`` (metric -> (B,), NaN until it ends; ``recorded`` (B,) says which have): what an
    evaluation of an engine without auto-reset reads, where a finished environment keeps reporting
    its episode."""

    def __init__(self, env: GridEnv, info: dict, stats: EpisodeStats | None = None):
        self.env = env
        self.active = info["active"].clone()
        self.reset = env.exists.clone()
        self.returns = torch.zeros(env.B, device=env.device)
        self.stats = stats if stats is not None else EpisodeStats(env.device, episode_keys(env))
        self.recorded = torch.zeros(env.B, dtype=torch.bool, device=env.device)
        self.results: dict[str, torch.Tensor] = {}

    @property
    def first(self) -> torch.Tensor:
        """(B,) bool: the coming step is the first of its environment's episode."""
        return self.reset.any(1)

    def after_step(self, reward: torch.Tensor, info: dict) -> int:
        env = self.env
        self.returns += (reward * self.active).sum(1) / env.exists.sum(1)
        finished = 0
        if "episode" in info:
            episode = info["episode"]
            ids = episode["env_ids"]
            self.stats.add(episode, self.returns[ids])
            self.returns[ids] = 0.0
            finished = len(ids)
            fresh = ~self.recorded[ids]
            for key, value in episode.items():
                if key != "env_ids":
                    column = self.results.setdefault(key, torch.full((env.B,), float("nan"), device=env.device))
                    column[ids[fresh]] = value[fresh].to(column.dtype)
            self.recorded[ids[fresh]] = True
        self.reset = info["done"][:, None] & env.exists
        self.active = info["active"].clone()
        return finished
