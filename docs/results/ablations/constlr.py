# Ablation: the paper regime with a constant learning rate (1.3e-4) instead of the KL-adaptive schedule.
import sys
from dataclasses import replace
from srmt.sweep import RunSpec, regime_config
from srmt.training import make_trainer
reward, core, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
cfg = replace(regime_config(RunSpec("paper", reward, core, seed), threads=1), lr_schedule="constant")
out = f"/work/main/runs/ablation/paper-constlr-{reward}-{core}-s{seed}"
from pathlib import Path
resume = (Path(out) / "checkpoints").exists()
make_trainer(cfg, out, resume=resume, progress=False, force=not resume).run()
