"""QPLEX: the mixer's IGM property, replay of whole episodes, the collector's terminal/truncation
bookkeeping, target-network timing, a learning check, checkpoints and resume, the CLI."""

from __future__ import annotations

import csv
import itertools
import json
from dataclasses import replace

import pytest
import torch
from conftest import srmt

from srmt.checkpoint import load_checkpoint
from srmt.config import preset
from srmt.eval.runner import evaluate_policy
from srmt.qplex.agent import QAgent
from srmt.qplex.learner import QPLEX
from srmt.qplex.mixer import DuplexMixer
from srmt.qplex.replay import EpisodeReplay
from srmt.tasks import corridor_train_env
from srmt.training import make_run, policy_from_checkpoint


@pytest.mark.parametrize("agents, layers", [(2, 1), (3, 3)])
def test_greedy_joint_action_maximises_q_tot_exhaustively(agents, layers):
    torch.manual_seed(agents)
    mixer = DuplexMixer(state_dim=7, agents=agents, embed=16, num_kernel=3, adv_layers=layers)
    for _ in range(20):
        q = torch.randn(agents, 5) * 3  # per-agent utilities of one state
        state = torch.randn(1, 7)
        joint = torch.tensor(list(itertools.product(range(5), repeat=agents)))  # (5^N, N)
        M = len(joint)
        taken = q[torch.arange(agents), joint]  # (M, N)
        q_tot = mixer(taken, q.max(-1).values.expand(M, -1), state.expand(M, -1), joint,
                      torch.ones(M, agents, dtype=torch.bool))  # fmt: skip
        assert joint[q_tot.argmax()].tolist() == q.argmax(-1).tolist()
        # and strictly: every other joint action scores less
        greedy = (joint == q.argmax(-1)).all(1)
        assert bool((q_tot[~greedy] < q_tot[greedy]).all())


def test_agents_off_the_board_do_not_count():
    torch.manual_seed(0)
    mixer = DuplexMixer(state_dim=4, agents=2, embed=8)
    state, q = torch.randn(1, 4), torch.randn(1, 2)
    actions = torch.tensor([[1, 3]])
    alive = torch.tensor([[True, False]])
    a = mixer(q, q + 1.0, state, actions, alive)
    b = mixer(torch.stack([q[:, 0], q[:, 1] + 100.0], -1), q + 1.0, state, actions, alive)
    torch.testing.assert_close(a, b)  # the second agent's utility has no effect once it left


def _episode(length: int, mark: float, terminal: bool, agents: int = 2) -> dict:
    T1 = length + 1
    return {
        "obs": torch.full((T1, agents, 3, 5, 5), int(mark) % 2, dtype=torch.int8),
        "pos": torch.arange(T1, dtype=torch.int16)[:, None, None].expand(T1, agents, 2).clone(),
        "alive": torch.ones(T1, agents, dtype=torch.bool),
        "actions": torch.full((length, agents), 1, dtype=torch.int8),
        "reward": mark + torch.arange(length) / 1000.0,  # which episode, which step
        "terminal": torch.tensor(terminal),
        "goal": torch.zeros(agents, 2, dtype=torch.int16),
        "obstacles": torch.zeros(12, dtype=torch.bool),
    }


def test_replay_samples_whole_episodes_time_major_and_rings():
    replay = EpisodeReplay(capacity=4, max_steps=10, agents=2, obs_shape=(3, 5, 5), cells=12)
    lengths = {1: 3, 2: 10, 3: 6, 4: 2, 5: 7}
    for mark, L in lengths.items():
        replay.add(_episode(L, float(mark), terminal=mark % 2 == 1))
    assert replay.size == 4 and replay.added == 5  # episode 1 was overwritten by episode 5
    batch = replay.sample(4, torch.Generator().manual_seed(0))
    T = batch["reward"].shape[0]
    assert T == 10 and batch["obs"].shape[:3] == (11, 4, 2) and batch["actions"].shape == (10, 4, 2)
    seen = set()
    for b in range(4):
        mark = int(batch["reward"][0, b])
        L = lengths[mark]
        seen.add(mark)
        steps = batch["reward"][:L, b] - mark
        torch.testing.assert_close(steps, torch.arange(L) / 1000.0)  # the steps of one episode, in order
        assert batch["mask"][:, b].tolist() == [t < L for t in range(T)]
        assert batch["terminal"][:, b].tolist() == [t == L - 1 and mark % 2 == 1 for t in range(T)]
        assert batch["pos"][: L + 1, b, 0, 0].tolist() == list(range(L + 1))
    assert seen == {2, 3, 4, 5}
    with pytest.raises(ValueError, match="5 episodes asked for, 4 stored"):
        replay.sample(5, torch.Generator())


