"""Small C kernels for the CPU, built on first use and called through ctypes.

Each kernel is one C file beside the module that uses it, compiled once per source version, sizes and machine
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
from pathlib import Path

import torch

FLAGS = ["-O3", "-march=native", "-ffp-contract=fast", "-shared", "-fPIC", "-std=c99"]
OPENMP = "-fopenmp"  # parts.h: the parts run on torch's OpenMP threads; without it, one after another

_built: dict[tuple[str, tuple[tuple[str, int], ...]], ctypes.CDLL | None] = {}


def _cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "srmt"


def enabled() -> bool:
    return os.environ.get("SRMT_FUSED", "1") != "0"


def pytorch_only() -> bool:
    """Whether PyTorch is recording its own ops (an ONNX export's trace: a C call would not be recorded) or
    transforming them (vmap, grad: TorchRL's losses; our autograd functions do not support them), so the
    callers must run their PyTorch code."""
    transforms = getattr(torch._C, "_are_functorch_transforms_active", None)  # private, hence the guard
    return torch.jit.is_tracing() or bool(transforms and transforms())


def build(source: str | Path, entries: tuple[str, ...], **sizes: int) -> ctypes.CDLL | None:
    """``source`` (a C file's path, or a name beside this module) compiled with ``-D<NAME>=<value>`` per
    size, its ``entries`` returning int; None, with one warning, where it cannot be built. The
    headers beside this module (``parts.h``) are on the include path."""
    key = (str(source), tuple(sorted(sizes.items())))
    if key in _built:
        return _built[key]
    _built[key] = None
    if not enabled():
        return None
    path = source if isinstance(source, Path) else Path(__file__).with_name(source)
    here = Path(__file__).parent
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None or platform.system() not in ("Linux", "Darwin"):
        warnings.warn(f"srmt: no C compiler found; {path.stem} runs its eager (slower) PyTorch code", stacklevel=3)
        return None
    flags = [*FLAGS, *(f"-D{name.upper()}={value}" for name, value in sorted(sizes.items()))]
    headers = b"".join(h.read_bytes() for h in sorted(here.glob("*.h")))
    # -march=native code runs only where it was built: the machine is part of the key
    digest = hashlib.sha256(path.read_bytes() + headers + " ".join(flags).encode() + platform.node().encode())
    target = _cache_dir() / f"{path.stem}-{digest.hexdigest()[:16]}.so"
    if not target.exists():
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:  # atomic: parallel runs may build at once
                built = Path(tmp) / target.name
                for extra in ([OPENMP], []):  # e.g. Apple's clang has no OpenMP: the parts then run in turn
                    done = subprocess.run([compiler, *flags, *extra, f"-I{here}", "-o", str(built), str(path), "-lm"],
                                          capture_output=True, text=True, timeout=120)  # fmt: skip
                    if done.returncode == 0:
                        break
                done.check_returncode()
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


def run(entry, ctx: ctypes.Structure, parts: list[tuple[int, int]], args: list) -> None:
    """``entry(ctx, parts, bounds, args)``: a kernel's ``*_parts`` entry (parts.h) over ``parts``, which
    it runs on torch's OpenMP threads; ``args`` are pointers (ctypes values, arrays or None)."""
    bounds = (ctypes.c_int * (len(parts) + 1))(*[start for start, _ in parts], parts[-1][1])
    values = (ctypes.c_void_p * len(args))(*[ctypes.cast(a, ctypes.c_void_p) if isinstance(a, ctypes.Array)
                                             else a for a in args])  # fmt: skip
    code = entry(ctypes.byref(ctx), len(parts), bounds, values)
    if code:  # -1: no scratch memory; -2: sizes other than the library's (a bug in the caller)
        raise RuntimeError(f"srmt: a C kernel failed (code {code})")


def pointers(tensors) -> ctypes.Array:
    """An array of the tensors' data pointers (the tensors must outlive it)."""
    return (ctypes.c_void_p * len(tensors))(*[t.data_ptr() for t in tensors])


def ptr(t: torch.Tensor | None) -> ctypes.c_void_p | None:
    return None if t is None else ctypes.c_void_p(t.data_ptr())


def per_worker_grads(params, parts: int) -> tuple[torch.Tensor, list[int], list[ctypes.Array]]:
    """Zeroed gradient buffers shaped like ``params``, one set per worker (so workers never add into
    the same floats): the flat (parts, total) tensor, the sizes, and each worker's pointer array."""
    sizes = [p.numel() for p in params]
    flat = torch.zeros(parts, sum(sizes))
    return flat, sizes, [pointers(row.split(sizes)) for row in flat]


def summed(flat: torch.Tensor, sizes: list[int], params) -> list[torch.Tensor]:
    """The workers' gradient buffers added up, shaped like ``params``."""
    return [g.view_as(p) for g, p in zip(flat.sum(0).split(sizes), params)]
