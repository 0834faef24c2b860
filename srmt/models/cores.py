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

from . import memory_loop
from .blocks import TransformerBlock
from .config import CORE_NAMES, ModelConfig

ATTN_MASKS = ("full", "causal")
MEMORY_GRADS = ("through", "detach")
VARIANTS = ("paper", "authors")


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
        h = self.cell(x.reshape(B * N, x.shape[-1]), state.reshape(B * N, self.state_dim)).reshape(B, N, self.state_dim)
        return h, h


class MemoryTransformerCore(Core):
    """Per agent, the token sequence ``[memory; e_{t-H} .. e_{t-1}; e_t]`` through one transformer
    block; with ``shared``, cross-attention to the memories of all active agents of the environment.
    The output at the current token goes to the heads; a linear memory head turns the output at the
    memory token into the next memory. Without ``memory`` (the attention baseline) the sequence is
    ``[e_{t-H} .. e_t]``.

    State per agent: ``[memory (D) | history (H * D) | history slot filled (H)]``. After a reset the
    memory is the learned ``memory_init`` and the history empty (its slots masked out).

    ``variant="authors"`` computes what the authors' code computes (``ModelConfig.variant``): the state
    gains a last slot, whether the agent has taken its first step; at that first step the sequence is
    ``[e_{t-H} .. e_t]`` at positions 0..H with no pool, and the memory head reads the current token's
    output. Their history starts as H zero vectors that attention reads (every slot filled), and the
    pool holds every agent's memory. It runs its own step-by-step loop (``_authors_loop``), not the fused C loop.

    Only the memory is recurrent. An unroll over T steps therefore builds every step's history from
    the inputs at once, and computes the keys and values of all history and current tokens in one
    pass; the loop over steps carries just the memory token (and the current token, whose output
    needs that step's memory). Stepping is an unroll of one step, so both share this code.
    """

    def __init__(self, cfg: ModelConfig, memory: bool, shared: bool):
        super().__init__()
        if cfg.attn_mask not in ATTN_MASKS:
            raise ValueError(f"attn_mask: unknown value {cfg.attn_mask!r}; valid: {', '.join(ATTN_MASKS)}")
        if cfg.memory_grad not in MEMORY_GRADS:
            raise ValueError(f"memory_grad: unknown value {cfg.memory_grad!r}; valid: {', '.join(MEMORY_GRADS)}")
        if cfg.variant not in VARIANTS:
            raise ValueError(f"variant: unknown value {cfg.variant!r}; valid: {', '.join(VARIANTS)}")
        self.authors = cfg.variant == "authors"
        if self.authors and not (memory and cfg.attn_mask == "causal" and not cfg.reset_memory):
            raise ValueError("variant: authors is the srmt and rmt cores with attn_mask causal and no reset_memory, "
                             "as the authors' code runs them")  # fmt: skip
        D, H = cfg.hidden, cfg.history
        self.D, self.H, self.memory, self.shared = D, H, memory, shared
        self.detach = cfg.memory_grad == "detach"
        self.applies_reset = cfg.reset_memory
        self.m = 1 if memory else 0
        self.L = self.m + H + 1
        self.state_dim = self.m * D + H * D + H + (1 if self.authors else 0)  # authors: + the started flag
        self.out_dim = D
        self.pos = nn.Parameter(torch.randn(self.L, D) * 0.02)
        self.block = TransformerBlock(D, cfg.heads, cfg.mlp_ratio, cfg.dropout, cross=shared, gpt2=self.authors)
        self.ln_f = nn.LayerNorm(D)
        if memory:
            self.memory_init = nn.Parameter(torch.randn(D) * 0.02)
            self.memory_head = nn.Linear(D, D)
        # Only the memory token (next memory) and the current token (heads) are read from the output.
        queries = [0, self.L - 1] if memory else [self.L - 1]
        allowed = torch.ones(self.L, self.L, dtype=torch.bool)
        if cfg.attn_mask == "causal":
            allowed = allowed.tril()
        self.register_buffer("allowed", allowed[queries], persistent=False)

    def initial_state(self, B, N, device="cpu"):
        state = torch.zeros(B, N, self.state_dim, device=device)
        if self.memory:
            state = torch.cat([self.memory_init.expand(B, N, self.D), state[..., self.D :]], -1)
        if self.authors:  # zero vectors in every history slot, read as entries; not started
            start = self.m * self.D + self.H * self.D
            state[..., start : start + self.H] = 1.0
        return state

    def unpack(self, state: torch.Tensor):
        B, N, _ = state.shape
        mD = self.m * self.D
        memory = state[..., :mD]
        history = state[..., mD : mD + self.H * self.D].reshape(B, N, self.H, self.D)
        filled = state[..., mD + self.H * self.D : mD + self.H * self.D + self.H] > 0.5
        return memory, history, filled

    def forward(self, x, state, reset, active):
        y, state = self.unroll(x[None], state, reset[None], active[None])
        return y[0], state

    def unroll(self, x, state, reset, active):
        T, B, N, D = x.shape
        H, L = self.H, self.L
        if not self.applies_reset:
            reset = torch.zeros_like(reset)
        if self.detach:  # the reference code: the recurrent state enters every step as a constant
            state = state.detach()
        memory, history0, filled0 = self.unpack(state)
        history, filled = self._histories(x, history0, filled0, reset, active)  # (T+1, B, N, H, D), (T+1, B, N, H)
        tokens = torch.cat([history[:T], x[:, :, :, None]], 3) + self.pos[self.m :]  # (T, B, N, H+1, D)
        ones = torch.ones(T, B, N, 1, dtype=torch.bool, device=x.device)
        keys = torch.cat(([ones] if self.memory else []) + [filled[:T], ones], 3)  # (T, B, N, L)
        # (T, B, N, Q, L, 1), True = may not attend: the rows of the wanted tokens, inverted once here
        blocked = (~(keys[:, :, :, None, :] & self.allowed))[..., None]
        if not self.memory:  # nothing is recurrent: every step at once
            kv = self.block.keys_values(tokens)  # (T, B, N, H+1, 2D)
            rows = tokens[:, :, :, -1:].reshape(T * B, N, 1, D)
            out = self.block(rows, kv.reshape(T * B * N, L, 2 * D), blocked.reshape(T * B * N, 1, L, 1))
            y = self.ln_f(out).reshape(T, B, N, D)
        else:
            # An environment with no active agent left would mask every key; its outputs are unused.
            pool_blocked = (~active & active.any(2, keepdim=True))[:, :, None, :, None]  # (T, B, 1, N, 1)
            if self.authors:
                kv = self.block.keys_values(tokens)
                started = state[..., -1] > 0.5
                y, memory, started = self._authors_loop(memory, started, kv, tokens, blocked, active)
            elif memory_loop.usable(self, x):  # keys and values computed in the loop's C code
                masks = blocked[..., 0], pool_blocked[:, :, 0, :, 0]
                y, memory = memory_loop.fused_loop(self, memory, tokens, *masks, reset, active)
            else:
                kv = self.block.keys_values(tokens)  # (T, B, N, H+1, 2D)
                current = tokens[:, :, :, -1]  # (T, B, N, D)
                y, memory = self._loop(memory, kv, current, blocked, pool_blocked, reset, active)
        parts = [memory] if self.memory else []
        parts += [history[T].reshape(B, N, H * D), filled[T].float()]
        if self.authors:
            parts.append(started[..., None].float())
        new_state = torch.cat(parts, -1)
        untouched = ~(active.any(0) | reset.any(0))  # (B, N): the state stays exactly as it was
        return y, torch.where(untouched[..., None], state, new_state)

    def _loop(self, memory, kv, current, blocked, pool_blocked, reset, active):
        """The recurrent loop, step by step: the reference for ``memory_loop.fused_loop``, which takes the
        tokens and computes their keys and values ``kv`` itself (the masks with trailing axes as
        ``unroll`` builds them here). Returns y (T, B, N, D) and the memory after the last step."""
        T, B, N, D = current.shape
        L = self.L
        init = self.memory_init.expand(B, N, D)
        # unbind, not indexing: the backward of x[t] writes a zero tensor of x's full size per step
        current, kv_steps = current.unbind(0), kv.unbind(0)
        ys = []
        for t in range(T):
            memory = torch.where(reset[t, :, :, None], init, memory)
            if self.detach:
                memory = memory.detach()
            memory_token = memory + self.pos[0]
            kv_t = torch.cat([self.block.keys_values(memory_token)[:, :, None], kv_steps[t]], 2)  # (B, N, L, 2D)
            rows = torch.stack([memory_token, current[t]], 2)  # (B, N, 2, D)
            pool = self.block.pool_keys_values(memory) if self.shared else None
            out = self.block(rows, kv_t.reshape(B * N, L, 2 * D), blocked[t].reshape(B * N, 2, L, 1), pool,
                             pool_blocked[t])  # fmt: skip
            memory_out, y_t = self.ln_f(out).unbind(2)  # (B, N, D) each
            ys.append(y_t)
            memory = torch.where(active[t, :, :, None], self.memory_head(memory_out), memory)
        return torch.stack(ys), memory

    def _authors_loop(self, memory, started, kv, tokens, blocked, active):
        """``_loop`` as the authors' code steps (``variant="authors"``): a started agent's sequence is
        ``[memory; history; current]`` with cross-attention to every agent's memory (shared cores); an
        agent's first step reads ``[history; current]`` at positions 0..H, no pool, and its memory
        becomes the memory head of the current token's output. Returns y, the memory, the started flags."""
        T, B, N, L, _ = tokens.shape
        D = self.D
        shift = self.pos[:-1] - self.pos[1:]  # positions 1..H+1 -> 0..H
        none_blocked = torch.zeros(B * N, 1, L, 1, dtype=torch.bool, device=tokens.device)
        every_agent = torch.zeros(B, 1, N, 1, dtype=torch.bool, device=tokens.device)  # the pool: no agent left out
        ys = []
        for t in range(T):
            if self.detach:
                memory = memory.detach()
            memory_token = memory + self.pos[0]
            kv_t = torch.cat([self.block.keys_values(memory_token)[:, :, None], kv[t]], 2)  # (B, N, L+1, 2D)
            rows = torch.stack([memory_token, tokens[t, :, :, -1]], 2)  # (B, N, 2, D)
            pool = self.block.pool_keys_values(memory) if self.shared else None
            out = self.block(rows, kv_t.reshape(B * N, L + 1, 2 * D), blocked[t].reshape(B * N, 2, L + 1, 1), pool,
                             every_agent)  # fmt: skip
            memory_out, y_t = self.ln_f(out).unbind(2)
            new_memory = self.memory_head(memory_out)
            if not bool(started.all()):
                first = tokens[t] + shift  # (B, N, L, D)
                kv_first = self.block.keys_values(first).reshape(B * N, L, 2 * D)
                out_first = self.block(first[:, :, -1:], kv_first, none_blocked)  # no pool at a first step
                y_first = self.ln_f(out_first)[:, :, 0]
                y_t = torch.where(started[..., None], y_t, y_first)
                new_memory = torch.where(started[..., None], new_memory, self.memory_head(y_first))
            ys.append(y_t)
            memory = torch.where(active[t, :, :, None], new_memory, memory)
            started = started | active[t]
        return torch.stack(ys), memory, started

    def _histories(self, x, history0, filled0, reset, active):
        """Each step's history window, as the step-by-step queue would hold it.

        The queue of step t holds the last H entries written before t: the initial history's H slots,
        then x_s of every step s < t at which the agent was active; a reset at r <= t empties it, so
        entries written before the last reset are masked out (and zeroed). Returns the histories
        (T+1, B, N, H, D) and their filled flags (T+1, B, N, H); index T is the state after the window.
        """
        T, B, N, D = x.shape
        H, device = self.H, x.device
        if T == 1:  # one step (every rollout step): the queue directly, a third of the ops below
            kept = ~reset[0, :, :, None]  # (B, N, 1): a reset empties the queue
            now, now_filled = history0 * kept[..., None], filled0 & kept
            pushed = x[0].detach() if self.detach else x[0]
            after = torch.cat([now[:, :, 1:], pushed[:, :, None]], 2)  # (B, N, H, D): x pushed in
            after_filled = torch.cat([now_filled[:, :, 1:], torch.ones_like(kept)], 2)
            moved = active[0, :, :, None]
            after = torch.where(moved[..., None], after, now)
            # bool flags by logic, not torch.where: ONNX Runtime has no Where for bool values (srmt export)
            filled = (moved & after_filled) | (~moved & now_filled)
            return torch.stack([now, after]), torch.stack([now_filled, filled])
        entries = torch.cat([history0, x.permute(1, 2, 0, 3)], 2)  # (B, N, H+T, D)
        if self.detach:
            entries = entries.detach()
        written = torch.cat([torch.ones(B, N, H, dtype=torch.bool, device=device), active.permute(1, 2, 0)], 2)
        # by_count[c]: the position in ``entries`` of the c-th written entry (unwritten ones go to a spare slot)
        count = written.long().cumsum(2)  # (B, N, H+T)
        slot = torch.where(written, count - 1, H + T)
        positions = torch.arange(H + T, device=device).expand(B, N, H + T)
        by_count = torch.zeros(B, N, H + T + 1, dtype=torch.long, device=device).scatter_(2, slot, positions)
        before = H + torch.cat([torch.zeros_like(active[:1], dtype=torch.long), active.long().cumsum(0)])  # (T+1, B, N)
        wanted = before[..., None] - H + torch.arange(H, device=device)  # (T+1, B, N, H): count of each slot
        where = by_count.gather(2, wanted.permute(1, 2, 0, 3).reshape(B, N, (T + 1) * H))  # (B, N, (T+1)*H)
        # Index work in the (T+1, B, N, H) layout, contiguous: over permuted views, with a gather on an
        # expanded index and a masking multiply, this function took 6.3 ms of an 8-step unroll of 128
        # environments (one thread, profiled: ~0.8 ms for one comparison of 18k entries); now 0.9 ms.
        where = where.view(B, N, T + 1, H).permute(2, 0, 1, 3).contiguous()  # position in entries
        steps = torch.arange(T, device=device).view(T, 1, 1)
        last_reset = torch.where(reset, steps, -1).cummax(0).values  # (T, B, N), -1: none yet
        last_reset = torch.cat([last_reset, last_reset[-1:]])[..., None]  # (T+1, B, N, 1)
        source = where - H  # (T+1, B, N, H): step written, <0: initial
        keep = torch.where(source < 0, last_reset < 0, source >= last_reset)
        initial_filled = filled0[None].expand(T + 1, B, N, H).gather(3, where.clamp(max=H - 1))
        filled = keep & torch.where(source < 0, initial_filled, True)
        # Rows of the flattened entries (and a zero row for the slots a reset emptied), read by one
        # index_select: no gather over an expanded index, no masking multiply.
        rows = entries.reshape(B * N * (H + T), D)
        rows = torch.cat([rows, rows.new_zeros(1, D)])
        first = (torch.arange(B * N, device=device) * (H + T)).view(1, B, N, 1)
        index = torch.where(keep, where + first, B * N * (H + T))
        return rows.index_select(0, index.view(-1)).view(T + 1, B, N, H, D), filled


CORES = {
    "srmt": lambda cfg: MemoryTransformerCore(cfg, memory=True, shared=True),
    "rmt": lambda cfg: MemoryTransformerCore(cfg, memory=True, shared=False),
    "attention": lambda cfg: MemoryTransformerCore(cfg, memory=False, shared=False),
    "gru": GRUCore,
    "empty": EmptyCore,
}
assert tuple(CORES) == CORE_NAMES, "a core added here is named in models/config.py's CORE_NAMES too"


def make_core(cfg: ModelConfig) -> Core:
    if cfg.core not in CORES:
        raise ValueError(f"core: unknown name {cfg.core!r}; valid: {', '.join(CORES)}")
    return CORES[cfg.core](cfg)
