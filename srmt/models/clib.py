"""Small C kernels for the CPU, built on first use and called through ctypes.

Each kernel is one C file next to this module, compiled once per source version, sizes and machine
into ``$XDG_CACHE_HOME/srmt`` (``~/.cache/srmt``) with the system's ``cc``: no torch headers, about a
second per build. Where no compiler is found (or ``SRMT_FUSED=0``) ``build`` gives None and the
callers run their eager PyTorch code, which stays the reference that tests compare against.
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

FLAGS = ["-O3", "-march=native", "-ffp-contract=fast", "-shared", "-fPIC", "-std=c99"]

_built: dict[tuple[str, tuple[tuple[str, int], ...]], ctypes.CDLL | None] = {}


def _cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "srmt"


def enabled() -> bool:
    return os.environ.get("SRMT_FUSED", "1") != "0"


def build(source: str, entries: tuple[str, ...], **sizes: int) -> ctypes.CDLL | None:
    """``source`` (a C file beside this module) compiled with ``-D<NAME>=<value>`` per size, its
    ``entries`` returning int; None, with one warning, where it cannot be built."""
    key = (source, tuple(sorted(sizes.items())))
    if key in _built:
        return _built[key]
    _built[key] = None
    if not enabled():
        return None
    path = Path(__file__).with_name(source)
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None or platform.system() not in ("Linux", "Darwin"):
        warnings.warn(f"srmt: no C compiler found; {path.stem} runs its eager (slower) PyTorch code", stacklevel=3)
        return None
    flags = [*FLAGS, *(f"-D{name.upper()}={value}" for name, value in sorted(sizes.items()))]
    # -march=native code runs only where it was built: the machine is part of the key
    digest = hashlib.sha256(path.read_bytes() + " ".join(flags).encode() + platform.node().encode()).hexdigest()
    target = _cache_dir() / f"{path.stem}-{digest[:16]}.so"
    if not target.exists():
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:  # atomic: parallel runs may build at once
                built = Path(tmp) / target.name
                subprocess.run([compiler, *flags, "-o", str(built), str(path), "-lm"], check=True,
                               capture_output=True, text=True, timeout=120)  # fmt: skip
                os.replace(built, target)
        except (OSError, subprocess.SubprocessError) as e:
            detail = (getattr(e, "stderr", "") or str(e)).strip()[:200]
            warnings.warn(f"srmt: building {path.name} failed ({detail}); it runs its eager (slower) PyTorch code",
                          stacklevel=3)  # fmt: skip
            return None
    lib = ctypes.CDLL(str(target))
    for entry in entries:
        getattr(lib, entry).restype = ctypes.c_int
    _built[key] = lib
    return lib


def split(count: int) -> list[tuple[int, int]]:
    """``range(count)`` in one contiguous part per intra-op thread."""
    n = max(1, min(torch.get_num_threads(), count))
    edges = [count * i // n for i in range(n + 1)]
    return [(edges[i], edges[i + 1]) for i in range(n)]


_pool: ThreadPoolExecutor | None = None


def run(fn, parts: list[tuple[int, int]]) -> None:
    """fn(i, start, stop) for each part i, in parallel: ctypes releases the GIL during a call."""
    global _pool
    if len(parts) == 1:
        codes = [fn(0, *parts[0])]
    else:
        if _pool is None or _pool._max_workers < len(parts):
            _pool = ThreadPoolExecutor(max_workers=len(parts), thread_name_prefix="srmt-clib")
        codes = list(_pool.map(lambda i: fn(i, *parts[i]), range(len(parts))))
    if any(codes):  # -1: no scratch memory; -2: sizes other than the library's (a bug in the caller)
        raise RuntimeError(f"srmt: a C kernel failed (code {max(codes, key=abs)})")


def pointers(tensors) -> ctypes.Array:
    """An array of the tensors' data pointers (the tensors must outlive it)."""
    return (ctypes.c_void_p * len(tensors))(*[t.data_ptr() for t in tensors])


def ptr(t: torch.Tensor) -> ctypes.c_void_p:
    return ctypes.c_void_p(t.data_ptr())


def per_worker_grads(params, parts: int) -> tuple[torch.Tensor, list[int], list[ctypes.Array]]:
    """Zeroed gradient buffers shaped like ``params``, one set per worker (so workers never add into
    the same floats): the flat (parts, total) tensor, the sizes, and each worker's pointer array."""
    sizes = [p.numel() for p in params]
    flat = torch.zeros(parts, sum(sizes))
    return flat, sizes, [pointers(row.split(sizes)) for row in flat]


def summed(flat: torch.Tensor, sizes: list[int], params) -> list[torch.Tensor]:
    """The workers' gradient buffers added up, shaped like ``params``."""
    return [g.view_as(p) for g, p in zip(flat.sum(0).split(sizes), params)]
