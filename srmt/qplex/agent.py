"""QPLEX's agent network, shared by all agents: the spatial encoder of the PPO policies, with the last
action (one-hot) beside its output, -> Linear + ReLU -> GRU -> Q over the 5 actions.

No agent-id one-hot (PyMARL adds one by default): it would tie the network to a fixed number of agents,
and the trained network is evaluated on other agent counts (the crowd suites). Agents tell themselves
apart by what they see, as the PPO cores do.

It acts like ``ActorCritic`` (``initial_state``, ``act``), so evaluation, rendering and the test suites
take it unchanged. The greedy action is its policy: ``act`` ignores ``greedy`` and the sampling noise
(PyMARL tests with epsilon 0); exploration is the collector's epsilon-greedy.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ..models.config import ModelConfig
from ..models.encoder import SpatialEncoder
from ..models.policy import NUM_ACTIONS, ActOutput


class QAgent(nn.Module):
    def __init__(self, cfg: ModelConfig, rnn_hidden: int = 64):
        super().__init__()
        self.cfg = cfg
        self.encoder = SpatialEncoder(cfg.obs_channels, cfg.encoder_filters, cfg.encoder_blocks, cfg.window, cfg.hidden)
        self.inp = nn.Linear(cfg.hidden + NUM_ACTIONS, rnn_hidden)
        self.rnn = nn.GRU(rnn_hidden, rnn_hidden)
        self.q = nn.Linear(rnn_hidden, NUM_ACTIONS)
        self.rnn_hidden = rnn_hidden

    @property
    def state_dim(self) -> int:
        return self.rnn_hidden + NUM_ACTIONS  # the GRU state and the last action's one-hot

    def initial_state(self, B: int, N: int, device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.zeros(B, N, self.state_dim, device=device)

    def step(self, obs: torch.Tensor, state: torch.Tensor, reset: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: obs (B, N, C, S, S), state (B, N, state_dim) -> Q (B, N, 5), GRU state (B, N, H).
        ``reset`` (B, N): the episode starts here (zero GRU state, no last action)."""
        B, N = obs.shape[:2]
        state = state * (~reset)[..., None]
        h, last = state.split([self.rnn_hidden, NUM_ACTIONS], dim=-1)
        x = F.relu(self.inp(torch.cat([self.encoder(obs), last], -1)))  # (B, N, H)
        _, h = self.rnn(x.reshape(1, B * N, -1), h.reshape(1, B * N, -1).contiguous())
        h = h.reshape(B, N, -1)
        return self.q(h), h

    @staticmethod
    def next_state(h: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The recurrent state after taking ``action`` (B, N): the GRU state and the action's one-hot."""
        return torch.cat([h, F.one_hot(action, NUM_ACTIONS).to(h.dtype)], -1)

    @torch.no_grad()
    def act(self, obs, state, reset, active, greedy: bool = True, generator=None, gumbel=None) -> ActOutput:
        q, h = self.step(obs, state, reset)
        best = q.max(-1)
        return ActOutput(best.indices, torch.zeros_like(best.values), best.values, self.next_state(h, best.indices))

    def unroll(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Whole episodes from their first step: obs (T+1, B, N, C, S, S), the actions taken
        (T, B, N) -> Q (T+1, B, N, 5). The last action of step t is actions[t-1] (none at t = 0)."""
        T1, B, N = obs.shape[:3]
        last = F.one_hot(actions, NUM_ACTIONS).float()
        last = torch.cat([torch.zeros_like(last[:1]), last], 0)[:T1]  # (T+1, B, N, 5)
        x = F.relu(self.inp(torch.cat([self.encoder(obs), last], -1)))  # (T+1, B, N, H)
        out, _ = self.rnn(x.reshape(T1, B * N, -1))  # zero initial state: every episode starts at t = 0
        return self.q(out).reshape(T1, B, N, NUM_ACTIONS)
