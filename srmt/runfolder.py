"""Run folders: starting, replacing and resuming them, and stopping a run cleanly on a signal."""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .checkpoint import list_checkpoints, load_newest_good, remove_stale_temporaries
from .runlog import LOG_FILES

RUN_FILES = (*LOG_FILES, "config.json", "best.pt", "checkpoints")


class Interrupted(Exception):
    """A run stopped by SIGINT/SIGTERM after writing a checkpoint."""

    def __init__(self, signum: int, checkpoint: Path | None, out: Path, launcher: str = ""):
        self.signum, self.checkpoint, self.out = signum, checkpoint, out
        name = signal.Signals(signum).name
        command = f"{launcher + ' ' if launcher else ''}srmt train --out {out} --resume"
        super().__init__(f"stopped by {name}; checkpoint {checkpoint}; continue with: {command}")


def check_run_folder(out: Path, resume: bool, force: bool) -> list[str]:
    """The one-line error for a run folder that cannot be started or resumed as asked; changes
    nothing. Returns the run files present in ``out``."""
    present = [name for name in RUN_FILES if (out / name).exists()]
    has_checkpoint = bool(list_checkpoints(out / "checkpoints"))
    if resume and not has_checkpoint:
        if present:
            raise ValueError(f"resume: no checkpoint in {out} (the run stopped before its first one); "
                             "start it again with --force")  # fmt: skip
        raise ValueError(f"resume: no checkpoint in {out}; there is no run to continue")
    if not resume and present and not force:
        what = "a run" if has_checkpoint else "a run's logs but no checkpoint"
        hint = "continue it with --resume, replace it with --force, or pick another --out"
        raise ValueError(f"out: {out} already holds {what}; {hint}")
    return present


def prepare_run_folder(out: Path, resume: bool, force: bool) -> dict[str, Any] | None:
    """Checks ``out`` for a fresh run, clears it with ``force``, or loads the checkpoint to resume
    (the newest readable one). Stale temporaries of interrupted writes are removed either way."""
    present = check_run_folder(out, resume, force)
    remove_stale_temporaries(out, out / "checkpoints")
    if resume:
        return load_newest_good(out / "checkpoints")
    for name in present:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    return None


class _Flag:
    signum = 0


@contextlib.contextmanager
def stop_signals() -> Iterator[_Flag]:
    """SIGINT and SIGTERM set ``flag.signum`` instead of killing the process, so the loop that reads it
    can finish its step and save. A second signal while saving is not caught twice: it stops at once."""
    flag = _Flag()

    def handler(signum, _frame):
        if flag.signum:
            signal.signal(signum, signal.SIG_DFL)
            signal.raise_signal(signum)
        flag.signum = signum

    try:
        previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: signals stay as they are
        yield flag
        return
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def stop_with_parent(parent: int) -> None:
    """Asks the kernel for a SIGTERM when ``parent`` dies (Linux; elsewhere nothing). A sweep starts its
    runs in their own session, so that a signal to the terminal's process group reaches them once, through
    the sweep; this keeps a run from training on unwatched when the sweep itself is killed outright: it
    stops as on any SIGTERM, with a checkpoint."""
    if sys.platform != "linux":
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the request: nothing started yet, nothing to save
        os.kill(os.getpid(), signal.SIGTERM)