def test_collector_keeps_truncations_apart_from_arrivals():
    cfg = preset("qplex-smoke")
    env = corridor_train_env(16, episode_steps=6)
    from srmt.qplex.replay import EpisodeCollector

    replay = EpisodeReplay(200, 6, 1, (3, 5, 5), 5)
    collector = EpisodeCollector(env, QAgent(cfg.model, 8), replay, cfg.qplex, seed=3)  # epsilon 1: random moves
    assert collector.collect(60) == replay.size == 160
    n = replay.size
    arrived = replay.reward[:n].sum(1) > 0
    assert bool(arrived.any()) and not bool(arrived.all())
    assert replay.terminal[:n].tolist() == arrived.tolist()
    L = replay.length[:n]
    assert bool((L[~arrived] == 6).all())  # cut by the limit ...
    last_alive = replay.alive[torch.arange(n), L, 0]
    assert last_alive.tolist() == (~arrived).tolist()  # ... and still on the board: it bootstraps
    goal_col = replay.goal[:n, 0, 1].long()
    assert bool((replay.pos[torch.arange(n), L, 0, 1].long()[arrived] == goal_col[arrived]).all())
    acts = replay.actions[:n].flatten()
    assert set(acts.tolist()) == {0, 1, 2, 3, 4}  # "stay" is explored like every move


def test_target_networks_copy_every_interval_of_episodes(tmp_path):
    cfg = replace(preset("qplex-smoke"), total_steps=16 * 6 * 40, qplex=replace(preset("qplex-smoke").qplex,
                  target_update_episodes=50))  # fmt: skip
    trainer = make_run(cfg, tmp_path / "run", progress=False)
    copies = []
    original = trainer.learner.update_targets

    def record():
        copies.append(trainer.learner.episodes)
        original()

    trainer.learner.update_targets = record
    for _ in range(40):
        before = trainer.learner.last_target_update
        trainer.update_once()
        if trainer.learner.gradient_steps and trainer.learner.episodes - before >= 50:
            assert copies and copies[-1] == trainer.learner.episodes  # copied in the update that crossed the interval
    assert len(copies) >= 5 and all(b - a >= 50 for a, b in itertools.pairwise(copies))

    def same() -> bool:
        pairs = ((trainer.policy, trainer.learner.target_policy), (trainer.learner.mixer, trainer.learner.target_mixer))
        return all(torch.equal(v, b.state_dict()[k]) for a, b in pairs for k, v in a.state_dict().items())

    trainer.learner.update_targets()
    assert same()
    batch = trainer.learner.replay.sample(8, trainer.learner.sampler)
    assert trainer.learner.td_loss(batch)[1]["target_dueling"] == 0.0  # same networks: the argmaxes agree
    trainer.learner._gradient_step()
    assert not same()  # learning moves the online networks only
    with torch.no_grad():
        for p in trainer.policy.q.parameters():
            p.add_(torch.randn_like(p))  # online argmaxes now differ from the target's
    assert trainer.learner.td_loss(batch)[1]["target_dueling"] < 0.0  # sum_i lambda_i A_i, never positive


def corridor_success(policy) -> float:
    env = corridor_train_env(128, episode_steps=6)
    env.auto_reset = False
    return float(evaluate_policy(policy, env, greedy=True, seed=0)["CSR"].mean())


def test_qplex_learns_the_corridor(tmp_path):
    trainer = make_run(replace(preset("qplex-smoke"), threads=1), tmp_path / "run", progress=False)
    assert corridor_success(trainer.policy) < 0.2
    trainer.run()
    assert trainer.learner.gradient_steps > 100
    assert corridor_success(trainer.policy) >= 0.9


def test_checkpoint_round_trip_and_resume(tmp_path):
    run = tmp_path / "run"
    cfg = replace(preset("qplex-smoke"), total_steps=16 * 6 * 20, checkpoint_every=10, threads=1)
    first = make_run(cfg, run, progress=False)
    first.run()
    data = load_checkpoint(run)
    policy, saved = policy_from_checkpoint(data)
    assert isinstance(policy, QAgent) and saved == cfg
    for k, v in first.policy.state_dict().items():
        torch.testing.assert_close(policy.state_dict()[k], v)
    resumed = make_run(replace(cfg, total_steps=16 * 6 * 30), run, resume=True, progress=False)
    old, new = first.learner, resumed.learner
    assert (resumed.update, new.episodes, new.gradient_steps) == (20, old.episodes, old.gradient_steps)
    for mine, theirs in ((new.mixer, old.mixer), (new.target_mixer, old.target_mixer)):
        for k, v in theirs.state_dict().items():
            torch.testing.assert_close(mine.state_dict()[k], v)
    assert new.replay.size == 0  # the buffer is not checkpointed: it refills
    resumed.run()
    assert load_checkpoint(run)["update"] == 30 and new.gradient_steps > old.gradient_steps
    rows = list(csv.DictReader((run / "log.csv").open()))  # QPLEX's own losses in the CSV, not PPO's
    assert all(rows[-1][f"losses/{k}"] for k in QPLEX.LOSS_KEYS) and "losses/policy" not in rows[0]


def test_train_and_eval_cli_take_qplex(tmp_path):
    proc = srmt(
        "train", "--preset", "qplex-smoke", "--total-steps", "1920", "--out", "run", "--threads", "1", cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    assert "qplex" in proc.stderr
    proc = srmt("eval", "--checkpoint", "run", "--lengths", "3,5", "--out", "res.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    records = json.loads((tmp_path / "res.json").read_text())
    assert len(records) == 20 and {r["algorithm"] for r in records} == {"QPLEX"}
    bad = srmt("train", "--preset", "qplex-smoke", "--num-kernel", "0", "--out", "bad", cwd=tmp_path)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines()[-1].endswith("num_kernel: must be at least 1, got 0")
