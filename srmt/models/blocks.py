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


def softmax(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Softmax over ``dim``, written out. ATen's CPU softmax is slow on short axes: 6x slower than
    these four ops on (1024, 4, 2, 10) scores (measured, 2 threads). The max is a constant shift of
    the scores, so it needs no gradient.

    The shifted scores are clamped at -80 before ``exp``: on x86 CPUs ``exp`` of an input below about
    -87.3 (a subnormal or zero result, which every masked score gives) takes a slow path, 40-100x
    slower per element (measured). e^-80 is 1.8e-35, so a clamped score's weight stays below float32's
    resolution next to the row's largest weight (1), and masked scores still contribute nothing."""
    e = (x - x.amax(dim, keepdim=True).detach()).clamp(min=-80.0).exp()
    return e / e.sum(dim, keepdim=True)


def head_matrices(dim: int, heads: int) -> tuple[torch.Tensor, torch.Tensor]:
    """What ``attend`` takes for ``heads`` heads over ``dim`` features: ``sums`` (dim, heads), 1 / sqrt(head
    width) where feature i belongs to head i // (dim / heads), else 0; and ``spread`` (heads, dim), the
    same 0/1 pattern transposed."""
    if dim % heads:
        raise ValueError(f"heads: {heads} does not divide the width {dim}")
    member = (torch.arange(dim)[:, None] // (dim // heads) == torch.arange(heads)).float()
    return member * (dim // heads) ** -0.5, member.T.contiguous()


def attend(
    q: torch.Tensor,
    kv: torch.Tensor,
    blocked: torch.Tensor | None,
    sums: torch.Tensor,
    spread: torch.Tensor,
    dropout: float,
) -> torch.Tensor:
    """Multi-head softmax attention written out: q (M, Lq, D); kv (M, Lk, 2D), keys then values;
    ``blocked`` broadcastable to (M, Lq, Lk, 1), True = may not attend; ``sums`` (D, heads) and
    ``spread`` (heads, D) from ``head_matrices``. Returns (M, Lq, D).

    Our sequences are short (history + 2 tokens, or the agents of one environment) and the heads
    narrow (4 features). There, batched matrix products of (Lq, d) x (d, Lk) blocks, and the
    transposes that feed them, cost more than the arithmetic; so the scores are elementwise products
    summed within each head by one matrix product with ``sums``, and the output is the weights spread
    back over each head's features times the values, summed over the keys: no head axis is ever
    split off (1.6x faster forward and backward than the bmm form on (256, 2, 10) x 16 features, 1
    thread; ``scaled_dot_product_attention`` is slower still). The masks come inverted and the
    matrices prepared because the memory cores call this at every step of an unroll, where each
    saved op counts. A row whose keys are all masked gets uniform weights instead of NaN; callers
    never read such rows.

    Long key sequences (a shared pool of many agents) go the batched-product way instead: there the
    elementwise form's (M, Lq, Lk, D) products are the cost (20x slower forward and backward than
    per-head matrix products for 128 queries over a pool of 64 agents at width 64; level at about 8-16
    keys, measured on one thread).
    """
    if kv.shape[1] >= LONG_KEYS:
        return _attend_per_head(q, kv, blocked, sums.shape[1], dropout)
    k, v = kv[:, None].chunk(2, -1)  # (M, 1, Lk, D) each
    scores = (q[:, :, None] * k) @ sums  # (M, Lq, Lk, h)
    if blocked is not None:
        scores = scores.masked_fill(blocked, torch.finfo(scores.dtype).min)
    weights = softmax(scores, 2)
    if dropout:
        weights = F.dropout(weights, dropout)
    return ((weights @ spread) * v).sum(2)  # (M, Lq, Lk, D) -> (M, Lq, D)


# From this many keys on, ``attend`` takes per-head matrix products.
LONG_KEYS = 16


def _attend_per_head(
    q: torch.Tensor, kv: torch.Tensor, blocked: torch.Tensor | None, heads: int, dropout: float
) -> torch.Tensor:
    """``attend`` with the heads split off: (M, h, Lq, d) x (M, h, d, Lk) products."""
    M, Lq, D = q.shape
    Lk, d = kv.shape[1], D // heads
    k, v = kv.chunk(2, -1)  # (M, Lk, D) each
    qh = q.reshape(M, Lq, heads, d).transpose(1, 2)  # (M, h, Lq, d)
    kh = k.reshape(M, Lk, heads, d).permute(0, 2, 3, 1)  # (M, h, d, Lk)
    vh = v.reshape(M, Lk, heads, d).transpose(1, 2)  # (M, h, Lk, d)
    scores = (qh @ kh) * d**-0.5  # (M, h, Lq, Lk)
    if blocked is not None:
        scores = scores.masked_fill(blocked[..., 0][:, None], torch.finfo(scores.dtype).min)
    weights = softmax(scores, -1)
    if dropout:
        weights = F.dropout(weights, dropout)
    return (weights @ vh).transpose(1, 2).reshape(M, Lq, D)


class Attention(nn.Module):
    """Multi-head attention of queries over keys and values (self-attention when they coincide)."""

    def __init__(self, dim: int, heads: int, dropout: float):
        super().__init__()
        sums, spread = head_matrices(dim, heads)
        self.heads, self.dropout = heads, dropout
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.register_buffer("sums", sums, persistent=False)
        self.register_buffer("spread", spread, persistent=False)

    def forward(self, x: torch.Tensor, context: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """x (M, Lq, D), context (M, Lk, D), mask broadcastable to (M, Lq, Lk), True = attend."""
        return self.attend_kv(x, self.kv(context), None if mask is None else ~mask[..., None])

    def attend_kv(self, x: torch.Tensor, kv: torch.Tensor, blocked: torch.Tensor | None) -> torch.Tensor:
        """Like ``forward`` with the context's projections ``kv = self.kv(context)`` (M, Lk, 2D) given,
        and the mask inverted, ``blocked`` broadcastable to (M, Lq, Lk, 1), True = may not attend."""
        y = attend(self.q(x), kv, blocked, self.sums, self.spread, self.dropout if self.training else 0.0)
        return self.out(y)


class TransformerBlock(nn.Module):
    """``gpt2``: GPT-2's block as the authors' code uses it (Hugging Face's ``GPT2Block``): the MLP's GELU
    in its tanh form, and the shared memories attended without a LayerNorm of their own."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, dropout: float, cross: bool, gpt2: bool = False):
        super().__init__()
        self.ln_self = nn.LayerNorm(dim)
        self.self_attn = Attention(dim, heads, dropout)
        self.cross = cross
        if cross:
            self.ln_cross = nn.LayerNorm(dim)
            self.ln_memory = nn.Identity() if gpt2 else nn.LayerNorm(dim)
            self.cross_attn = Attention(dim, heads, dropout)
        self.ln_mlp = nn.LayerNorm(dim)
        gelu = nn.GELU(approximate="tanh" if gpt2 else "none")
        self.mlp = nn.Sequential(
            nn.Linear(dim, mlp_ratio * dim), gelu, nn.Linear(mlp_ratio * dim, dim), nn.Dropout(dropout)
        )

    def keys_values(self, tokens: torch.Tensor) -> torch.Tensor:
        """Self-attention keys and values of tokens (..., D) -> (..., 2D)."""
        return self.self_attn.kv(self.ln_self(tokens))

    def forward(
        self,
        rows: torch.Tensor,
        kv: torch.Tensor,
        self_blocked: torch.Tensor,
        memory_kv: torch.Tensor | None = None,
        memory_blocked: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The outputs of the wanted token rows of every agent.

        rows (B, N, Q, D): the wanted tokens; kv (B*N, L, 2D): ``keys_values`` of each agent's whole
        sequence; self_blocked (B*N, Q, L, 1), True = may not attend. memory_kv (B, N, 2D): the
        cross-attention keys and values of the environment's shared pool (``pool_keys_values``),
        memory_blocked (B, 1, N, 1) the agents that take no part. Returns (B, N, Q, D).
        """
        B, N, Q, D = rows.shape
        flat = rows.reshape(B * N, Q, D)
        out = flat + self.self_attn.attend_kv(self.ln_self(flat), kv, self_blocked)  # (B*N, Q, D)
        if self.cross and memory_kv is not None:  # None: no pool this step (the authors' first step)
            # Every wanted row of every agent of an environment queries the same pool.
            q = self.ln_cross(out).reshape(B, N * Q, D)
            out = out + self.cross_attn.attend_kv(q, memory_kv, memory_blocked).reshape(B * N, Q, D)
        out = out + self.mlp(self.ln_mlp(out))
        return out.reshape(B, N, Q, D)

    def pool_keys_values(self, memory: torch.Tensor) -> torch.Tensor:
        """Cross-attention keys and values of the shared pool, memory (B, N, D) -> (B, N, 2D)."""
        return self.cross_attn.kv(self.ln_memory(memory))
