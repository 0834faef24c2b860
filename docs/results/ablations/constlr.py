"""Ablation: one run of the sweep's paper regime with a constant learning rate (the paper's 1.3e-4)
instead of the KL-adaptive schedule. Usage: python constlr.py REWARD CORE SEED [RUN_FOLDER]; re-running
the same command resumes the run."""

import sys
from dataclasses import replace
from pathlib import Path

from srmt.sweep import RunSpec, regime_config
from srmt.training import make_run

reward, core, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
out = Path(sys.argv[4] if len(sys.argv) > 4 else f"runs/ablation/paper-constlr-{reward}-{core}-s{seed}")
cfg = replace(regime_config(RunSpec("paper", reward, core, seed), threads=1), lr_schedule="constant")
resume = (out / "checkpoints").exists()
make_run(cfg, out, resume=resume, progress=False, force=not resume).run()
