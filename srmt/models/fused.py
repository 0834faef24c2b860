"""The memory cores' recurrent loop as one C call forward and one backward (``memory_loop.c``).

The eager loop in ``cores.py`` is the reference and runs wherever this cannot: on other devices,
in float64, with dropout while training, or where no C compiler is found. The library is compiled
once per source version and machine into ``$XDG_CACHE_HOME/srmt`` (``~/.cache/srmt``) with the
system's ``cc`` and loaded with ctypes, so it needs no torch headers and builds in about a second.
``SRMT_FUSED=0`` turns it off.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

SOURCE = Path(__file__).with_name("memory_loop.c")
FLAGS = ["-O3", "-march=native", "-ffp-contract=fast", "-shared", "-fPIC", "-std=c99"]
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


class _Loop(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int) for name in ("T", "B", "N", "D", "heads", "L", "F", "shared", "detach")] + [
        (name, ctypes.c_void_p) for name in ("memory0", "kvs", "cur", "blocked", "pool_blocked", "reset", "active", "p")
    ]


_libraries: dict[tuple[int, int, int, int], ctypes.CDLL | None] = {}


def _cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "srmt"


def library(width: int, heads: int, keys: int, mlp: int) -> ctypes.CDLL | None:
    """The loop compiled for these sizes, built on first use; None (with one warning) where it cannot be."""
    size = (width, heads, keys, mlp)
    if size in _libraries:
        return _libraries[size]
    _libraries[size] = None
    if os.environ.get("SRMT_FUSED", "1") == "0":
        return None
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None or platform.system() not in ("Linux", "Darwin"):
        warnings.warn("srmt: no C compiler found; the memory cores run their eager (slower) loop", stacklevel=2)
        return None
    flags = [*FLAGS, f"-DWIDTH={width}", f"-DHEADS={heads}", f"-DKEYS={keys}", f"-DMLP={mlp}"]
    # -march=native code runs only where it was built: the machine is part of the key
    key = hashlib.sha256(SOURCE.read_bytes() + " ".join(flags).encode() + platform.node().encode()).hexdigest()[:16]
    path = _cache_dir() / f"memory_loop-{width}-{key}.so"
    if not path.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=path.parent) as tmp:  # atomic: parallel runs may build at once
                built = Path(tmp) / path.name
                subprocess.run([compiler, *flags, "-o", str(built), str(SOURCE), "-lm"], check=True,
                               capture_output=True, text=True, timeout=120)  # fmt: skip
                os.replace(built, path)
        except (OSError, subprocess.SubprocessError) as e:
            detail = getattr(e, "stderr", "") or str(e)
            warnings.warn(f"srmt: building {SOURCE.name} failed ({detail.strip()[:200]}); the memory cores run "
                          "their eager (slower) loop", stacklevel=2)  # fmt: skip
            return None
    lib = ctypes.CDLL(str(path))
    lib.memory_loop_forward.restype = lib.memory_loop_backward.restype = ctypes.c_int
    _libraries[size] = lib
    return lib


def _sizes(core) -> tuple[int, int, int, int]:
    return core.D, core.block.self_attn.heads, core.L, core.block.mlp[0].out_features


def usable(core: torch.nn.Module, x: torch.Tensor) -> bool:
    """Whether ``core``'s loop can run fused on inputs like ``x``."""
    dropout = core.training and core.block.self_attn.dropout > 0
    width, heads, _, mlp = _sizes(core)
    if x.device.type != "cpu" or x.dtype != torch.float32 or dropout or width % 8 or mlp % 8:
        return False  # the C code works in rows of 8 floats
    return library(*_sizes(core)) is not None


