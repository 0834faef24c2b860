"""Kickstarting: PPO with the expert's cross-entropy in its loss, the weight falling to 0."""

from __future__ import annotations

from dataclasses import replace

import pytest

from srmt.config import TrainConfig, preset
from srmt.runlog import read_log
from srmt.training import make_run

UPDATE = 16 * 2 * 8  # agent-steps per update: 16 Bottleneck environments x 2 agents x 8 steps


def ppo(updates: int, **changes) -> TrainConfig:
    return replace(preset("bottleneck-sparse"), num_envs=16, minibatches=2, rollout=8, total_steps=UPDATE * updates,
                   eval_every=0, threads=1, log_every=1, checkpoint_every=100, **changes)  # fmt: skip


def test_the_weight_falls_linearly_to_zero_and_the_expert_then_stops_labelling(tmp_path):
    run = make_run(ppo(3, kickstart=0.8, kickstart_steps=2 * UPDATE), tmp_path / "ks", progress=False)
    run.run()
    rows = read_log(tmp_path / "ks")
    assert [r.get("losses/kickstart_weight") for r in rows] == pytest.approx([0.8, 0.4, None])
    assert all(r["losses/expert_ce"] > 0 and 0 <= r["losses/expert_agreement"] <= 1 for r in rows[:2])
    assert "losses/expert_ce" not in rows[2] and run.learner.worker.expert is None


def test_the_expert_term_pulls_the_policy_to_the_expert(tmp_path):
    """The same run, the same rollouts' labels, with a strong and a negligible weight: only the strong one
    brings the cross-entropy to the expert's actions down from the untrained policy's ~log 5."""
    ce = {}
    for weight in (10.0, 1e-6):
        cfg = ppo(8, kickstart=weight, kickstart_steps=100 * UPDATE, lr=1e-2, lr_schedule="constant")
        make_run(cfg, tmp_path / str(weight), progress=False).run()
        ce[weight] = [r["losses/expert_ce"] for r in read_log(tmp_path / str(weight))]
    assert ce[10.0][0] == pytest.approx(ce[1e-6][0], abs=0.05)  # the same start
    assert ce[10.0][-1] < ce[10.0][0] - 0.4 and ce[10.0][-1] < ce[1e-6][-1] - 0.3


def test_bad_kickstart_settings_are_refused_in_one_line():
    with pytest.raises(ValueError, match="^kickstart: needs --kickstart-steps"):
        ppo(1, kickstart=1.0).validate()
    with pytest.raises(ValueError, match="^kickstart: must be 0 or more, got -1.0$"):
        ppo(1, kickstart=-1.0, kickstart_steps=10).validate()
    with pytest.raises(ValueError, match="^kickstart: adds the expert's cross-entropy to PPO's loss; algo qplex"):
        replace(ppo(1), algo="qplex", kickstart=1.0, kickstart_steps=10).validate()
    with pytest.raises(ValueError, match="^kickstart_steps: must be 0 or more"):
        ppo(1, kickstart_steps=-1).validate()
