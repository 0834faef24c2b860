"""Helpers that many test modules share: the repository root, the CLI run in a subprocess (as a user
runs it), and a snapshot of a folder's files to show that a command changed nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def srmt(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python -m srmt ARGS`` in ``cwd``, its output captured as text."""
    return subprocess.run([sys.executable, "-m", "srmt", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)  # fmt: skip


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_refused(args: list[str], message: str, cwd: Path) -> subprocess.CompletedProcess:
    """``srmt ARGS`` in ``cwd`` exits 2 with one stderr line, ``srmt: error: ...`` holding ``message``,
    before any progress bar, and leaves every file of ``cwd`` as it was."""
    before = snapshot(cwd)
    proc = srmt(*args, cwd=cwd)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("srmt: error: "), proc.stderr
    assert message in lines[0]
    assert "%|" not in proc.stderr  # refused before any progress bar
    assert snapshot(cwd) == before
    return proc


def pytest_configure(config) -> None:
    # torch's one-thread-per-core default spins beside any other busy process (another job of the CI machine,
    # a training run): 30 Bottleneck episodes took 2.5 s instead of 0.2 s. The tests' own torch work adapts
    # to the load as srmt's commands do; under pytest-xdist each worker takes its share of the cores.
    import os

    from srmt.threads import set_threads, threads_per_job

    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    set_threads(threads_per_job(workers) if workers > 1 else 0)
