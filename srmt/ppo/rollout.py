"""Collecting T steps of all B environments x N agents with the current policy."""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..envs.grid import GridEnv
from ..episodes import EpisodeTracker
from ..eval.sampling import gumbel_noise
from ..models.policy import NUM_ACTIONS, ActorCritic
from ..scripted import PIBT, PIBT_VARIANTS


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
    expert: torch.Tensor | None = None  # (T, B, N) long: the expert's action at each step (kickstarting)


class RolloutWorker:
    """Steps the environments with the policy. Actions are sampled from a counter-based stream per
    environment (its global index, the run's seed and the step count), not from one shared generator,
    so that an environment's actions do not depend on how the environments are split between the
    processes of a distributed run. With ``expert`` (a PIBT variant's name) it also labels every step with
    the expert's action, which follows the episodes as they go on (its priorities carry over from step to
    step), until ``collect`` is told to stop labelling."""

    def __init__(self, env: GridEnv, policy: ActorCritic, gamma: float, seed: int, sample_seed: int, step: int = 0,
                 expert: str = ""):  # fmt: skip
        self.env, self.policy, self.gamma = env, policy, gamma
        global_ids = torch.arange(env.B, device=env.device) + env.env_offset
        self.stream = (sample_seed * 1_000_003 + global_ids * 7919) % 2**31  # (B,) one stream per environment
        self.step = step
        self.obs, info = env.reset(seed=seed)
        self.state = policy.initial_state(env.B, env.N, env.device)
        self.episodes = EpisodeTracker(env, info)
        self.stats = self.episodes.stats
        self.expert = PIBT(env, global_ids.cpu() + seed, **PIBT_VARIANTS[expert]) if expert else None

    @torch.inference_mode()
    def collect(self, T: int, label: bool = False) -> Rollout:
        """T steps; with ``label`` the expert's actions too (once a collection goes without them, the expert
        has lost track of the episodes and labels no more)."""
        env, policy = self.env, self.policy
        if label and self.expert is None:
            raise ValueError("collect: labels need an expert (RolloutWorker(expert=...)), and one kept up to date")
        if not label:
            self.expert = None
        state0 = self.state.clone()
        obs, actions, log_prob, value, reward, ends, resets, actives, labels = ([] for _ in range(9))
        steps = torch.arange(self.step, self.step + T, device=env.device)
        noises = gumbel_noise(self.stream, steps, env.N, NUM_ACTIONS)  # (T, B, N, A), each step's as before
        episodes = self.episodes
        for noise in noises:
            was_active, reset = episodes.active, episodes.reset
            out = policy.act(self.obs, self.state, reset, was_active, gumbel=noise)
            if label:
                labels.append(self.expert.actions())  # (B, N), planned on the state the policy acted on
            self.step += 1
            next_obs, r, terminated, truncated, info = env.step(out.action)
            if "final_obs" in info and bool(truncated.any()):
                r = r + self._truncation_bootstrap(info, out.state, was_active & ~terminated, truncated)
            episodes.after_step(r, info)  # (the logged return includes the bootstrap)
            obs.append(self.obs), actions.append(out.action), log_prob.append(out.log_prob)
            value.append(out.value), reward.append(r), resets.append(reset), actives.append(was_active)
            ends.append((terminated & was_active) | info["done"][:, None])
            self.obs, self.state = next_obs, out.state
        _, next_value, _ = policy(self.obs, self.state, episodes.reset, episodes.active)
        stack = torch.stack
        return Rollout(stack(obs), stack(actions), stack(log_prob), stack(value), stack(reward), stack(ends),
                       stack(resets), stack(actives), state0, next_value, stack(labels) if label else None)  # fmt: skip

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
