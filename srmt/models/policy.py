"""The actor-critic policy: spatial encoder -> core -> actor (5 logits) and critic (1 value)."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from .config import INITS, ModelConfig
from .cores import make_core
from .encoder import SpatialEncoder

NUM_ACTIONS = 5


class ActOutput(NamedTuple):
    action: torch.Tensor  # (B, N) long
    log_prob: torch.Tensor  # (B, N)
    value: torch.Tensor  # (B, N)
    state: torch.Tensor  # (B, N, state_dim)


class ActorCritic(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = SpatialEncoder(cfg.obs_channels, cfg.encoder_filters, cfg.encoder_blocks, cfg.window, cfg.hidden,
                                      projection=cfg.projection, relu_skip=cfg.relu_skip)  # fmt: skip
        self.core = make_core(cfg)
        self.actor = nn.Linear(self.core.out_dim, NUM_ACTIONS)
        self.critic = nn.Linear(self.core.out_dim, 1)
        self._init_weights()

    def _init_weights(self) -> None:
        if self.cfg.init not in INITS:
            raise ValueError(f"init: unknown value {self.cfg.init!r}; valid: {', '.join(INITS)}")
        if self.cfg.init == "sample-factory":
            self._init_as_sample_factory()
            return
        # Orthogonal init, as in the PPO literature: sqrt(2) for hidden layers, a near-uniform policy
        # (0.01) and unit gain for the value at the start.
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                nn.init.orthogonal_(m.weight, math.sqrt(2))
                nn.init.zeros_(m.bias)
        nn.init.orthogonal_(self.actor.weight, 0.01)
        nn.init.orthogonal_(self.critic.weight, 1.0)

    def _init_as_sample_factory(self) -> None:
        # sample-factory's actor-critic sets every nn.Linear and nn.Conv2d orthogonal with gain 1 (its
        # policy_init_gain), biases 0, and leaves other modules as they start. The authors' GPT-2 block is
        # made of transformers' Conv1D layers, which that rule passes over (they start normal, std 0.02,
        # biases 0), and their positions are an nn.Embedding (normal, std 1).
        core = self.core
        gpt2 = set()
        if getattr(core, "authors", False):
            gpt2 = {id(m) for m in core.block.modules() if isinstance(m, nn.Linear)}
            nn.init.normal_(core.pos, std=1.0)
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                if id(m) in gpt2:
                    nn.init.normal_(m.weight, std=0.02)
                else:
                    nn.init.orthogonal_(m.weight, 1.0)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def initial_state(self, B: int, N: int, device: torch.device | str = "cpu") -> torch.Tensor:
        return self.core.initial_state(B, N, device)

    def forward(self, obs, state, reset, active):
        """One step: obs (B, N, C, S, S) -> logits (B, N, 5), value (B, N), state."""
        y, state = self.core(self.encoder(obs), state, reset, active)
        return self.actor(y), self.critic(y).squeeze(-1), state

    @torch.no_grad()
    def act(
        self,
        obs,
        state,
        reset,
        active,
        greedy: bool = False,
        generator: torch.Generator | None = None,
        gumbel: torch.Tensor | None = None,
    ):
        """Samples (or, ``greedy``, takes the most likely) actions. ``gumbel`` (B, N, 5) fixes the
        sample: argmax(logits + gumbel) is a draw from the policy (see ``eval/sampling.py``)."""
        logits, value, state = self(obs, state, reset, active)
        action, log_prob = choose_actions(logits, greedy, generator, gumbel)
        return ActOutput(action, log_prob, value, state)

    def evaluate(self, obs, actions, state, reset, active):
        """For the PPO update: obs (T, B, N, C, S, S), actions (T, B, N), the core state before the
        first step, reset/active (T, B, N). The encoder and heads run on all T*B*N at once; the core is
        unrolled from ``state``. Returns log_prob, entropy, value, each (T, B, N); with actions
        (T, B, N, K), K actions per agent-step scored in one pass (the taken and the expert's), log_prob
        is (T, B, N, K)."""
        x = self.encoder(obs)  # (T, B, N, D)
        y, _ = self.core.unroll(x, state, reset, active)
        log_probs = torch.log_softmax(self.actor(y), -1)  # (T, B, N, 5)
        entropy = -(log_probs.exp() * log_probs).sum(-1)
        several = actions.dim() == log_probs.dim()
        log_prob = log_probs.gather(-1, actions if several else actions[..., None])
        return log_prob if several else log_prob.squeeze(-1), entropy, self.critic(y).squeeze(-1)


def choose_actions(logits: torch.Tensor, greedy: bool = False, generator: torch.Generator | None = None,
                   gumbel: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Actions from logits (B, N, 5): the most likely (``greedy``), argmax(log p + ``gumbel``) (a draw
    fixed by the noise), or a draw from ``generator``; and their log-probabilities, each (B, N)."""
    log_probs = torch.log_softmax(logits, -1)
    if greedy:
        action = log_probs.argmax(-1)
    elif gumbel is not None:
        action = (log_probs + gumbel).argmax(-1)
    else:
        B, N, A = log_probs.shape
        action = torch.multinomial(log_probs.exp().reshape(B * N, A), 1, generator=generator).reshape(B, N)
    return action, log_probs.gather(-1, action[..., None]).squeeze(-1)


def parameter_count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
