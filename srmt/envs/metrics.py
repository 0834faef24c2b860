"""Episode metrics under POGEMA's key names, from the statistics the engine records each step.

What each key means follows the ``pogema`` package's metric wrappers for the episode's ``on_target``
mode, so numbers compare one to one with POGEMA results:

- ``finish``: ``CSR`` (all agents arrived), ``ISR`` (fraction arrived), ``ep_length`` (POGEMA's: the
  mean over agents of the arrival step, the episode length for an agent that never arrived), and,
  not reported by POGEMA here, ``SoC`` (sum of those steps: the true sum of costs), ``makespan``
  (their maximum), ``SoC_ref`` (N x episode steps, what the SRMT reference code reports as SoC) and
  ``throughput`` (agents arrived per episode step).
- ``nothing``: ``CSR``/``ISR`` of agents on their goals at the end, ``ep_length`` (episode steps),
  ``SoC`` and ``makespan`` counting for each agent the step its final stay on the goal began.
- ``restart``: ``avg_throughput`` = goals reached / ``max_episode_steps``.
"""

from __future__ import annotations

import torch


def episode_metrics(env, done: torch.Tensor) -> dict[str, torch.Tensor]:
    """Metrics of the environments in ``done`` (B,) bool, as 1-D tensors indexed like ``env_ids``."""
    ids = done.nonzero().squeeze(1)
    exists = env.exists[ids]
    n = exists.sum(1).float()
    t = env.t[ids]
    out: dict[str, torch.Tensor] = {"env_ids": ids}
    if env.on_target == "restart":
        out["avg_throughput"] = (env.arrivals[ids] * exists).sum(1).float() / env.max_steps[ids].float()
        return out
    if env.on_target == "finish":
        reached = (env.arrival_step[ids] > 0) & exists
        cost = torch.where(reached, env.arrival_step[ids], t[:, None])
    else:  # nothing: success is standing on the goal at the end
        reached = (env.pos[ids] == env.goal[ids]) & exists
        since = env.on_goal_since[ids]
        cost = torch.where(since > 0, since, t[:, None])
    cost = cost * exists
    isr = reached.sum(1).float() / n
    out["CSR"] = (isr == 1.0).float()
    out["ISR"] = isr
    out["SoC"] = cost.sum(1).float()
    out["makespan"] = cost.max(1).values.float()
    out["ep_length"] = out["SoC"] / n if env.on_target == "finish" else t.float()
    out["SoC_ref"] = n * t.float()
    out["throughput"] = reached.sum(1).float() / t.float().clamp(min=1.0)
    return out
