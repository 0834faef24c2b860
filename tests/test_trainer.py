"""PPO: GAE, the loss, the trainer (learning, seeding, checkpoints, resume) and `srmt train` errors."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from conftest import srmt

from srmt.checkpoint import CheckpointError, list_checkpoints, load_checkpoint
from srmt.config import TrainConfig, preset
from srmt.eval.runner import evaluate_policy
from srmt.loop import TrainingError
from srmt.ppo.gae import gae
from srmt.tasks import corridor_train_env
from srmt.training import make_run, policy_from_checkpoint


def gae_reference(rewards, values, ends, next_value, gamma, lam):
    """Plain loops over every (t, agent), straight from the definition."""
    T = len(rewards)
    flat = lambda x: x.reshape(T, -1).tolist()  # noqa: E731
    r, v, e, nv = flat(rewards), flat(values), flat(ends), next_value.reshape(-1).tolist()
    adv = [[0.0] * len(nv) for _ in range(T)]
    for k in range(len(nv)):
        running = 0.0
        for t in reversed(range(T)):
            following = nv[k] if t == T - 1 else v[t + 1][k]
            keep = 0.0 if e[t][k] else 1.0
            delta = r[t][k] + gamma * following * keep - v[t][k]
            running = delta + gamma * lam * keep * running
            adv[t][k] = running
    return torch.tensor(adv).reshape(rewards.shape)


def test_gae_matches_the_definition():
    g = torch.Generator().manual_seed(0)
    shape = (7, 3, 2)
    rewards, values = torch.randn(shape, generator=g), torch.randn(shape, generator=g)
    ends = torch.rand(shape, generator=g) < 0.3
    next_value = torch.randn(shape[1:], generator=g)
    adv, ret = gae(rewards, values, ends, next_value, 0.97, 0.9)
    torch.testing.assert_close(adv, gae_reference(rewards, values, ends, next_value, 0.97, 0.9))
    torch.testing.assert_close(ret, adv + values)


def smoke(tmp_path: Path, **overrides) -> TrainConfig:
    return replace(preset("smoke"), threads=1, **overrides)


def success(policy, greedy: bool) -> float:
    env = corridor_train_env(128, episode_steps=6)
    env.auto_reset = False
    return float(evaluate_policy(policy, env, greedy=greedy, seed=0)["CSR"].mean())


def test_smoke_preset_learns_the_corridor(tmp_path):
    trainer = make_run(smoke(tmp_path, total_steps=64 * 8 * 150), tmp_path / "run", progress=False)
    before = success(trainer.policy, greedy=False)
    trainer.run()
    after = success(trainer.policy, greedy=False)
    assert before < 0.2, before
    assert after >= 0.9, after


def losses_of(run: Path) -> list[float]:
    return [json.loads(line)["losses/value"] for line in (run / "log.jsonl").read_text().splitlines()]


def test_same_seed_same_losses(tmp_path):
    cfg = smoke(tmp_path, total_steps=64 * 8 * 12, log_every=3)
    for name in ("a", "b"):
        make_run(cfg, tmp_path / name, progress=False).run()
    assert losses_of(tmp_path / "a") == losses_of(tmp_path / "b")
    make_run(replace(cfg, seed=2), tmp_path / "c", progress=False).run()
    assert losses_of(tmp_path / "a") != losses_of(tmp_path / "c")


def test_checkpoints_atomic_kept_and_resumable(tmp_path):
    run = tmp_path / "run"
    cfg = smoke(tmp_path, total_steps=64 * 8 * 10, checkpoint_every=2, keep_checkpoints=2, log_every=5)
    make_run(cfg, run, progress=False).run()
    found = list_checkpoints(run / "checkpoints")
    assert [p.name for p in found] == ["ckpt_000000000008.pt", "ckpt_000000000010.pt"]
    assert not list((run / "checkpoints").glob("*.tmp"))
    data = load_checkpoint(run)  # the run folder resolves to its newest checkpoint
    assert data["update"] == 10 and data["agent_steps"] == 64 * 8 * 10
    policy, saved = policy_from_checkpoint(data)
    assert saved == cfg
    # Resume for 4 more updates: the counters carry on from the checkpoint.
    more = replace(cfg, total_steps=64 * 8 * 14)
    resumed = make_run(more, run, resume=True, progress=False)
    assert resumed.update == 10
    resumed.run()
    assert load_checkpoint(run)["update"] == 14
    torch.testing.assert_close(resumed.learner.optimizer.param_groups[0]["lr"], cfg.lr)


def test_a_fresh_run_never_overwrites_an_existing_one(tmp_path):
    run = tmp_path / "run"
    cfg = smoke(tmp_path, total_steps=64 * 8 * 2, checkpoint_every=2)
    make_run(cfg, run, progress=False).run()
    with pytest.raises(ValueError, match="already holds a run; continue it with --resume"):
        make_run(cfg, run, progress=False)


def test_resume_refuses_another_model(tmp_path):
    run = tmp_path / "run"
    cfg = smoke(tmp_path, total_steps=64 * 8 * 2, checkpoint_every=2)
    make_run(cfg, run, progress=False).run()
    other = replace(cfg, model=replace(cfg.model, core="rmt"))
    with pytest.raises(ValueError, match="resume: the run .* was made with model="):
        make_run(other, run, resume=True, progress=False)


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tmp_path):
    run = tmp_path / "run"
    trainer = make_run(smoke(tmp_path, total_steps=64 * 8 * 6, checkpoint_every=2), run, progress=False)
    original = trainer.learner._optimise
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            with torch.no_grad():
                trainer.policy.critic.weight.fill_(float("nan"))
        return original(*args, **kwargs)

    trainer.learner._optimise = poisoned
    with pytest.raises(TrainingError, match=r"non-finite at update 4; .*ckpt_000000000002\.pt"):
        trainer.run()
    assert load_checkpoint(run)["update"] == 2
    assert torch.isfinite(load_checkpoint(run)["model"]["critic.weight"]).all()


def test_corrupt_and_missing_checkpoints(tmp_path):
    bad = tmp_path / "ckpt_000000000001.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nothing.pt")
    torch.save({"hello": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not an srmt checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


@pytest.mark.parametrize(
    "args,message",
    [
        (["--preset", "nope"], "invalid choice: 'nope'"),
        (["--preset", "smoke", "--core", "lstm"], "core: unknown name 'lstm'; valid: srmt, rmt"),
        (["--preset", "smoke", "--reward", "shiny"], "reward: unknown value 'shiny'; valid:"),
        (["--preset", "smoke", "--no-such-field", "3"], "unrecognized arguments: --no-such-field"),
        (["--resume", "--out", "nowhere"], "resume: no checkpoint in nowhere"),
    ],
)
def test_train_cli_errors_are_one_line(tmp_path, args, message):
    proc = srmt("train", *args, cwd=tmp_path)
    assert proc.returncode != 0
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_train_cli_runs_and_help_documents_fields(tmp_path):
    proc = srmt("train", "--help", cwd=tmp_path)
    assert proc.returncode == 0
    for field in ("--entropy-coef", "--memory-grad", "--attn-mask", "--instances", "--total-steps"):
        assert field in proc.stdout
    assert "reference code" in proc.stdout  # field documentation shows up
    proc = srmt("train", "--preset", "smoke", "--total-steps", "2048", "--out", "run", "--threads", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "run" / "config.json").exists() and list((tmp_path / "run" / "tb").iterdir())
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["agent_steps"] == 2048


@pytest.mark.parametrize("schedule, steps", [("kl_adaptive", -1), ("kl_adaptive_minibatch", -2)])
def test_kl_rule_once_an_update_or_after_every_minibatch(tmp_path, schedule, steps):
    # A target KL nothing stays under: the rule divides the rate by 1.5 at every reading above it. Read
    # once after the update: one division. Read after each of 4 minibatches on its KL before its step
    # (sample-factory's): the first reads 0 (the rollout policy itself) and multiplies, the three after
    # it, which see the drift of the steps before, divide.
    cfg = smoke(tmp_path, epochs=1, minibatches=4, lr=1e-3, lr_schedule=schedule, target_kl=1e-12, lr_min=1e-9)
    trainer = make_run(cfg, tmp_path / "run", progress=False)
    trainer.update_once()
    assert trainer.learner.lr == pytest.approx(1e-3 * 1.5**steps)


def test_sample_factory_loss_bounds_the_ratio_and_weighs_the_value_error_fully():
    from srmt.ppo.loss import ppo_loss

    # three agent-steps: a ratio of 0.82 on a negative advantage (inside [0.8, 1.2], below sample-factory's
    # 1 / 1.2), a ratio of 100 on a negative advantage (sample-factory bounds it to 20), a masked one
    log_ratio = torch.tensor([0.82, 100.0, 3.0]).log().reshape(3, 1, 1)
    zero, two = torch.zeros(3, 1, 1), torch.full((3, 1, 1), 2.0)  # values 2 against returns 0: squared error 4
    args = dict(entropy=zero, value=two, old_log_prob=zero, old_value=two, advantages=torch.full((3, 1, 1), -1.0),
                returns=zero, mask=torch.tensor([1.0, 1.0, 0.0]).reshape(3, 1, 1), clip=0.2, value_clip=1.0,
                value_coef=0.5, entropy_coef=0.0, normalize_advantages=False)  # fmt: skip
    ours = ppo_loss(log_ratio, **args)
    theirs = ppo_loss(log_ratio, form="sample-factory", **args)
    assert float(ours.policy) == pytest.approx((0.82 + 100.0) / 2)
    assert float(theirs.policy) == pytest.approx((1 / 1.2 + 20.0) / 2)
    assert float(ours.value) == pytest.approx(0.5 * 4.0) and float(theirs.value) == pytest.approx(4.0)
    assert float(ours.clip_frac) == 0.5 and float(theirs.clip_frac) == 1.0  # 0.82 is clipped by theirs alone
    assert float(ours.approx_kl) == pytest.approx(float(theirs.approx_kl))  # the KL reads the true ratio


@pytest.mark.parametrize("loss", ["ppo", "sample-factory"])
def test_sample_factory_loss_scales_each_step_by_the_share_of_active_agent_steps(tmp_path, loss):
    # The smoke corridor's agent is reset as it reaches its goal, so every agent-step is active: the rollout
    # is handed on with its first 5 of 16 steps marked as a finished agent's (not acting), as on the Bottleneck.
    cfg = smoke(tmp_path, epochs=1, minibatches=2, lr=1e-3, lr_schedule="constant", loss=loss, rollout=16)
    trainer = make_run(cfg, tmp_path / "run", progress=False)
    learner = trainer.learner
    collect, step = learner.worker.collect, learner.optimizer.step

    def finished_at_first(*a, **k):
        r = collect(*a, **k)
        active = r.active.clone()
        active[:5] = False
        return r._replace(active=active)

    lrs = []
    learner.worker.collect = finished_at_first
    learner.optimizer.step = lambda *a, **k: lrs.append(learner.optimizer.param_groups[0]["lr"]) or step(*a, **k)
    trainer.update_once()
    assert len(lrs) == 2
    expected = 1e-3 * 11 / 16 if loss == "sample-factory" else 1e-3
    assert lrs == pytest.approx([expected, expected]) and learner.lr == 1e-3  # the schedule's rate is unscaled
    assert learner.optimizer.param_groups[0]["eps"] == (1e-6 if loss == "sample-factory" else 1e-5)


def test_sample_factory_loss_is_for_ppo_alone():
    with pytest.raises(ValueError, match="loss: sample-factory is a form of PPO's loss; algo qplex"):
        replace(preset("qplex-smoke"), loss="sample-factory").validate()
