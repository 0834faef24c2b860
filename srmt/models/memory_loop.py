"""The memory cores' recurrent loop as one C call forward and one backward (``memory_loop.c``).

The eager loop in ``cores.py`` (``MemoryTransformerCore._loop``) is the reference and runs wherever
this cannot: on other devices, in float64, with dropout while training, at widths that are not
multiples of 8, or where no C compiler is found (``clib``).
"""

from __future__ import annotations

import ctypes
import operator
from pathlib import Path

import torch

from ..native import clib

# The C enum's order: the block's parameters, then the memory token's position and the initial memory.
PARAMS = (
    "block.ln_self.weight", "block.ln_self.bias", "block.self_attn.q.weight", "block.self_attn.q.bias",
    "block.self_attn.kv.weight", "block.self_attn.kv.bias", "block.self_attn.out.weight", "block.self_attn.out.bias",
    "block.ln_cross.weight", "block.ln_cross.bias", "block.ln_memory.weight", "block.ln_memory.bias",
    "block.cross_attn.q.weight", "block.cross_attn.q.bias", "block.cross_attn.kv.weight", "block.cross_attn.kv.bias",
    "block.cross_attn.out.weight", "block.cross_attn.out.bias", "block.ln_mlp.weight", "block.ln_mlp.bias",
    "block.mlp.0.weight", "block.mlp.0.bias", "block.mlp.2.weight", "block.mlp.2.bias", "ln_f.weight", "ln_f.bias",
    "memory_head.weight", "memory_head.bias", "pos0", "memory_init",
)  # fmt: skip


# Attribute getters, not named_parameters(): that walks the module tree, 3% of a training update (cProfile).
_CROSS = ("block.ln_cross.", "block.ln_memory.", "block.cross_attn.")
_OWN = {shared: [n for n in PARAMS[:-2] if shared or not n.startswith(_CROSS)] for shared in (True, False)}
_GET = {shared: operator.attrgetter(*names) for shared, names in _OWN.items()}


def _parameters(core) -> list[torch.Tensor]:
    """The core's tensors in PARAMS order; RMT has no cross-attention, and its pointers go unread."""
    got = dict(zip(_OWN[core.shared], _GET[core.shared](core)))
    spare = torch.zeros(1)
    return [got.get(name, spare) for name in PARAMS[:-2]] + [core.pos[0], core.memory_init]


class _Loop(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int) for name in ("T", "B", "N", "D", "heads", "L", "F", "shared", "detach")] + [
        (name, ctypes.c_void_p) for name in ("memory0", "tokens", "blocked", "pool_blocked", "reset", "active", "p")
    ]


def library(width: int, heads: int, keys: int, mlp: int) -> ctypes.CDLL | None:
    entries = ("memory_loop_forward_parts", "memory_loop_backward_parts")
    lib = clib.build(Path(__file__).with_name("memory_loop.c"), entries, width=width, heads=heads, keys=keys, mlp=mlp)
    if lib is not None:
        lib.memory_loop_step_floats.restype = ctypes.c_size_t
    return lib


def _sizes(core) -> tuple[int, int, int, int]:
    return core.D, core.block.self_attn.heads, core.L, core.block.mlp[0].out_features


# The C loop keeps up to ten width-long and two MLP-long float arrays per agent on the stack of the
# thread that runs it; OpenMP's worker threads may have as little as 2 MB, so the fused loop is used
# only while those arrays stay far below (512 wide with a 2048 MLP: 36 KB). memory_loop.c refuses to
# build past the same limit.
STACK_LIMIT = 256 * 1024


# The C loop steps one agent at a time through matrix-vector products; PyTorch's eager loop multiplies
# every agent's rows at once. Per agent-step on one core (cores.unroll, 1,024 agents acting / 256
# agents x 8 steps training, srmt and rmt alike): at width 16 the C loop is 1.5-2.5x faster (acting
# 9 vs 15 us, training 22 vs 50 us); at 32 level to mixed; at 64 the eager loop is about as fast acting
# (48 vs 52 us) and 1.6-3x faster training (110-145 vs 200-330 us); at 128 3-4x faster in both. So the
# C loop runs narrow cores (the Bottleneck's) only.
MAX_WIDTH = 24


def stack_bytes(width: int, mlp: int) -> int:
    return 4 * (10 * width + 2 * mlp)


