"""One hand-written pre-LayerNorm transformer block: self-attention, optional cross-attention to a
shared memory, MLP. Attention runs through ``scaled_dot_product_attention``."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention of queries ``x`` over ``context`` (self-attention when they coincide)."""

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
        M, Lq, D = x.shape
        h = self.heads
        q = self.q(x).reshape(M, Lq, h, D // h).transpose(1, 2)  # (M, h, Lq, d)
        k, v = self.kv(context).reshape(M, -1, 2, h, D // h).permute(2, 0, 3, 1, 4)  # 2 x (M, h, Lk, d)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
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

    def forward(
        self,
        x: torch.Tensor,
        self_mask: torch.Tensor,
        queries: list[int],
        memory: torch.Tensor | None = None,
        memory_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x (B, N, L, D): each agent's tokens; ``queries``: the positions whose outputs are wanted.
        self_mask (B*N, 1, len(queries), L), True = attend. memory (B, N, D): the shared pool of the
        environment, memory_mask (B, N) the agents that take part. Returns (B, N, len(queries), D).

        Only the wanted positions are computed past the keys and values: with a single block the
        outputs at the history tokens are never read, and skipping them saves most of the work.
        """
        B, N, L, D = x.shape
        Q = len(queries)
        flat = x.reshape(B * N, L, D)
        h = self.ln_self(flat)
        out = flat[:, queries] + self.self_attn(h[:, queries], h, self_mask)  # (B*N, Q, D)
        if self.cross:
            # Every wanted token of every agent of an environment queries the same pool: keys and
            # values are computed once per environment, not once per agent.
            q = self.ln_cross(out).reshape(B, N * Q, D)
            kv = self.ln_memory(memory)
            mask = memory_mask[:, None, None, :]  # (B, 1, 1, N)
            out = out + self.cross_attn(q, kv, mask).reshape(B * N, Q, D)
        out = out + self.mlp(self.ln_mlp(out))
        return out.reshape(B, N, Q, D)
