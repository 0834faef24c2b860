"""Checkpoints: plain tensors and numbers in a ``torch.save`` file, loaded with ``weights_only=True``
(no pickled code runs), written atomically (temp file, then rename), the last few kept."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch loads where a checkpoint is read or written, not where one is only named
    import torch

FORMAT = "srmt-checkpoint"
VERSION = 1
_NAME = re.compile(r"^ckpt_(\d{12})\.pt$")


class CheckpointError(ValueError):
    pass


def checkpoint_path(directory: Path, update: int) -> Path:
    return directory / f"ckpt_{update:012d}.pt"


def checkpoint_update(path: Path) -> int:
    """The update number in a numbered checkpoint's name (``ckpt_<update>.pt``)."""
    match = _NAME.match(path.name)
    if match is None:
        raise ValueError(f"checkpoint: {path.name} is not named ckpt_<update>.pt")
    return int(match.group(1))


def list_checkpoints(directory: Path) -> list[Path]:
    if not directory.is_dir():
        return []
    return sorted((p for p in directory.iterdir() if _NAME.match(p.name)), key=checkpoint_update)


def save_checkpoint(directory: Path, update: int, payload: dict[str, Any], keep: int, name: str = "") -> Path:
    """Writes ``ckpt_<update>.pt`` (or ``name``) and keeps the newest ``keep`` numbered ones."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name if name else checkpoint_path(directory, update)
    tmp = path.with_suffix(".tmp")
    import torch

    torch.save({"format": FORMAT, "version": VERSION, **payload}, tmp)
    os.replace(tmp, path)
    for old in list_checkpoints(directory)[:-keep] if keep > 0 else []:
        old.unlink(missing_ok=True)
    return path


# What acting and shipping need of a checkpoint: the config, the weights, the counters and the
# training-map score the sweep picks the best seed by. The optimiser and random states are for resuming
# only (two thirds of a MAMBA checkpoint).
POLICY_KEYS = ("config", "model", "update", "agent_steps", "best_score", "solved_streak")


def save_policy(checkpoint: dict[str, Any], path: Path) -> Path:
    """Writes the acting part of ``checkpoint`` (``POLICY_KEYS``) to ``path``, atomically."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "version": VERSION, **{k: checkpoint[k] for k in POLICY_KEYS if k in checkpoint}},
               tmp)  # fmt: skip
    os.replace(tmp, path)
    return path


def save_travelling(checkpoint: dict[str, Any], path: Path) -> Path:
    """Writes ``checkpoint`` to ``path`` atomically without the entries it names ``local_keys`` (state
    too large to travel, which resuming rebuilds)."""
    import torch

    local = set(checkpoint.get("local_keys", ())) | {"local_keys", "path"}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({k: v for k, v in checkpoint.items() if k not in local}, tmp)
    os.replace(tmp, path)
    return path


def remove_stale_temporaries(*directories: Path) -> None:
    """Half-written ``*.tmp`` files of a write that a kill interrupted."""
    for d in directories:
        if d.is_dir():
            for p in d.glob("*.tmp"):
                p.unlink(missing_ok=True)


def load_newest_good(directory: Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    """The newest readable checkpoint of ``directory``. Unreadable newer ones (a truncated file, say)
    are renamed ``*.corrupt``, out of the way of retention and later resumes, with a warning."""
    import sys

    found = list_checkpoints(directory)
    if not found:
        raise CheckpointError(f"resume: no checkpoint in {directory}")
    for path in reversed(found):
        try:
            return load_checkpoint(path, device)
        except CheckpointError as err:
            path.rename(path.with_name(path.name + ".corrupt"))
            print(f"srmt: warning: {err}; set aside as {path.name}.corrupt, trying an older one", file=sys.stderr)
    raise CheckpointError(f"resume: every checkpoint in {directory} is unreadable (renamed *.corrupt)")


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or the newest checkpoint of a run folder (or its ``checkpoints/``)."""
    p = Path(path)
    if p.is_dir():
        found = list_checkpoints(p / "checkpoints") or list_checkpoints(p)
        if not found:
            others = sorted(p.glob("*.pt"))
            if others:  # a folder of policies, such as the shipped checkpoints/: which one is meant?
                raise CheckpointError(f"checkpoint: {p} is not a run folder (no ckpt_<update>.pt in it or in its "
                                      f"checkpoints/) but holds {len(others)} .pt files; name the ones to use, "
                                      f"e.g. {others[0]}")  # fmt: skip
            raise CheckpointError(f"checkpoint: no checkpoint files in {p}")
        return found[-1]
    if not p.exists():
        raise CheckpointError(f"checkpoint: {p} does not exist")
    return p


def _reason(err: Exception) -> str:
    """The first line of a load error, without torch's advice to load with ``weights_only=False``:
    that would run whatever code a pickled file carries."""
    text = str(err)
    if "weights_only" in text or "Unsupported global" in text or "WeightsUnpickler" in text:
        return "it holds pickled Python objects, which srmt never loads (only plain tensors and numbers)"
    first = text.strip().splitlines()[0] if text.strip() else ""
    return f"{type(err).__name__}: {first}" if first else type(err).__name__


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict[str, Any]:
    import torch

    p = resolve_checkpoint(path)
    try:
        data = torch.load(p, map_location=device, weights_only=True)
    except Exception as err:  # any unreadable file: truncated, not a torch file, pickled objects
        raise CheckpointError(f"checkpoint: cannot read {p}: {_reason(err)}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint: {p} is not an srmt checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(f"checkpoint: {p} has format version {data.get('version')}, this srmt reads {VERSION}")
    data["path"] = str(p)
    return data
