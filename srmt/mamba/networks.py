"""MAMBA's networks, per agent with shared weights (MambaConfig gives the sizes):

- world model: MLP encoder of the flattened observation; a discrete stochastic state z of
  ``categoricals`` x ``classes`` one-hots (straight-through gradients) and a deterministic state h; the
  transition Linear([a_{t-1}, z_{t-1}]) -> ReLU -> transformer over the agent axis (agent-index sinusoidal
  position encoding: the communication between agents) -> GRU cell -> h_t; prior p(z_t | h_t) and
  posterior q(z_t | h_t, o_t); heads on the feature [z, h] for reward (smooth L1), discount (Bernoulli),
  the observation (smooth L1) and, from the decoder's hidden layer, the action that led to the state;
- actor: MLP(feature -> hidden -> hidden -> 5);
- critic: Linear + ReLU -> one attention layer over agents -> ReLU -> MLP -> 1.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from ..models.policy import NUM_ACTIONS
from .config import MambaConfig

MAX_AGENTS = 256  # rows of the agent-index position table (the POGEMA benchmark's fork raised 30 to 256)


def sample_categoricals(logits: torch.Tensor, generator: torch.Generator | None = None, mode: bool = False):
    """One-hot draws from categoricals ``logits`` (..., K, C) -> (..., K*C), with straight-through
    gradients: the forward value is the one-hot, the gradient that of the probabilities."""
    probs = torch.softmax(logits, -1)
    if mode:
        index = probs.argmax(-1)
    else:
        index = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, generator=generator).reshape(probs.shape[:-1])
    one_hot = F.one_hot(index, probs.shape[-1]).to(probs.dtype)
    return (one_hot + probs - probs.detach()).flatten(-2)


def categorical_kl(p_logits: torch.Tensor, q_logits: torch.Tensor) -> torch.Tensor:
    """KL(p || q) of each categorical: (..., K, C) -> (..., K), summed over classes."""
    log_p = torch.log_softmax(p_logits, -1)
    return (log_p.exp() * (log_p - torch.log_softmax(q_logits, -1))).sum(-1)


def balanced_kl(post_logits: torch.Tensor, prior_logits: torch.Tensor, balance: float) -> torch.Tensor:
    """MAMBA's KL balancing, averaged over the categoricals (no free nats): (..., K, C) -> (...).
    ``balance`` of it trains the prior towards the (fixed) posterior, the rest the posterior."""
    to_prior = categorical_kl(post_logits.detach(), prior_logits)
    to_post = categorical_kl(post_logits, prior_logits.detach())
    return (balance * to_prior + (1.0 - balance) * to_post).mean(-1)


def _sinusoids(rows: int, width: int) -> torch.Tensor:
    position = torch.arange(rows, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(10_000.0) / width))
    table = torch.zeros(rows, width)
    table[:, 0::2] = torch.sin(position * freq)
    table[:, 1::2] = torch.cos(position * freq[: width // 2])
    return table


class AgentAttention(nn.Module):
    """Transformer layers over the agents of each environment (post-LN, ReLU, feed-forward as wide as
    the model), agents told apart by a sinusoidal encoding of their index. Agents not on the board are
    masked out as keys."""

    def __init__(self, width: int, heads: int, layers: int, dropout: float):
        super().__init__()
        self.register_buffer("position", _sinusoids(MAX_AGENTS, width), persistent=False)
        layer = nn.TransformerEncoderLayer(width, heads, dim_feedforward=width, dropout=dropout, batch_first=True)
        self.layers = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)

    def forward(self, x: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        """x (M, N, W), alive (M, N) bool -> (M, N, W)"""
        N = x.shape[1]
        if N > MAX_AGENTS:
            raise ValueError(f"agents: MAMBA's position table has {MAX_AGENTS} rows, got {N} agents")
        hidden = ~alive & alive.any(1, keepdim=True)  # an environment with nobody left attends to all
        return self.layers(x + self.position[:N], src_key_padding_mask=hidden)


def _mlp(sizes: list[int], activation=nn.ReLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class WorldModel(nn.Module):
    def __init__(self, obs_dim: int, cfg: MambaConfig):
        super().__init__()
        H, D, S, Fe = cfg.mamba_hidden, cfg.deterministic, cfg.stoch, cfg.feature
        self.cfg = cfg
        self.encoder = _mlp([obs_dim, H, H, H, H])  # linear output: the embedding
        self.transition_in = nn.Linear(NUM_ACTIONS + S, H)
        self.attention = AgentAttention(H, cfg.attention_heads, cfg.attention_layers, cfg.mamba_dropout)
        self.gru = nn.GRUCell(H, D)
        self.prior_net = _mlp([D, H, S])
        self.posterior_net = _mlp([D + H, H, S])
        self.reward_head = _mlp([Fe, H, H, 1], nn.ELU)
        self.discount_head = _mlp([Fe, H, H, 1], nn.ELU)
        self.decoder_hidden = nn.Sequential(_mlp([Fe, H, H, H]), nn.ReLU())
        self.decoder_out = nn.Linear(H, obs_dim)
        self.action_head = nn.Linear(H, NUM_ACTIONS)  # the "info" loss: which action led here

    def _split(self, logits: torch.Tensor) -> torch.Tensor:
        return logits.reshape(*logits.shape[:-1], self.cfg.categoricals, self.cfg.classes)

    def transition(self, h: torch.Tensor, z: torch.Tensor, action: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        """h (M, N, D), z (M, N, S), the action one-hot (M, N, 5), who acted (M, N) -> the next h."""
        M, N, D = h.shape
        x = self.attention(F.relu(self.transition_in(torch.cat([action, z], -1))), alive)  # (M, N, H)
        return self.gru(x.reshape(M * N, -1), h.reshape(M * N, D)).reshape(M, N, D)

    def prior(self, h: torch.Tensor) -> torch.Tensor:
        """(..., D) -> logits (..., K, C)"""
        return self._split(self.prior_net(h))

    def posterior(self, h: torch.Tensor, embed: torch.Tensor) -> torch.Tensor:
        return self._split(self.posterior_net(torch.cat([h, embed], -1)))


class Actor(nn.Module):
    def __init__(self, cfg: MambaConfig):
        super().__init__()
        self.net = _mlp([cfg.feature, cfg.mamba_hidden, cfg.mamba_hidden, NUM_ACTIONS])

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        return self.net(feature)  # logits (..., 5)


class Critic(nn.Module):
    def __init__(self, cfg: MambaConfig):
        super().__init__()
        H = cfg.mamba_hidden
        self.inp = nn.Linear(cfg.feature, H)
        self.attention = AgentAttention(H, cfg.attention_heads, 1, 0.0)
        self.out = _mlp([H, H, 1])

    def forward(self, feature: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        """feature (M, N, F), alive (M, N) -> value (M, N)"""
        x = F.relu(self.attention(F.relu(self.inp(feature)), alive))
        return self.out(x).squeeze(-1)
