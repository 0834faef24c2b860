"""One hand-written pre-LayerNorm transformer block: self-attention, optional cross-attention to a
shared memory, MLP.

The block is used in pieces by the memory cores (``cores.py``): the keys and values of tokens that do
not depend on the recurrence are computed for a whole rollout window at once, and only the rows
whose outputs are read go through ``forward``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def softmax_last(x: torch.Tensor) -> torch.Tensor:
    """Softmax over the last axis, written out. ATen's CPU softmax is slow on short last axes: 6x
    slower than these four ops on (1024, 4, 2, 10) scores (measured, 2 threads). The max is a
    constant shift of the scores, so it needs no gradient.

    The shifted scores are clamped at -80 before ``exp``: on x86 CPUs ``exp`` of an input below about
    -87.3 (a subnormal or zero result, which every masked score gives) takes a slow path, 40-100x
    slower per element (measured). e^-80 is 1.8e-35, so a clamped score's weight stays below float32's
    resolution next to the row's largest weight (1), and masked scores still contribute nothing."""
    e = (x - x.amax(-1, keepdim=True).detach()).clamp(min=-80.0).exp()
    return e / e.sum(-1, keepdim=True)


def attend(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None, dropout: float
) -> torch.Tensor:
    """Softmax attention written out: q (M, h, Lq, d), k and v (M, h, Lk, d), mask True = attend.

    Our sequences are short (history + 2 tokens, or the agents of one environment), where the fused
    CPU kernels of ``scaled_dot_product_attention`` cost more than they save. A row whose keys are
    all masked gets uniform weights instead of NaN; callers never read such rows.
    """
    scores = (q @ k.transpose(-1, -2)) * q.shape[-1] ** -0.5  # (M, h, Lq, Lk)
    if mask is not None:
        scores = scores.masked_fill(~mask, torch.finfo(scores.dtype).min)
    weights = softmax_last(scores)
    if dropout:
        weights = F.dropout(weights, dropout)
    return weights @ v


class Attention(nn.Module):
    """Multi-head attention of queries over keys and values (self-attention when they coincide)."""

    def __init__(self, dim: int, heads: int, dropout: float):
        super().__init__()
        if dim % heads:
            raise ValueError(f"heads: {heads} does not divide the width {dim}")
        self.heads, self.dropout = heads, dropout
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """x (M, Lq, D), context (M, Lk, D), mask broadcastable to (M, heads, Lq, Lk), True = attend."""
        return self.attend_kv(x, self.kv(context), mask)

    def attend_kv(self, x: torch.Tensor, kv: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """Like ``forward`` with the context's projections ``kv = self.kv(context)`` (M, Lk, 2D) given."""
        M, Lq, D = x.shape
        h = self.heads
        q = self.q(x).reshape(M, Lq, h, D // h).transpose(1, 2)  # (M, h, Lq, d)
        k, v = kv.reshape(M, kv.shape[-2], 2, h, D // h).permute(2, 0, 3, 1, 4)  # 2 x (M, h, Lk, d)
        y = attend(q, k, v, mask, self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(M, Lq, D))


class TransformerBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int, dropout: float, cross: bool):
        super().__init__()
        self.ln_self = nn.LayerNorm(dim)
        self.self_attn = Attention(dim, heads, dropout)
        self.cross = cross
        if cross:
            self.ln_cross = nn.LayerNorm(dim)
            self.ln_memory = nn.LayerNorm(dim)
            self.cross_attn = Attention(dim, heads, dropout)
        self.ln_mlp = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim, mlp_ratio * dim), nn.GELU(), nn.Linear(mlp_ratio * dim, dim), nn.Dropout(dropout)
        )

    def keys_values(self, tokens: torch.Tensor) -> torch.Tensor:
        """Self-attention keys and values of tokens (..., D) -> (..., 2D)."""
        return self.self_attn.kv(self.ln_self(tokens))

    def forward(
        self,
        rows: torch.Tensor,
        kv: torch.Tensor,
        self_mask: torch.Tensor,
        memory_kv: torch.Tensor | None = None,
        memory_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The outputs of the wanted token rows of every agent.

        rows (B, N, Q, D): the wanted tokens; kv (B*N, L, 2D): ``keys_values`` of each agent's whole
        sequence; self_mask (B*N, 1, Q, L), True = attend. memory_kv (B, N, 2D): the cross-attention
        keys and values of the environment's shared pool (``pool_keys_values``), memory_mask (B, N)
        the agents that take part. Returns (B, N, Q, D).
        """
        B, N, Q, D = rows.shape
        flat = rows.reshape(B * N, Q, D)
        out = flat + self.self_attn.attend_kv(self.ln_self(flat), kv, self_mask)  # (B*N, Q, D)
        if self.cross:
            # Every wanted row of every agent of an environment queries the same pool.
            q = self.ln_cross(out).reshape(B, N * Q, D)
            mask = memory_mask[:, None, None, :]  # (B, 1, 1, N)
            out = out + self.cross_attn.attend_kv(q, memory_kv, mask).reshape(B * N, Q, D)
        out = out + self.mlp(self.ln_mlp(out))
        return out.reshape(B, N, Q, D)

    def pool_keys_values(self, memory: torch.Tensor) -> torch.Tensor:
        """Cross-attention keys and values of the shared pool, memory (B, N, D) -> (B, N, 2D)."""
        return self.cross_attn.kv(self.ln_memory(memory))
