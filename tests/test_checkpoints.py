"""The trained checkpoints shipped in checkpoints/ load without pickled code and still solve the task."""

from __future__ import annotations

from pathlib import Path

import pytest

from srmt.checkpoint import load_checkpoint
from srmt.eval.runner import evaluate
from srmt.eval.suites import suite_cases
from srmt.ppo.trainer import policy_from_checkpoint

SHIPPED = sorted((Path(__file__).parent.parent / "checkpoints").glob("*.pt"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_checkpoint_solves_short_and_long_corridors(path):
    policy, cfg = policy_from_checkpoint(load_checkpoint(path))
    results = evaluate(suite_cases("custom", lengths=[5, 60]), policy, greedy=False)
    csr = sum(r["CSR"] for r in results) / len(results)
    assert csr >= 0.95, (cfg.model.core, cfg.reward, csr)


def test_checkpoints_are_shipped():
    assert len(SHIPPED) >= 4