def usable(core: torch.nn.Module, x: torch.Tensor) -> bool:
    """Whether ``core``'s loop can run fused on inputs like ``x``."""
    if clib.pytorch_only():
        return False
    dropout = core.training and core.block.self_attn.dropout > 0
    width, heads, _, mlp = _sizes(core)
    if x.device.type != "cpu" or x.dtype != torch.float32 or dropout or width % 8 or mlp % 8:
        return False  # the C code works in rows of 8 floats
    if width > MAX_WIDTH:
        return False  # slower than the eager loop there
    if stack_bytes(width, mlp) > STACK_LIMIT:
        return False  # its per-agent arrays live on the stack of an OpenMP thread
    return library(*_sizes(core)) is not None


def _loop(meta: tuple[int, ...], inputs: tuple[torch.Tensor, ...], params: ctypes.Array) -> _Loop:
    """The C struct over ``inputs`` (memory0, tokens, blocked, pool_blocked, reset, active); the
    tensors and ``params`` must outlive it."""
    loop = _Loop(*meta)
    for (name, _), t in zip(_Loop._fields_[len(meta) :], inputs):
        setattr(loop, name, t.data_ptr())
    loop.p = ctypes.cast(params, ctypes.c_void_p)
    return loop


INPUTS = 6  # memory0, tokens and the four masks, before the parameters


class _MemoryLoop(torch.autograd.Function):
    @staticmethod
    def forward(ctx, meta, keep, *tensors):
        inputs, params = tensors[:INPUTS], tensors[INPUTS:]
        T, B, N, D, heads, L, F, _, _ = meta
        pointers = clib.pointers(params)
        loop = _loop(meta, inputs, pointers)
        lib = library(D, heads, L, F)
        y, memory = torch.empty(T, B, N, D), torch.empty(B, N, D)
        # keep: every step's intermediates, for the backward to read (ctx.needs_input_grad cannot tell:
        # it is True under no_grad too)
        saved = torch.empty(T * B, lib.memory_loop_step_floats(ctypes.byref(loop))) if keep else None
        clib.run(lib.memory_loop_forward_parts, loop, clib.split(B), [clib.ptr(t) for t in (y, memory, saved)])
        if keep:
            ctx.meta = meta
            ctx.save_for_backward(*inputs, saved, *params)
        return y, memory

    @staticmethod
    def backward(ctx, dy, dmemory):
        saved_tensors = ctx.saved_tensors
        inputs, saved, params = saved_tensors[:INPUTS], saved_tensors[INPUTS], saved_tensors[INPUTS + 1 :]
        memory0, tokens = inputs[:2]
        T, B, N, D, heads, L, F, _, _ = ctx.meta
        pointers = clib.pointers(params)
        loop = _loop(ctx.meta, inputs, pointers)
        dy = torch.zeros(T, B, N, D) if dy is None else dy.contiguous()
        dmemory = torch.zeros(B, N, D) if dmemory is None else dmemory.contiguous()
        dmemory0, dtokens = torch.empty_like(memory0), torch.empty_like(tokens)
        ranges = clib.split(B)
        flat, sizes, grads = clib.per_worker_grads(params, len(ranges))
        lib = library(D, heads, L, F)
        outs = [clib.ptr(t) for t in (saved, dy, dmemory, dmemory0, dtokens)]
        clib.run(lib.memory_loop_backward_parts, loop, ranges, outs + grads)
        dparams = clib.summed(flat, sizes, params)
        return (None, None, dmemory0, dtokens, None, None, None, None, *dparams)


def _bytes(mask: torch.Tensor) -> torch.Tensor:
    """A mask as the C code reads it, one byte per entry; a bool tensor already is one (no copy)."""
    mask = mask.contiguous()
    return mask.view(torch.uint8) if mask.dtype == torch.bool else mask.to(torch.uint8)


def fused_loop(core, memory, tokens, blocked, pool_blocked, reset, active):
    """The fused form of ``MemoryTransformerCore``'s loop, with the tokens' keys and values.
    memory (B, N, D); tokens (T, B, N, L-1, D), the history tokens and the current one, positions
    added; blocked (T, B, N, 2, L) True = may not attend; pool_blocked (T, B, N); reset, active
    (T, B, N). Returns y (T, B, N, D) and the memory after the last step (B, N, D)."""
    params = [p.contiguous() for p in _parameters(core)]
    T, B, N, _, D = tokens.shape
    meta = (T, B, N, *_sizes(core), int(core.shared), int(core.detach))
    masks = [_bytes(m) for m in (blocked, pool_blocked, reset, active)]
    tensors = (memory.contiguous(), tokens.contiguous(), *masks, *params)
    keep = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    return _MemoryLoop.apply(meta, keep, *tensors)
