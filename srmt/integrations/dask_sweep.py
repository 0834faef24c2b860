"""``srmt sweep ... --executor dask://HOST:PORT``: the sweep's grid on a Dask distributed cluster (the engine
pogema-toolbox uses for its evaluation grids) instead of this machine's process pool.

Each unfinished run is one task: it trains (or resumes) the run, evaluates it and writes its records and
summary, exactly as a local sweep's child process does (``srmt.sweep.run_one``), so the results are the
same. ``--work`` and ``--out`` must be paths every worker sees (a shared filesystem). The run's lock
(``work/<run>.lock``) keeps two sweeps from training one run; a running task parks its run into
``out/inflight`` every ``--park-every`` seconds, so a lost worker or a stopped sweep resumes from there
(or from the run folder) when the same command is given again. One run per worker thread: start workers
with ``--nthreads 1`` (a run sets its process's torch threads to ``--threads``).
"""

from __future__ import annotations

import sys
import threading
from pathlib import Path


def scheduler_address(executor: str) -> str:
    """``dask://HOST:PORT`` (or ``tcp://HOST:PORT``) -> the scheduler address Dask's client takes."""
    if executor.startswith("dask://"):
        return "tcp://" + executor.removeprefix("dask://")
    if executor.startswith("tcp://"):
        return executor
    raise ValueError(f"executor: expected local or dask://HOST:PORT, got {executor!r}")


def run_task(spec: dict, work: str, out: str, total_steps: int | None, threads: int, park_every: float) -> dict:
    """One run on a worker: ``run_one`` under the run's lock, parked every ``park_every`` seconds while it
    trains. Returns its summary, or ``{"skipped": name}`` when another sweep is training it."""
    from ..sweep import RunSpec, _park_running, claim, run_one

    run = RunSpec(spec["regime"], spec["reward"], spec["core"], int(spec["seed"]))
    work_dir, out_dir = Path(work), Path(out)
    lock = claim(work_dir, run.name)
    if lock is None:
        return {"skipped": run.name}
    done = threading.Event()

    def keep_parking() -> None:
        while park_every and not done.wait(park_every):
            _park_running(work_dir / run.name, out_dir / "inflight" / run.name)

    parker = threading.Thread(target=keep_parking, daemon=True)
    parker.start()
    try:
        return run_one(run, work_dir, out_dir, total_steps, threads)
    finally:
        done.set()
        parker.join()
        lock.close()


def run_sweep_on_dask(specs: list, out: Path, work: Path, executor: str, total_steps: int | None,
                      park_every: float, threads: int) -> int:  # fmt: skip
    """Submits every unfinished run of ``specs`` to the cluster at ``executor`` and waits for them; returns
    the number of failed runs (negative: stopped by Ctrl-C, the runs cancelled; rerun to continue)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError("executor: Dask needs the distributed package (pip install 'srmt[dask]')") from None
    from ..sweep import finished, scores_in_words, write_progress

    out, work = out.resolve(), work.resolve()  # workers have their own working directories
    todo = [s for s in specs if finished(out, s) is None]
    address = scheduler_address(executor)
    try:
        client = Client(address, timeout="10s")
    except OSError as err:
        raise ValueError(f"executor: no Dask scheduler at {address}: {err}") from None
    print(f"srmt sweep: {len(specs)} runs, {len(specs) - len(todo)} finished, {len(todo)} to run on the Dask "
          f"cluster at {address} ({len(client.scheduler_info()['workers'])} workers)", file=sys.stderr)  # fmt: skip
    futures = {}
    for spec in todo:
        future = client.submit(run_task, dict(spec.__dict__), str(work), str(out), total_steps, threads, park_every,
                               key=f"srmt-sweep-{spec.name}", pure=False)  # fmt: skip
        futures[future] = spec
    failed = 0
    write_progress(out, specs, {s.name for s in todo})
    try:
        for future in as_completed(futures):
            spec = futures[future]
            try:
                summary = future.result()
            except Exception as err:  # the run's own error, raised again here by Dask
                failed += 1
                print(f"FAILED   {spec.name}: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
                continue
            if "skipped" in summary:
                print(f"skipped  {spec.name}: another sweep is training it", file=sys.stderr, flush=True)
            else:
                print(f"finished {spec.name}: {scores_in_words(summary)}, {summary['agent_steps']:,} agent-steps",
                      file=sys.stderr, flush=True)  # fmt: skip
            write_progress(out, specs, {s.name for f, s in futures.items() if not f.done()})
    except KeyboardInterrupt:
        client.cancel(list(futures))
        print("srmt sweep: interrupted; the runs keep their checkpoints; run the same command again to continue",
              file=sys.stderr)  # fmt: skip
        return -2
    finally:
        write_progress(out, specs)
        client.close()
    return failed
