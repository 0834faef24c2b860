"""QPLEX's duplex dueling mixer (the general ``dmaq`` form with the multi-head importance weights).

For a global state s, agent utilities Q_i and a joint action a:

- transformation: Q~_i = w_i(s) Q_i + b_i(s), with w_i = |MLP(s)| + 1e-10 > 0, so the transformed
  utilities keep each agent's argmax;
- dueling: V_i = max_a Q~_i, A_i = Q~_i(a_i) - V_i <= 0;
- Q_tot = sum_i Q~_i(a_i) + sum_i (lambda_i(s, a) - 1) sg(A_i), i.e. sum_i V_i + sum_i lambda_i A_i in value,
  with lambda_i = sum_k |key_k(s)| sigmoid(agent_k(s))_i sigmoid(action_k(s, a))_i > 0.

Because every lambda_i > 0 and every A_i <= 0, Q_tot is largest exactly at the joint action of the
per-agent argmaxes (IGM): greedy decentralised execution is greedy on Q_tot. Agents that have left the
episode (reached their goals) are masked out of every sum.
"""

from __future__ import annotations

import torch
from torch import nn

from ..models.policy import NUM_ACTIONS


def _extractor(inputs: int, outputs: int, embed: int, layers: int) -> nn.Module:
    """A linear map (1 layer) or an MLP of ``layers`` layers, ``embed`` wide."""
    if layers == 1:
        return nn.Linear(inputs, outputs)
    hidden = [nn.Linear(inputs, embed), nn.ReLU()]
    if layers == 3:
        hidden += [nn.Linear(embed, embed), nn.ReLU()]
    return nn.Sequential(*hidden, nn.Linear(embed, outputs))


class DuplexMixer(nn.Module):
    def __init__(self, state_dim: int, agents: int, embed: int = 64, num_kernel: int = 4, adv_layers: int = 1):
        super().__init__()
        self.state_dim, self.agents = state_dim, agents
        self.weight = _extractor(state_dim, agents, embed, 2)
        self.bias = _extractor(state_dim, agents, embed, 2)
        joint = state_dim + agents * NUM_ACTIONS
        self.keys = nn.ModuleList(_extractor(state_dim, 1, embed, adv_layers) for _ in range(num_kernel))
        self.agent_heads = nn.ModuleList(_extractor(state_dim, agents, embed, adv_layers) for _ in range(num_kernel))
        self.action_heads = nn.ModuleList(_extractor(joint, agents, embed, adv_layers) for _ in range(num_kernel))

    def transform(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Q~_i = w_i(s) Q_i + b_i(s): q (M, N), state (M, D) -> (M, N)."""
        return (self.weight(state).abs() + 1e-10) * q + self.bias(state)

    def importance(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """lambda_i(s, a) > 0: state (M, D), actions (M, N) long -> (M, N)."""
        joint = torch.cat([state, nn.functional.one_hot(actions, NUM_ACTIONS).flatten(1).to(state.dtype)], -1)
        total = torch.zeros(state.shape[0], self.agents, dtype=state.dtype, device=state.device)
        for key, agent, action in zip(self.keys, self.agent_heads, self.action_heads):
            total = total + (key(state).abs() + 1e-10) * torch.sigmoid(agent(state)) * torch.sigmoid(action(joint))
        return total

    def forward(self, q_taken: torch.Tensor, q_max: torch.Tensor, state: torch.Tensor, actions: torch.Tensor,
                alive: torch.Tensor) -> torch.Tensor:  # fmt: skip
        """Q_tot (M,) from the utilities of the taken actions q_taken (M, N), the per-agent maxima q_max
        (M, N), the global state (M, D), the joint action (M, N) and which agents take part (M, N) bool."""
        alive = alive.to(q_taken.dtype)
        taken = self.transform(q_taken, state) * alive
        value = self.transform(q_max, state) * alive
        advantage = (taken - value).detach()  # the dueling term only shapes lambda's credit, not Q~
        return taken.sum(-1) + ((self.importance(state, actions) - 1.0) * advantage).sum(-1)