def _workers(B: int) -> list[tuple[int, int]]:
    """The environments split into one range per intra-op thread."""
    n = max(1, min(torch.get_num_threads(), B))
    edges = [B * i // n for i in range(n + 1)]
    return [(edges[i], edges[i + 1]) for i in range(n)]


_pool: ThreadPoolExecutor | None = None


def _run(fn, ranges: list[tuple[int, int]]) -> None:
    """fn(i, b0, b1) for each range i, in parallel (ctypes releases the GIL during the call)."""
    global _pool
    if len(ranges) == 1:
        codes = [fn(0, *ranges[0])]
    else:
        if _pool is None or _pool._max_workers < len(ranges):
            _pool = ThreadPoolExecutor(max_workers=len(ranges), thread_name_prefix="srmt-loop")
        codes = list(_pool.map(lambda i: fn(i, *ranges[i]), range(len(ranges))))
    if any(codes):  # -1: no scratch memory; -2: sizes other than the library's (a bug here)
        raise RuntimeError(f"srmt: the fused memory loop failed (code {max(codes, key=abs)})")


def _pointers(tensors) -> ctypes.Array:
    return (ctypes.c_void_p * len(tensors))(*[t.data_ptr() for t in tensors])


def _loop(meta: tuple[int, ...], inputs: tuple[torch.Tensor, ...], params: ctypes.Array) -> _Loop:
    """The C struct over ``inputs`` (memory0, kvs, cur, blocked, pool_blocked, reset, active); the
    tensors and ``params`` must outlive it."""
    loop = _Loop(*meta)
    for (name, _), t in zip(_Loop._fields_[len(meta) :], inputs):
        setattr(loop, name, t.data_ptr())
    loop.p = ctypes.cast(params, ctypes.c_void_p)
    return loop


def _ptr(t: torch.Tensor) -> ctypes.c_void_p:
    return ctypes.c_void_p(t.data_ptr())


class _MemoryLoop(torch.autograd.Function):
    @staticmethod
    def forward(ctx, meta, *tensors):
        inputs, params = tensors[:7], tensors[7:]
        T, B, N, D, heads, L, F, _, _ = meta
        pointers = _pointers(params)
        loop = _loop(meta, inputs, pointers)
        y, memory, memories = torch.empty(T, B, N, D), torch.empty(B, N, D), torch.empty(T, B, N, D)
        lib = library(D, heads, L, F)
        _run(lambda _, b0, b1: lib.memory_loop_forward(ctypes.byref(loop), b0, b1, _ptr(y), _ptr(memory),
             _ptr(memories)), _workers(B))  # fmt: skip
        ctx.meta = meta
        ctx.save_for_backward(*inputs, memories, *params)
        return y, memory

    @staticmethod
    def backward(ctx, dy, dmemory):
        saved = ctx.saved_tensors
        inputs, memories, params = saved[:7], saved[7], saved[8:]
        memory0, kvs, cur = inputs[:3]
        T, B, N, D, heads, L, F, _, _ = ctx.meta
        pointers = _pointers(params)
        loop = _loop(ctx.meta, inputs, pointers)
        dy = torch.zeros(T, B, N, D) if dy is None else dy.contiguous()
        dmemory = torch.zeros(B, N, D) if dmemory is None else dmemory.contiguous()
        dmemory0, dkvs, dcur = torch.empty_like(memory0), torch.empty_like(kvs), torch.empty_like(cur)
        ranges = _workers(B)
        sizes = [p.numel() for p in params]
        flat = torch.zeros(len(ranges), sum(sizes))  # one gradient buffer per worker, added up after
        grads = [_pointers(row.split(sizes)) for row in flat]
        lib = library(D, heads, L, F)
        _run(lambda i, b0, b1: lib.memory_loop_backward(ctypes.byref(loop), b0, b1, _ptr(memories), _ptr(dy),
             _ptr(dmemory), _ptr(dmemory0), _ptr(dkvs), _ptr(dcur), grads[i]), ranges)  # fmt: skip
        dparams = [g.view_as(p) for g, p in zip(flat.sum(0).split(sizes), params)]
        return (None, dmemory0, dkvs, dcur, None, None, None, None, *dparams)


def memory_loop(core, memory, kv_steps, current, blocked, pool_blocked, reset, active):
    """The fused form of ``MemoryTransformerCore``'s loop. memory (B, N, D); kv_steps (T, B, N, L-1, 2D),
    the history and current tokens' keys and values; current (T, B, N, D); blocked (T, B, N, 2, L)
    True = may not attend; pool_blocked (T, B, N); reset, active (T, B, N). Returns y (T, B, N, D) and
    the memory after the last step (B, N, D)."""
    named = dict(core.named_parameters())
    spare = torch.zeros(1)  # RMT has no cross-attention: its pointers go unread
    params = [named.get(name, spare) for name in PARAMS[:-2]] + [core.pos[0], core.memory_init]
    params = [p.contiguous() for p in params]
    T, B, N, D = current.shape
    meta = (T, B, N, *_sizes(core), int(core.shared), int(core.detach))
    masks = [m.contiguous().to(torch.uint8) for m in (blocked, pool_blocked, reset, active)]
    return _MemoryLoop.apply(meta, memory.contiguous(), kv_steps.contiguous(), current.contiguous(), *masks, *params)
