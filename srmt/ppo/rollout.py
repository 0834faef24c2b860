"""Collecting T steps of all B environments x N agents with the current policy."""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..envs.grid import GridEnv
from ..eval.sampling import gumbel_noise
from ..models.policy import NUM_ACTIONS, ActorCritic


class Rollout(NamedTuple):
    obs: torch.Tensor  # (T, B, N, C, S, S)
    actions: torch.Tensor  # (T, B, N) long
    log_prob: torch.Tensor  # (T, B, N)
    value: torch.Tensor  # (T, B, N)
    reward: torch.Tensor  # (T, B, N), truncation already bootstrapped in
    ends: torch.Tensor  # (T, B, N) bool: the agent's episode ended with this step
    reset: torch.Tensor  # (T, B, N) bool: first step of an episode (the core resets)
    active: torch.Tensor  # (T, B, N) bool: the agent acted
    state0: torch.Tensor  # (B, N, state_dim): core state before the first step
    next_value: torch.Tensor  # (B, N)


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


class RolloutWorker:
    """Steps the environments with the policy. Actions are sampled from a counter-based stream per
    environment (its global index, the run's seed and the step count), not from one shared generator,
    so that an environment's actions do not depend on how the environments are split between the
    processes of a distributed run."""

    def __init__(self, env: GridEnv, policy: ActorCritic, gamma: float, seed: int, sample_seed: int, step: int = 0):
        self.env, self.policy, self.gamma = env, policy, gamma
        global_ids = torch.arange(env.B, device=env.device) + env.env_offset
        self.stream = (sample_seed * 1_000_003 + global_ids * 7919) % 2**31  # (B,) one stream per environment
        self.step = step
        self.obs, info = env.reset(seed=seed)
        self.state = policy.initial_state(env.B, env.N, env.device)
        self.reset = env.exists.clone()
        self.active = info["active"].clone()
        self.returns = torch.zeros(env.B, device=env.device)
        lifelong = env.on_target == "restart"
        self.stats = EpisodeStats(env.device, ("avg_throughput",) if lifelong else ("CSR", "ISR", "ep_length"))

    @torch.inference_mode()
    def collect(self, T: int) -> Rollout:
        env, policy = self.env, self.policy
        state0 = self.state.clone()
        obs, actions, log_prob, value, reward, ends, resets, actives = ([] for _ in range(8))
        steps = torch.arange(self.step, self.step + T, device=env.device)
        noises = gumbel_noise(self.stream, steps, env.N, NUM_ACTIONS)  # (T, B, N, A), each step's as before
        for noise in noises:
            out = policy.act(self.obs, self.state, self.reset, self.active, gumbel=noise)
            self.step += 1
            next_obs, r, terminated, truncated, info = env.step(out.action)
            done = info["done"]
            was_active = self.active
            if "final_obs" in info and bool(truncated.any()):
                r = r + self._truncation_bootstrap(info, out.state, was_active & ~terminated, truncated)
            self.returns += (r * was_active).sum(1) / env.exists.sum(1)
            if "episode" in info:
                ids = info["episode"]["env_ids"]
                self.stats.add(info["episode"], self.returns[ids])
                self.returns[ids] = 0.0
            obs.append(self.obs), actions.append(out.action), log_prob.append(out.log_prob)
            value.append(out.value), reward.append(r), resets.append(self.reset), actives.append(was_active)
            ends.append((terminated & was_active) | done[:, None])
            self.obs, self.state = next_obs, out.state
            self.reset = done[:, None] & env.exists
            self.active = info["active"].clone()
        _, next_value, _ = policy(self.obs, self.state, self.reset, self.active)
        stack = torch.stack
        return Rollout(stack(obs), stack(actions), stack(log_prob), stack(value), stack(reward), stack(ends),
                       stack(resets), stack(actives), state0, next_value)  # fmt: skip

    def _truncation_bootstrap(self, info, state, still_going, truncated) -> torch.Tensor:
        """gamma * V(final observation) for agents cut off by the time limit: a time limit is not a
        terminal state of the task."""
        cut = truncated & still_going
        ids = cut.any(1).nonzero().squeeze(1)
        extra = torch.zeros_like(truncated, dtype=torch.float32)
        if len(ids):
            no_reset = torch.zeros_like(cut[ids])
            _, v, _ = self.policy(info["final_obs"][ids], state[ids], no_reset, still_going[ids])
            extra[ids] = self.gamma * v * cut[ids]
        return extra
