"""CPU threads that hold up when other processes compete for the cores.

Measured on a 2-core machine (``srmt bench train --cores srmt``, agent-steps/s, 2026-12-18): idle,
2 threads 58.8k, 1 thread 39.2k; with one busy process beside it, 2 threads 19.5k (the OpenMP team
waits for a thread that the other process has descheduled), 1 thread 37.5k. A passive OpenMP wait
policy does not help: idle 2 threads fall to 47.2k, because every one of the many small ops then
wakes a sleeping thread. So the right thread count depends on what else runs, and that changes
during a run (adaptive: 60.3k idle, 41.1k beside the busy process).

``threads=0`` (the default everywhere) therefore adapts: every couple of seconds it reads how many
cores the *other* processes kept busy (``/proc/stat`` minus this process's own CPU time) and uses
the cores left, at least one. A fixed ``threads > 0`` is never changed. Parallel jobs of
``srmt sweep`` get fixed, split counts (``threads_per_job``).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator

ADAPT_INTERVAL_S = 2.0


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def threads_per_job(jobs: int) -> int:
    """Intra-op threads for each of ``jobs`` processes sharing this machine's cores."""
    return max(1, cpu_count() // max(1, jobs))


def _busy_seconds() -> float | None:
    """CPU-seconds all processes of the machine have been busy since boot (None: no /proc/stat)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()[1:]
    except OSError:
        return None
    user, nice, system, _idle, _iowait, irq, softirq = (int(v) for v in fields[:7])
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


class _Governor:
    def __init__(self) -> None:
        self.adaptive = False
        self.mark: tuple[float, float, float] | None = None

    def _sample(self) -> tuple[float, float, float] | None:
        busy = _busy_seconds()
        return None if busy is None else (time.perf_counter(), busy, time.process_time())

    def others_busy(self, since: tuple[float, float, float], now: tuple[float, float, float]) -> float:
        """Cores kept busy by other processes between two samples."""
        wall = now[0] - since[0]
        return max(0.0, (now[1] - since[1]) - (now[2] - since[2])) / max(wall, 1e-9)

    def start(self, threads: int) -> None:
        import torch

        self.adaptive = threads <= 0
        if not self.adaptive:
            torch.set_num_threads(threads)
            return
        self.mark = self._sample()
        if self.mark is None:  # no /proc: one thread per core, as torch does
            self.adaptive = False
            torch.set_num_threads(cpu_count())
            return
        time.sleep(0.25)  # a first look at the machine before any work starts
        self.adapt(force=True)

    def adapt(self, force: bool = False) -> None:
        if not self.adaptive or self.mark is None:
            return
        now = time.perf_counter()
        if not force and now - self.mark[0] < ADAPT_INTERVAL_S:
            return
        sample = self._sample()
        if sample is None:
            return
        import torch

        wanted = max(1, cpu_count() - round(self.others_busy(self.mark, sample)))
        if wanted != torch.get_num_threads():
            torch.set_num_threads(wanted)
        self.mark = sample


_GOVERNOR = _Governor()


def set_threads(threads: int) -> None:
    """``threads`` > 0: exactly that many intra-op threads; 0: adapt to the load (see the module)."""
    if threads < 0:
        raise ValueError(f"threads: expected 0 (adapt to the load) or a positive count, got {threads}")
    _GOVERNOR.start(threads)


def adapt_threads() -> None:
    """Cheap; call it once per unit of work (an update, a batch): re-reads the load every few seconds."""
    _GOVERNOR.adapt()


@contextlib.contextmanager
def busy_load(processes: int) -> Iterator[None]:
    """``processes`` busy-loop processes competing for the CPU while the block runs."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(processes)]
    try:
        time.sleep(0.5 if procs else 0.0)  # let them start before anything is measured
        yield
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()
