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

import copy
import math

import torch
from torch import nn
from torch.nn import functional as F

from ..models.blocks import attend as attend_heads
from ..models.blocks import head_matrices
from ..models.policy import NUM_ACTIONS
from .config import MambaConfig

MAX_AGENTS = 256  # rows of the agent-index position table (the POGEMA benchmark's fork raised 30 to 256)


def sample_categoricals(logits: torch.Tensor, generator: torch.Generator | None = None, mode: bool = False,
                        gumbel: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
    """One-hot draws from categoricals ``logits`` (..., K, C) -> (..., K*C), with straight-through
    gradients: the forward value is the one-hot, the gradient that of the probabilities. The draw is
    the most likely class (``mode``), argmax(logits + ``gumbel``) (a draw fixed by the noise, shaped
    like ``logits``), or one from ``generator``."""
    probs = torch.softmax(logits, -1)
    if mode:
        index = probs.argmax(-1)
    elif gumbel is not None:
        index = (torch.log_softmax(logits, -1) + gumbel).argmax(-1)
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


# Teams up to this size attend with ``srmt.models.blocks.attend`` (products summed per head, no head axis
# split off), larger ones with PyTorch's fused attention: on the Bottleneck's two agents the first made
# the actor-critic update 7% and a world-model update 9% faster (one thread, three alternating pairs,
# beside other jobs), but it holds a (worlds, N, N, width) product, which for 800 imagined worlds of 64
# agents at width 64 would be 840 MB.
SMALL_TEAM = 8


class AgentSelfAttention(nn.Module):
    """Multi-head self-attention over the agents, with ``nn.MultiheadAttention``'s parameters (one packed
    input projection, then ``out_proj``), initialised as it initialises them."""

    def __init__(self, width: int, heads: int, dropout: float):
        super().__init__()
        sums, spread = head_matrices(width, heads)
        self.heads, self.dropout = heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * width, width))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * width))
        self.out_proj = nn.Linear(width, width)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)
        self.register_buffer("sums", sums, persistent=False)
        self.register_buffer("spread", spread, persistent=False)

    def forward(self, x: torch.Tensor, attend: torch.Tensor) -> torch.Tensor:
        """x (M, N, W), attend (M, N) bool: the agents that may be attended to -> (M, N, W)"""
        M, N, W = x.shape
        p = self.dropout if self.training else 0.0
        qkv = F.linear(x, self.in_proj_weight, self.in_proj_bias)  # (M, N, 3W): queries, keys, values
        if N <= SMALL_TEAM:
            y = attend_heads(qkv[..., :W], qkv[..., W:], ~attend[:, None, :, None], self.sums, self.spread, p)
        else:
            q, k, v = qkv.view(M, N, 3, self.heads, W // self.heads).permute(2, 0, 3, 1, 4).unbind(0)  # (M, h, N, W/h)
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=attend[:, None, None, :], dropout_p=p)
            y = y.transpose(1, 2).reshape(M, N, W)
        return self.out_proj(y)


class AgentLayer(nn.Module):
    """``nn.TransformerEncoderLayer(width, heads, dim_feedforward=width, dropout, batch_first=True)``
    (post-LN, ReLU) written out: the same parameters, initialisation and maths, without the general
    module's checks and layout changes, which cost much next to the arithmetic on a few agents. A
    ``mamba-small`` training round on the Bottleneck (8 world-model updates, one actor-critic update)
    took 2.40 s instead of 2.64 (one thread, mean of three alternating pairs, beside other jobs)."""

    def __init__(self, width: int, heads: int, dropout: float):
        super().__init__()
        self.dropout = dropout
        self.self_attn = AgentSelfAttention(width, heads, dropout)
        self.linear1 = nn.Linear(width, width)
        self.linear2 = nn.Linear(width, width)
        self.norm1 = nn.LayerNorm(width)
        self.norm2 = nn.LayerNorm(width)

    def forward(self, x: torch.Tensor, attend: torch.Tensor) -> torch.Tensor:
        p, train = self.dropout, self.training
        x = self.norm1(x + F.dropout(self.self_attn(x, attend), p, train))
        return self.norm2(x + F.dropout(self.linear2(F.dropout(F.relu(self.linear1(x)), p, train)), p, train))


class _LayerStack(nn.Module):
    """The layers under the names ``nn.TransformerEncoder`` gives them (``layers.<i>``), so that
    checkpoints written when the agent attention was built from it still load."""

    def __init__(self, layer: AgentLayer, count: int):
        super().__init__()
        # copies of one layer: they start equal, as nn.TransformerEncoder's do
        self.layers = nn.ModuleList([copy.deepcopy(layer) for _ in range(count)])


class AgentAttention(nn.Module):
    """Transformer layers over the agents of each environment (post-LN, ReLU, feed-forward as wide as
    the model), agents told apart by a sinusoidal encoding of their index. Agents not on the board are
    masked out as keys."""

    def __init__(self, width: int, heads: int, layers: int, dropout: float):
        super().__init__()
        self.register_buffer("position", _sinusoids(MAX_AGENTS, width), persistent=False)
        self.layers = _LayerStack(AgentLayer(width, heads, dropout), layers)

    def forward(self, x: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        """x (M, N, W), alive (M, N) bool -> (M, N, W)"""
        N = x.shape[1]
        if N > MAX_AGENTS:
            raise ValueError(f"agents: MAMBA's position table has {MAX_AGENTS} rows, got {N} agents")
        attend = alive | ~alive.any(1, keepdim=True)  # an environment with nobody left attends to all
        x = x + self.position[:N]
        for layer in self.layers.layers:
            x = layer(x, attend)
        return x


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
