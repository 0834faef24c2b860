"""MAMBA's replay: environment steps in a ring, sampled as fixed-length sequences of one environment.

Each row is one step of all B environments: observation (flattened, int8), action, per-agent reward,
``done`` (the agent's episode ended with this step), ``alive`` (the agent acted; MAMBA's "fake" is its
negation) and ``first`` (the environment's episode started at this row: the world model's state
resets there). A sequence may run across an episode boundary (``first`` resets it) but never across
the write head.
"""

from __future__ import annotations

import torch


class SequenceReplay:
    def __init__(self, capacity_steps: int, envs: int, agents: int, obs_dim: int, device: torch.device | str = "cpu"):
        self.rows = max(1, capacity_steps // envs)  # capacity in environment steps, B per row
        R, B, N, dev = self.rows, envs, agents, device
        self.obs = torch.zeros(R, B, N, obs_dim, dtype=torch.int8, device=dev)
        self.action = torch.zeros(R, B, N, dtype=torch.int8, device=dev)
        self.reward = torch.zeros(R, B, N, device=dev)
        self.done = torch.zeros(R, B, N, dtype=torch.bool, device=dev)
        self.alive = torch.zeros(R, B, N, dtype=torch.bool, device=dev)
        self.first = torch.zeros(R, B, dtype=torch.bool, device=dev)
        self.head = 0
        self.size = 0  # rows written, up to self.rows
        self.envs = B

    @property
    def env_steps(self) -> int:
        return self.size * self.envs

    def add(self, obs, action, reward, done, alive, first) -> None:
        """One step of every environment: obs (B, N, obs_dim), action/reward/done/alive (B, N), first (B,)."""
        i = self.head
        self.obs[i], self.action[i], self.reward[i] = obs.to(torch.int8), action.to(torch.int8), reward
        self.done[i], self.alive[i], self.first[i] = done, alive, first
        self.head = (self.head + 1) % self.rows
        self.size = min(self.size + 1, self.rows)

    def sample(self, batch: int, length: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """``batch`` sequences of ``length`` consecutive rows of one environment each, time-major:
        obs (L, batch, N, obs_dim) float, action (L, batch, N) long, reward, done, alive (L, batch, N),
        first (L, batch) with row 0 always a start (every sequence begins from the zero state)."""
        if length > self.size:
            raise ValueError(f"replay: sequences of {length} steps asked for, {self.size} stored")
        oldest = self.head if self.size == self.rows else 0  # sequences start after the write head
        offset = torch.randint(0, self.size - length + 1, (batch,), generator=generator)
        env = torch.randint(0, self.envs, (batch,), generator=generator)
        rows = (oldest + offset[None, :] + torch.arange(length)[:, None]) % self.rows  # (L, batch)
        rows, env = rows.to(self.obs.device), env.to(self.obs.device)[None, :]
        first = self.first[rows, env].clone()
        first[0] = True
        return {
            "obs": self.obs[rows, env].float(),
            "action": self.action[rows, env].long(),
            "reward": self.reward[rows, env],
            "done": self.done[rows, env],
            "alive": self.alive[rows, env],
            "first": first,
        }
