"""Runs a policy (or a scripted baseline) for one episode in every environment of a batch."""

from __future__ import annotations

from collections.abc import Callable

import torch

from ..envs.grid import GridEnv
from ..models.policy import ActorCritic

METRIC_KEYS = ("CSR", "ISR", "SoC", "makespan", "ep_length", "SoC_ref")

# act(obs, state, reset, active) -> (actions (B, N), new state)
ActFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def policy_act_fn(policy: ActorCritic, greedy: bool, generator: torch.Generator | None = None) -> ActFn:
    policy.eval()

    def act(obs, state, reset, active):
        out = policy.act(obs, state, reset, active, greedy=greedy, generator=generator)
        return out.action, out.state

    return act


@torch.no_grad()
def run_episodes(env: GridEnv, act: ActFn, state: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """One episode per environment (``env`` built with ``auto_reset=False``). Returns each metric as a
    (B,) tensor, in environment order."""
    if env.auto_reset:
        raise ValueError("env: run_episodes needs an engine built with auto_reset=False")
    obs, info = env.reset()
    if state is None:
        state = torch.zeros(env.B, env.N, 0, device=env.device)
    reset, active = env.exists.clone(), info["active"]
    results = {k: torch.full((env.B,), float("nan"), device=env.device) for k in METRIC_KEYS}
    recorded = torch.zeros(env.B, dtype=torch.bool, device=env.device)
    while not bool(recorded.all()):
        actions, state = act(obs, state, reset, active)
        obs, _, _, _, info = env.step(actions)
        if "episode" in info:
            ep = info["episode"]
            fresh = ~recorded[ep["env_ids"]]
            ids = ep["env_ids"][fresh]
            for k in METRIC_KEYS:
                results[k][ids] = ep[k][fresh]
            recorded[ids] = True
        reset, active = torch.zeros_like(reset), info["active"]
    return results


def evaluate_policy(policy: ActorCritic, env: GridEnv, greedy: bool, seed: int = 0) -> dict[str, torch.Tensor]:
    generator = torch.Generator(device=env.device).manual_seed(seed)
    state = policy.initial_state(env.B, env.N, env.device)
    return run_episodes(env, policy_act_fn(policy, greedy, generator), state)
