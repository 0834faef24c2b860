"""``srmt quickstart``: train SRMT and RMT with the sparse reward, evaluate both on longer corridors,
and write the table, the generalisation plot, an animation per method and the checkpoints."""

from __future__ import annotations

import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

from .checkpoint import load_checkpoint
from .config import preset
from .eval.play import run_suite
from .eval.plots import generalisation
from .eval.results import markdown_report, write_results
from .eval.suites import suite_cases
from .tasks import QUICK_LENGTHS
from .training import make_run, policy_from_checkpoint
from .viz.render import render_episode, write_episode

ANIMATION_LENGTH = 50


def quickstart(
    out: str | Path = "quickstart",
    steps: int = 6_000_000,
    cores: tuple[str, ...] = ("srmt", "rmt"),
    lengths: tuple[int, ...] = QUICK_LENGTHS,
    seed: int = 1,
    reward: str = "sparse",
    eval_every: int = 100,
    progress: bool = True,
) -> str:
    """Runs the whole pipeline; returns the Markdown results table (also in ``out/results.md``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cases = suite_cases("custom", lengths)
    records = []
    for core in cores:
        cfg = preset(f"bottleneck-{reward}")
        cfg = replace(cfg, seed=seed, total_steps=steps, eval_every=eval_every, model=replace(cfg.model, core=core))
        run = out / "runs" / core
        if run.exists():  # the quickstart's own folder from an earlier call: start over
            print(f"quickstart: replacing the earlier run in {run}", file=sys.stderr)
            shutil.rmtree(run)
        start = time.perf_counter()
        print(f"quickstart: training {core.upper()} ({reward} reward, {steps:,} agent-steps) -> {run}", file=sys.stderr)
        make_run(cfg, run, progress=progress).run()
        # The policy kept is the one that did best on the training maps (sampled), else the last one.
        best = run / "best.pt"
        data = load_checkpoint(best if best.exists() else run)
        policy, _ = policy_from_checkpoint(data)
        trained = time.perf_counter() - start
        played, results = run_suite(cases, suite="custom", policy=policy, cfg=cfg, checkpoint=data["path"])
        records += played
        ep = render_episode(policy=policy, length=ANIMATION_LENGTH, seed=0)
        write_episode(ep, out / f"episode_{core}.svg", title=f"{core.upper()} on a corridor of {ANIMATION_LENGTH}")
        csr = sum(r["CSR"] for r in results) / len(results)
        print(f"quickstart: {core.upper()} trained in {trained:.0f} s, test CSR {csr:.3f}", file=sys.stderr)
    write_results(records, out / "results.json")
    compare = (cores[0].upper(), cores[1].upper()) if len(cores) == 2 else None
    table = markdown_report(records, compare)
    (out / "results.md").write_text(table)
    generalisation(records, out)
    return table
