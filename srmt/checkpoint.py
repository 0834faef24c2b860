"""Checkpoints: plain tensors and numbers in a ``torch.save`` file, loaded with ``weights_only=True``
(no pickled code runs), written atomically (temp file, then rename), the last few kept."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import torch

FORMAT = "srmt-checkpoint"
VERSION = 1
_NAME = re.compile(r"^ckpt_(\d{12})\.pt$")


class CheckpointError(ValueError):
    pass


def checkpoint_path(directory: Path, update: int) -> Path:
    return directory / f"ckpt_{update:012d}.pt"


def list_checkpoints(directory: Path) -> list[Path]:
    if not directory.is_dir():
        return []
    found = [p for p in directory.iterdir() if _NAME.match(p.name)]
    return sorted(found, key=lambda p: int(_NAME.match(p.name).group(1)))


def save_checkpoint(directory: Path, update: int, payload: dict[str, Any], keep: int, name: str = "") -> Path:
    """Writes ``ckpt_<update>.pt`` (or ``name``) and keeps the newest ``keep`` numbered ones."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name if name else checkpoint_path(directory, update)
    tmp = path.with_suffix(".tmp")
    torch.save({"format": FORMAT, "version": VERSION, **payload}, tmp)
    os.replace(tmp, path)
    for old in list_checkpoints(directory)[:-keep] if keep > 0 else []:
        old.unlink(missing_ok=True)
    return path


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or the newest checkpoint of a run folder (or its ``checkpoints/``)."""
    p = Path(path)
    if p.is_dir():
        found = list_checkpoints(p / "checkpoints") or list_checkpoints(p)
        if not found:
            raise CheckpointError(f"checkpoint: no checkpoint files in {p}")
        return found[-1]
    if not p.exists():
        raise CheckpointError(f"checkpoint: {p} does not exist")
    return p


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    p = resolve_checkpoint(path)
    try:
        data = torch.load(p, map_location=device, weights_only=True)
    except Exception as err:  # any unreadable file: truncated, not a torch file, pickled objects
        reason = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
        raise CheckpointError(f"checkpoint: cannot read {p}: {reason}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint: {p} is not an srmt checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(f"checkpoint: {p} has format version {data.get('version')}, this srmt reads {VERSION}")
    data["path"] = str(p)
    return data
