"""The five cores behind one interface.

A core maps encoder embeddings ``x`` (B, N, D) of all agents of B environments to outputs
(B, N, out_dim), carrying a recurrent state. The state is one tensor (B, N, state_dim) for every
core, so rollout storage and minibatching never care which core runs.

- ``forward(x, state, reset, active)``: one step. The core applies ``reset`` (B, N) itself (state
  back to ``initial_state`` before the step) and keeps the state of inactive agents unchanged.
- ``unroll(x (T, B, N, D), state, reset (T, B, N), active (T, B, N))``: T steps from ``state``.
"""

from __future__ import annotations

import torch
from torch import nn

from .blocks import TransformerBlock
from .config import ModelConfig

ATTN_MASKS = ("full", "causal")
MEMORY_GRADS = ("through", "detach")


class Core(nn.Module):
    state_dim: int
    out_dim: int
    applies_reset: bool = True

    def initial_state(self, B: int, N: int, device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.zeros(B, N, self.state_dim, device=device)

    def step(self, x: torch.Tensor, state: torch.Tensor, active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def forward(self, x, state, reset, active):
        if self.applies_reset:
            B, N = reset.shape
            state = torch.where(reset[..., None], self.initial_state(B, N, x.device), state)
        y, new_state = self.step(x, state, active)
        return y, torch.where(active[..., None], new_state, state)

    def unroll(self, x, state, reset, active):
        ys = []
        for t in range(x.shape[0]):
            y, state = self(x[t], state, reset[t], active[t])
            ys.append(y)
        return torch.stack(ys), state


class EmptyCore(Core):
    """Encoder output straight to the heads."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.state_dim, self.out_dim = 0, cfg.hidden

    def step(self, x, state, active):
        return x, state


class GRUCore(Core):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cell = nn.GRUCell(cfg.hidden, cfg.gru_hidden)
        self.state_dim = self.out_dim = cfg.gru_hidden

    def step(self, x, state, active):
        B, N, _ = x.shape
        h = self.cell(x.reshape(B * N, -1), state.reshape(B * N, -1)).reshape(B, N, -1)
        return h, h


class MemoryTransformerCore(Core):
    """Per agent, the token sequence ``[memory; e_{t-H} .. e_{t-1}; e_t]`` through one transformer
    block; with ``shared``, cross-attention to the memories of all active agents of the environment.
    The output at the current token goes to the heads; a linear memory head turns the output at the
    memory token into the next memory. Without ``memory`` (the attention baseline) the sequence is
    ``[e_{t-H} .. e_t]``.

    State per agent: ``[memory (D) | history (H * D) | history slot filled (H)]``. After a reset the
    memory is the learned ``memory_init`` and the history empty (its slots masked out).
    """

    def __init__(self, cfg: ModelConfig, memory: bool, shared: bool):
        super().__init__()
        if cfg.attn_mask not in ATTN_MASKS:
            raise ValueError(f"attn_mask: unknown value {cfg.attn_mask!r}; valid: {', '.join(ATTN_MASKS)}")
        if cfg.memory_grad not in MEMORY_GRADS:
            raise ValueError(f"memory_grad: unknown value {cfg.memory_grad!r}; valid: {', '.join(MEMORY_GRADS)}")
        D, H = cfg.hidden, cfg.history
        self.D, self.H, self.memory, self.shared = D, H, memory, shared
        self.detach = cfg.memory_grad == "detach"
        self.applies_reset = cfg.reset_memory
        self.m = 1 if memory else 0
        self.L = self.m + H + 1
        self.state_dim = self.m * D + H * D + H
        self.out_dim = D
        self.pos = nn.Parameter(torch.randn(self.L, D) * 0.02)
        self.block = TransformerBlock(D, cfg.heads, cfg.mlp_ratio, cfg.dropout, cross=shared)
        self.ln_f = nn.LayerNorm(D)
        if memory:
            self.memory_init = nn.Parameter(torch.randn(D) * 0.02)
            self.memory_head = nn.Linear(D, D)
        # Only the memory token (next memory) and the current token (heads) are read from the output.
        self.queries = [0, self.L - 1] if memory else [self.L - 1]
        allowed = torch.ones(self.L, self.L, dtype=torch.bool)
        if cfg.attn_mask == "causal":
            allowed = allowed.tril()
        self.register_buffer("allowed", allowed[self.queries], persistent=False)

    def initial_state(self, B, N, device="cpu"):
        state = torch.zeros(B, N, self.state_dim, device=device)
        if self.memory:
            state = torch.cat([self.memory_init.expand(B, N, self.D), state[..., self.D :]], -1)
        return state

    def unpack(self, state: torch.Tensor):
        B, N, _ = state.shape
        mD = self.m * self.D
        memory = state[..., :mD]
        history = state[..., mD : mD + self.H * self.D].reshape(B, N, self.H, self.D)
        filled = state[..., mD + self.H * self.D :] > 0.5
        return memory, history, filled

    def step(self, x, state, active):
        B, N, D = x.shape
        if self.detach:
            state = state.detach()
        memory, history, filled = self.unpack(state)
        parts = [memory[:, :, None]] if self.memory else []
        tokens = torch.cat(parts + [history, x[:, :, None]], 2) + self.pos  # (B, N, L, D)
        ones = torch.ones(B, N, 1, dtype=torch.bool, device=x.device)
        keys = torch.cat(([ones] if self.memory else []) + [filled, ones], 2)  # (B, N, L)
        mask = keys[:, :, None, :] & self.allowed  # (B, N, Q, L): rows of the wanted tokens
        mask = mask.reshape(B * N, 1, len(self.queries), self.L)
        pool_mask = None
        if self.shared:
            # An environment with no active agent left would mask every key; its outputs are unused.
            pool_mask = active | ~active.any(1, keepdim=True)
        out = self.ln_f(self.block(tokens, mask, self.queries, memory if self.shared else None, pool_mask))
        y = out[:, :, -1]  # (B, N, D), the current token
        new_history = torch.cat([history[:, :, 1:], x[:, :, None]], 2).reshape(B, N, -1)
        new_filled = torch.cat([filled[..., 1:], ones], 2).float()
        new_parts = [self.memory_head(out[:, :, 0])] if self.memory else []
        return y, torch.cat(new_parts + [new_history, new_filled], -1)


CORES = {
    "srmt": lambda cfg: MemoryTransformerCore(cfg, memory=True, shared=True),
    "rmt": lambda cfg: MemoryTransformerCore(cfg, memory=True, shared=False),
    "attention": lambda cfg: MemoryTransformerCore(cfg, memory=False, shared=False),
    "gru": GRUCore,
    "empty": EmptyCore,
}


def make_core(cfg: ModelConfig) -> Core:
    if cfg.core not in CORES:
        raise ValueError(f"core: unknown name {cfg.core!r}; valid: {', '.join(CORES)}")
    return CORES[cfg.core](cfg)
