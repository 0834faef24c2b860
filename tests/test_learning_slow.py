"""Learning on the real task (slow: minutes; run with `pytest -m slow`)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from srmt.config import preset
from srmt.training import make_run


@pytest.mark.slow
def test_srmt_learns_bottleneck_directional(tmp_path):
    cfg = replace(preset("bottleneck-directional"), seed=1, total_steps=5_000_000, eval_every=50)
    trainer = make_run(cfg, tmp_path / "run", progress=False)
    trainer.run()
    best_csr, best_isr = trainer.best
    assert best_csr >= 0.9, trainer.best
