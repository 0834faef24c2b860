"""Imitation of PIBT: the aggregate's storage, a DAgger round's data, learning, and exact resume."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from conftest import srmt

from srmt.checkpoint import load_checkpoint
from srmt.config import TrainConfig, preset
from srmt.eval.runner import evaluate
from srmt.imitation.buffer import LabelledRounds, pack_ternary, unpack_ternary
from srmt.imitation.config import ImitationConfig
from srmt.runlog import read_log
from srmt.scripted import PIBT, PIBT_VARIANTS
from srmt.tasks import train_map_cases
from srmt.training import make_run, policy_from_checkpoint


def bottleneck(rounds: int, **imitation) -> TrainConfig:
    return replace(
        preset("bottleneck-sparse"), algo="imitation", num_envs=64, rollout=32, total_steps=64 * 2 * 32 * rounds,
        lr=3e-3, epochs=2, minibatches=4, eval_every=0, threads=1, log_every=1, checkpoint_every=2,
        imitation=ImitationConfig(buffer_rounds=8, window=8, **imitation),
    )  # fmt: skip


def test_ternary_packing_round_trips():
    g = torch.Generator().manual_seed(0)
    x = torch.randint(-1, 2, (3, 5, 2, 363), generator=g).float()  # 363 features: not a multiple of 8
    packed = pack_ternary(x)
    assert packed.dtype == torch.uint8 and packed.shape == (3, 5, 2, 2 * 46)
    assert torch.equal(unpack_ternary(packed, 363), x)
    with pytest.raises(ValueError, match="other than -1, 0 and 1"):
        pack_ternary(torch.full((2, 9), 0.5))


def test_the_aggregate_keeps_the_newest_rounds_and_samples_whole_environments():
    buffer = LabelledRounds(2, (1, 2, 2))
    T, B, N = 3, 4, 2
    for r in range(3):  # the third round replaces the first
        label = torch.full((T, B, N), r, dtype=torch.long) + torch.arange(B)[None, :, None] * 10
        obs = (torch.arange(T * B * N * 4).reshape(T, B, N, 1, 2, 2) % 3 - 1).float()
        buffer.add(obs, label, torch.zeros(T, B, N, dtype=torch.bool), torch.ones(T, B, N, dtype=torch.bool))
    assert buffer.size == 2
    batch = buffer.sample(64, torch.Generator().manual_seed(0))
    assert batch["label"].shape == (T, 64, N) and batch["obs"].shape == (T, 64, N, 1, 2, 2)
    rounds = set((batch["label"] % 10).flatten().tolist())
    assert rounds == {1, 2}  # round 0 is gone
    assert bool((batch["label"] == batch["label"][:1]).all())  # each sample is one environment, all its steps
    envs = (batch["label"][0, :, 0] // 10).tolist()
    assert torch.equal(batch["obs"], obs[:, envs])  # its own observations, decoded


@pytest.mark.parametrize("expert", ["pibt", "pibt-ordered"])
def test_a_dagger_round_labels_the_learners_own_states_with_the_experts_actions(tmp_path, expert):
    cfg = bottleneck(1, bc_rounds=0, beta_decay=0.0, expert=expert)  # beta 0: the learner drives every environment
    run = make_run(cfg, tmp_path / "run", progress=False)
    learner = run.learner
    with torch.no_grad():  # a learner that always stays: its states never change
        learner.policy.actor.weight.zero_()
        learner.policy.actor.bias.copy_(torch.tensor([50.0, 0, 0, 0, 0]))
    learner.collect(0, beta=0.0)
    data = {k: v[0] for k, v in learner.buffer.data.items()}
    obs = unpack_ternary(data["obs"], learner.buffer.features)  # (T, B, N, F)
    assert torch.equal(obs, obs[:1].expand_as(obs))  # the learner's (static) states, not the expert's
    # and every label is what PIBT plans for that state: the first step's, replayed on a fresh engine
    env = learner.env
    seed = cfg.seed * 7919
    env.reset(seed=seed)
    expected = PIBT(env, torch.arange(env.B) + seed, **PIBT_VARIANTS[expert]).actions()
    assert torch.equal(data["label"][0].long(), expected)
    assert bool((data["label"] != 0).any())  # the expert wants to move: labels are not the learner's stays
    learner.collect(1, beta=1.0)  # the expert drives: its states change
    moved = unpack_ternary(learner.buffer.data["obs"][1], learner.buffer.features)
    assert not torch.equal(moved, moved[:1].expand_as(moved))


def test_imitation_learns_the_bottleneck_that_path_following_cannot(tmp_path):
    run = make_run(bottleneck(24, bc_rounds=2, beta_decay=0.5), tmp_path / "run", progress=False)
    run.run()
    rows = read_log(tmp_path / "run")
    assert rows[-1]["losses/cross_entropy"] < 0.7 * rows[0]["losses/cross_entropy"]
    cases = train_map_cases("bottleneck", 2, 512)
    mean = lambda results: sum(r["CSR"] for r in results) / len(results)  # noqa: E731
    assert mean(evaluate(cases, scripted="path_following")) == 0.0  # the corridor deadlocks it
    assert mean(evaluate(cases, run.policy, greedy=False)) >= 0.8


def test_resume_mid_dagger_continues_identically(tmp_path):
    cfg = bottleneck(4, bc_rounds=1, beta_decay=0.5)
    straight = make_run(cfg, tmp_path / "a", progress=False)
    straight.run()
    make_run(replace(cfg, total_steps=cfg.total_steps // 2), tmp_path / "b", progress=False).run()
    data = load_checkpoint(tmp_path / "b")
    assert data["update"] == 2 and data["imitation_buffer"]["size"] == 2
    resumed = make_run(cfg, tmp_path / "b", resume=True, progress=False)
    resumed.run()
    for k, v in straight.policy.state_dict().items():
        assert torch.equal(resumed.policy.state_dict()[k], v), k
    assert read_log(tmp_path / "a")[-1]["losses/cross_entropy"] == read_log(tmp_path / "b")[-1]["losses/cross_entropy"]
    policy, saved = policy_from_checkpoint(load_checkpoint(tmp_path / "a"))
    assert saved.algo == "imitation" and type(policy).__name__ == "ActorCritic"


def test_train_cli_takes_imitation(tmp_path):
    out = tmp_path / "run"
    flags = ["--preset", "bottleneck-sparse", "--algo", "imitation", "--num-envs", "16", "--rollout", "16"]
    done = srmt("train", *flags, "--total-steps", "8192", "--eval-every", "0", "--threads", "1", "--out", str(out),
                cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "imitation, core srmt" in done.stderr
    assert load_checkpoint(out)["update"] == 16
    bad = srmt("train", *flags, "--beta-decay", "2", "--out", str(tmp_path / "bad"), cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr == "srmt: error: beta_decay: must be between 0 and 1, got 2.0\n"
    assert not (tmp_path / "bad").exists()


def test_ppo_fine_tunes_from_an_imitation_checkpoint(tmp_path):
    make_run(bottleneck(2), tmp_path / "im", progress=False).run()
    start = load_checkpoint(tmp_path / "im")
    cfg = replace(preset("bottleneck-sparse"), num_envs=16, minibatches=2, total_steps=16 * 2 * 8 * 2, eval_every=0,
                  threads=1, init_from=str(tmp_path / "im"))  # fmt: skip
    run = make_run(cfg, tmp_path / "ft", progress=False)
    for k, v in start["model"].items():  # the starting weights are the imitation policy's
        assert torch.equal(run.policy.state_dict()[k], v), k
    run.run()
    _, saved = policy_from_checkpoint(load_checkpoint(tmp_path / "ft"))
    assert saved.algo == "ppo" and saved.init_algo == "imitation"
    from srmt.training import algo_label

    assert algo_label(saved) == "imitation+ppo"
    other = replace(cfg, model=replace(cfg.model, hidden=32))
    with pytest.raises(ValueError, match=r"^init_from: .* holds another model \(hidden differ\)$"):
        make_run(other, tmp_path / "bad", progress=False)


def test_critic_warmup_trains_the_value_head_alone_then_everything(tmp_path):
    make_run(bottleneck(2), tmp_path / "im", progress=False).run()
    start = load_checkpoint(tmp_path / "im")["model"]
    cfg = replace(preset("bottleneck-sparse"), num_envs=16, minibatches=2, total_steps=16 * 2 * 8 * 2, rollout=8,
                  eval_every=0, threads=1, checkpoint_every=1, keep_checkpoints=3, init_from=str(tmp_path / "im"),
                  critic_warmup=2, log_every=1)  # fmt: skip
    make_run(cfg, tmp_path / "ft", progress=False).run()
    warm = load_checkpoint(tmp_path / "ft")["model"]
    moved = {k for k, v in start.items() if not torch.equal(warm[k], v)}
    assert moved == {"critic.weight", "critic.bias"}  # after two warm-up updates: the value head only
    rows = read_log(tmp_path / "ft")
    assert [r["charts/lr"] for r in rows] == [cfg.lr, cfg.lr]  # and the KL rule left the rate alone
    longer = replace(cfg, total_steps=16 * 2 * 8 * 3)
    make_run(longer, tmp_path / "ft", resume=True, progress=False).run()
    after = load_checkpoint(tmp_path / "ft")["model"]
    assert not torch.equal(after["actor.weight"], warm["actor.weight"])  # the third update trains the policy
    with pytest.raises(ValueError, match="critic_warmup: must be 0 or more, got -1"):
        replace(cfg, critic_warmup=-1).validate()


def test_a_park_leaves_the_aggregate_behind_and_a_run_resumed_from_it_rebuilds_one(tmp_path):
    from srmt.sweep import RunSpec, park, regime_config

    run, parked = tmp_path / "run", tmp_path / "parked"
    make_run(bottleneck(2), run, progress=False).run()
    assert park(run, parked)
    full, travelling = load_checkpoint(run), load_checkpoint(parked)
    assert full["imitation_buffer"]["size"] == 2 and "imitation_buffer" not in travelling
    assert all(torch.equal(travelling["model"][k], v) for k, v in full["model"].items())
    assert "optimizer" in travelling and travelling["update"] == 2  # the rest of what resuming needs

    resumed = make_run(bottleneck(3), parked, resume=True, progress=False)
    assert resumed.learner.buffer.size == 0  # a new aggregate
    resumed.run()
    assert resumed.learner.buffer.size == 1 and load_checkpoint(parked)["update"] == 3
    cfg = regime_config(RunSpec("imitation", "follower", "rmt", 2))
    assert (cfg.algo, cfg.model.core, cfg.seed, cfg.task) == ("imitation", "rmt", 2, "lifelong-mazes")


def test_best_policy_is_kept_without_the_aggregate(tmp_path):
    cfg = replace(bottleneck(2), eval_every=1, eval_seeds=1)
    make_run(cfg, tmp_path / "run", progress=False).run()
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert "imitation_buffer" not in best and "local_keys" not in best and "model" in best
    assert "imitation_buffer" in load_checkpoint(tmp_path / "run")  # the run's own checkpoints keep it
