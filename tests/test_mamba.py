"""MAMBA: straight-through sampling, KL balancing, agent masks, imagination, the replay, the world
model fitting a fixed batch, checkpoints and resume, the CLI, and (slow) learning the corridor."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import pytest
import torch
from conftest import srmt

from srmt.checkpoint import load_checkpoint
from srmt.config import preset
from srmt.mamba.agent import MambaAgent
from srmt.mamba.config import MambaConfig
from srmt.mamba.learner import MAMBA
from srmt.mamba.networks import SMALL_TEAM, AgentAttention, balanced_kl, sample_categoricals
from srmt.mamba.replay import SequenceReplay
from srmt.training import make_run, policy_from_checkpoint

TINY = MambaConfig(mamba_hidden=16, deterministic=16, categoricals=4, classes=3, attention_layers=1, attention_heads=2,
                   seq_length=5, batch_seqs=6, horizon=4, min_buffer=10, model_epochs=1, agent_epochs=1,
                   ppo_minibatch=50, capacity=2000)  # fmt: skip


def test_straight_through_samples_are_one_hot_with_gradients():
    logits = torch.randn(7, 4, 3, requires_grad=True)
    z = sample_categoricals(logits, torch.Generator().manual_seed(0))
    assert z.shape == (7, 12)
    per = z.detach().reshape(7, 4, 3)
    torch.testing.assert_close(per, per.round(), rtol=0, atol=1e-6)  # one-hot up to rounding of p - sg(p)
    assert bool((per.round().sum(-1) == 1).all())
    (z * torch.randn(7, 12)).sum().backward()
    assert logits.grad is not None and float(logits.grad.abs().sum()) > 0
    mode = sample_categoricals(logits.detach(), mode=True).reshape(7, 4, 3)
    assert bool((mode.argmax(-1) == logits.detach().argmax(-1)).all())


def test_evaluation_samples_the_posterior_from_each_episodes_own_noise():
    """The authors sample the posterior when acting; evaluation does so from the episode's stream, so
    the same seed gives the same state and another seed another one, while the action noise stays
    what every other policy gets."""
    from srmt.config import ModelConfig
    from srmt.eval.runner import policy_act_fn
    from srmt.eval.sampling import gumbel_noise
    from srmt.models.policy import NUM_ACTIONS

    torch.manual_seed(0)
    agent = MambaAgent(ModelConfig(), TINY)
    B, N, D, S = 6, 3, TINY.deterministic, TINY.stoch
    obs = torch.randint(0, 2, (B, N, 3, 5, 5)).float()
    state, reset, active = (
        agent.initial_state(B, N),
        torch.ones(B, N, dtype=torch.bool),
        torch.ones(B, N, dtype=torch.bool),
    )

    def posterior(seeds, greedy=False):
        return policy_act_fn(agent, greedy, torch.tensor(seeds))(obs, state, reset, active, 3)[1][..., D : D + S]

    first, again, other = posterior(range(B)), posterior(range(B)), posterior(range(100, 100 + B))
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    assert bool((first != other).any())  # sampled: the mode would not depend on the seed
    mode = posterior(range(B), greedy=True)
    assert bool((first != mode).any()) and torch.equal(mode, posterior(range(100, 100 + B), greedy=True))
    wide = gumbel_noise(torch.arange(B), 3, N, agent.noise_per_agent)
    torch.testing.assert_close(wide[..., :NUM_ACTIONS], gumbel_noise(torch.arange(B), 3, N, NUM_ACTIONS))


def test_kl_balancing_matches_a_hand_computation():
    post = torch.tensor([[[0.0, 1.0], [2.0, -1.0]]], requires_grad=True)  # 1 sample, 2 categoricals, 2 classes
    prior = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]], requires_grad=True)

    def kl(p, q):  # by hand, categorical by categorical
        out = []
        for k in range(2):
            pp, qq = torch.softmax(p[0, k], -1), torch.softmax(q[0, k], -1)
            out.append(sum(pp[c] * (torch.log(pp[c]) - torch.log(qq[c])) for c in range(2)))
        return (out[0] + out[1]) / 2  # averaged over the categoricals

    value = balanced_kl(post, prior, 0.8)
    torch.testing.assert_close(value, kl(post, prior).reshape(1))
    value.sum().backward()
    g_post, g_prior = post.grad.clone(), prior.grad.clone()
    post.grad, prior.grad = None, None
    kl(post, prior).backward()
    torch.testing.assert_close(g_prior, 0.8 * prior.grad)  # the prior learns with weight 0.8 ...
    torch.testing.assert_close(g_post, 0.2 * post.grad)  # ... the posterior with 0.2


def test_weights_start_as_the_authors_initialise_them():
    from srmt.config import ModelConfig

    agent = MambaAgent(ModelConfig(), MambaConfig())
    for name, w in [
        ("encoder", agent.model.encoder[2].weight.detach()),
        ("critic", agent.critic.out[0].weight.detach()),
    ]:
        bound = (6.0 / sum(w.shape)) ** 0.5  # Xavier-uniform; PyTorch's default would be 1/sqrt(fan_in)
        assert float(w.abs().max()) <= bound and float(w.std()) == pytest.approx(bound / 3**0.5, rel=0.05), name
    for w in (agent.actor.net[0].weight, agent.actor.net[2].weight, agent.actor.net[4].weight):  # orthogonal
        small = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
        torch.testing.assert_close(small, torch.eye(small.shape[0]), atol=1e-4, rtol=0)
    default = MambaAgent(ModelConfig(), MambaConfig(weight_init="pytorch")).model.encoder[2].weight.detach()
    assert float(default.abs().max()) <= 1 / default.shape[1] ** 0.5  # PyTorch's bound, below Xavier's here
    with pytest.raises(ValueError, match="weight_init"):
        MambaConfig(weight_init="he").validate()


def test_agent_attention_is_pytorchs_transformer_encoder():
    """The written-out layers start with nn.TransformerEncoder's weights (same names, same random draws)
    and compute what it computes, forward and backward; dropout acts in train mode only."""
    from torch import nn

    torch.manual_seed(3)
    ours = AgentAttention(16, 4, 2, dropout=0.1)
    torch.manual_seed(3)
    layer = nn.TransformerEncoderLayer(16, 4, dim_feedforward=16, dropout=0.1, batch_first=True)
    ref = nn.TransformerEncoder(layer, 2, enable_nested_tensor=False)
    theirs = {f"layers.{k}": v for k, v in ref.state_dict().items()}
    assert ours.state_dict().keys() == theirs.keys()
    assert all(torch.equal(v, theirs[k]) for k, v in ours.state_dict().items())
    for module in (ours, ref):
        module.eval()
    for N in (3, SMALL_TEAM + 4):  # both attention kernels
        x = torch.randn(5, N, 16, requires_grad=True)
        alive = torch.rand(5, N, generator=torch.Generator().manual_seed(N)) < 0.6
        alive[0], alive[1, 1:] = False, False  # nobody left (attends to all), and one agent alone
        hidden = ~alive & alive.any(1, keepdim=True)
        y = ours(x, alive)
        y_ref = ref(x + ours.position[:N], src_key_padding_mask=hidden)
        torch.testing.assert_close(y, y_ref)
        (g,) = torch.autograd.grad(y.square().sum(), x)
        (g_ref,) = torch.autograd.grad(y_ref.square().sum(), x)
        torch.testing.assert_close(g, g_ref)
        assert torch.equal(ours(x, alive), y)
        ours.train()
        assert not torch.allclose(ours(x, alive), y)
        ours.eval()


def test_agents_off_the_board_are_not_attended_to():
    torch.manual_seed(0)
    att = AgentAttention(8, 2, 2, dropout=0.0).eval()
    x = torch.randn(3, 4, 8)
    alive = torch.tensor([[True, True, False, True]] * 3)
    y = att(x, alive)
    x2 = x.clone()
    x2[:, 2] += 5.0
    torch.testing.assert_close(att(x2, alive)[:, [0, 1, 3]], y[:, [0, 1, 3]])


def test_replay_sequences_never_cross_the_write_head():
    replay = SequenceReplay(capacity_steps=20, envs=2, agents=1, obs_dim=3)  # 10 rows
    for t in range(14):  # rows 0..3 overwritten by steps 10..13
        flags = torch.zeros(2, 1, dtype=torch.bool)
        replay.add(torch.full((2, 1, 3), t), torch.zeros(2, 1), torch.full((2, 1), float(t)), flags, ~flags,
                   torch.tensor([t % 5 == 0, False]))  # fmt: skip
    seq = replay.sample(200, 4, torch.Generator().manual_seed(1))
    steps = seq["reward"][:, :, 0]  # (4, 200): the step number of each row
    assert bool((steps[1:] - steps[:-1] == 1).all())  # consecutive, oldest first, across the ring's end
    assert int(steps.min()) >= 4 and int(steps.max()) <= 13
    assert bool(seq["first"][0].all())


def _bottleneck_trainer(tmp_path, **mamba):
    cfg = replace(preset("mamba-small-sparse"), num_envs=4, rollout=8, eval_every=0, mamba=replace(TINY, **mamba))
    return make_run(cfg, tmp_path / "run", progress=False)


def test_imagined_rollouts_keep_shapes_and_agent_masks(tmp_path):
    trainer = _bottleneck_trainer(tmp_path)
    trainer.learner.worker.collect(12)
    seq = trainer.learner.replay.sample(6, 5, trainer.learner.sampler)
    seq["alive"][:, :3, 1] = False  # the second agent has left in half the sequences
    seq["alive"][0, 5] = False  # and nobody is on the board at one start: no world for it
    im = trainer.learner.imagine(seq)
    M = 5 * 6 - 1
    F = TINY.feature
    assert im["feature"].shape == (TINY.horizon + 1, M, 2, F) and im["action"].shape == (TINY.horizon, M, 2)
    assert im["reward"].shape == im["discount"].shape == (TINY.horizon, M)
    assert im["alive"].shape == (M, 2) and int((~im["alive"][:, 1]).sum()) == 5 * 3
    assert bool((im["discount"] >= 0).all()) and bool((im["discount"] <= 1).all())
    losses = trainer.learner._agent_step()
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())


def test_imagined_reward_and_discount_follow_each_transition(tmp_path):
    # predicted from [z before the step, h after it], as the world model is trained (model_loss)
    trainer = _bottleneck_trainer(tmp_path)
    trainer.learner.worker.collect(12)
    im = trainer.learner.imagine(trainer.learner.replay.sample(6, 5, trainer.learner.sampler))
    f, S, model = im["feature"], TINY.stoch, trainer.policy.model
    after = torch.cat([f[:-1, ..., :S], f[1:, ..., S:]], -1)  # (H, M, N, F)
    weight = im["alive"].float() / im["alive"].sum(1, keepdim=True)
    with torch.no_grad():
        reward = (model.reward_head(after).squeeze(-1) * weight).sum(-1)
        discount = (torch.sigmoid(model.discount_head(after).squeeze(-1)) * weight).sum(-1)
    torch.testing.assert_close(im["reward"], reward)
    torch.testing.assert_close(im["discount"], discount)
    assert not torch.allclose(f[1:, ..., :S], f[:-1, ..., :S])  # z is redrawn each step: the pairing matters


def test_returns_bootstrap_from_the_critic_as_the_last_update_left_it(tmp_path, monkeypatch):
    import copy

    from srmt.mamba import learner as mamba_learner

    trainer = _bottleneck_trainer(tmp_path)
    trainer.learner.worker.collect(12)
    trainer.learner._agent_step()  # a first update, so that the critic is no longer its initialisation
    seen: dict = {}
    imagine, returns = trainer.learner.imagine, mamba_learner.lambda_returns
    trainer.learner.imagine = lambda seq: seen.setdefault("im", imagine(seq))
    monkeypatch.setattr(mamba_learner, "lambda_returns",
                        lambda r, d, value, g, lam: returns(r, d, seen.setdefault("value", value), g, lam))  # fmt: skip
    critic = copy.deepcopy(trainer.policy.critic)
    trainer.learner._agent_step()
    im = seen["im"]
    H1, M, N, _ = im["feature"].shape
    with torch.no_grad():
        expected = critic(im["feature"].flatten(0, 1), im["alive"].repeat(H1, 1)).reshape(H1, M, N)
    torch.testing.assert_close(seen["value"], expected)
    after = trainer.policy.critic.state_dict()
    assert any(not torch.equal(v, after[k]) for k, v in critic.state_dict().items())  # and the step trains it


def test_dropout_acts_in_world_model_updates_only(tmp_path):
    trainer = _bottleneck_trainer(tmp_path, mamba_dropout=0.5)
    trainer.learner.worker.collect(12)
    seq = trainer.learner.replay.sample(6, 5, torch.Generator().manual_seed(0))

    def imagined(seed: int) -> torch.Tensor:
        trainer.learner.sampler.manual_seed(
            seed
        )  # the draws of z and actions; dropout would draw from torch's global RNG
        return trainer.learner.imagine(seq)["feature"]

    trainer.policy.train()  # as an evaluation leaves it
    trainer.update_once()  # collects (and trains once enough episodes have finished)
    assert not trainer.policy.model.training
    torch.testing.assert_close(imagined(3), imagined(3), rtol=0, atol=0)
    trainer.policy.model.train()
    assert not torch.equal(imagined(3), imagined(3))  # the check above can fail
    modes, model_loss = [], trainer.learner.model_loss
    trainer.learner.model_loss = lambda seq: (modes.append(trainer.policy.model.training), model_loss(seq))[1]
    trainer.policy.model.eval()
    trainer.learner._model_step()
    assert modes == [True] and not trainer.policy.model.training  # dropout in the update, and only there


def test_world_model_fits_a_fixed_batch(tmp_path):
    torch.manual_seed(0)
    # 8 x 8 categoricals and width 32: TINY's 4 x 3 latent is too small to carry the observations
    trainer = _bottleneck_trainer(tmp_path, model_lr=3e-3, mamba_dropout=0.0, categoricals=8, classes=8,
                                  mamba_hidden=32, deterministic=32)  # fmt: skip
    trainer.learner.worker.collect(40)
    seq = trainer.learner.replay.sample(6, 5, torch.Generator().manual_seed(0))
    first, before = trainer.learner.model_loss(seq)
    for _ in range(150):
        loss, _ = trainer.learner.model_loss(seq)
        trainer.learner._step(trainer.learner.optimizer, trainer.policy.model.parameters(), loss, "loss")
    last, after = trainer.learner.model_loss(seq)
    assert float(last.detach()) < float(first.detach()) / 3, (before, after)
    # Reconstruction falls as the posterior takes information in (the KL rises from ~0 as it does);
    # the action behind a step cannot always be told from its outcome (a blocked move looks like a
    # stay), so the info loss keeps a floor; reward and discount are fitted far down.
    assert after["model_recon"] < before["model_recon"] / 4 and after["model_kl"] > before["model_kl"], (before, after)
    heads = lambda parts: parts["model_reward"] + parts["model_discount"]  # noqa: E731
    assert heads(after) < heads(before) / 10, (before, after)


def test_reconstruction_loss_sums_over_the_observation_features(tmp_path):
    # a decoder that predicts zeros: each feature of value x costs smooth-L1(x, 0), summed over the
    # features and averaged over agent-steps on the board (the authors' rec_loss)
    trainer = _bottleneck_trainer(tmp_path)
    trainer.learner.worker.collect(12)
    seq = trainer.learner.replay.sample(6, 5, torch.Generator().manual_seed(0))
    with torch.no_grad():
        trainer.policy.model.decoder_out.weight.zero_()
        trainer.policy.model.decoder_out.bias.zero_()
    _, parts = trainer.learner.model_loss(seq)
    x = seq["obs"].abs()
    per_step = torch.where(x < 1, 0.5 * x**2, x - 0.5).sum(-1)  # (L, B, N)
    alive = seq["alive"]
    expected = float(per_step[alive].mean())
    assert expected > 1.0  # several features are set in every observation: a mean over them would be < 1
    assert parts["model_recon"] == pytest.approx(expected, rel=1e-5)


def test_checkpoint_round_trip_and_resume(tmp_path):
    run = tmp_path / "run"
    cfg = replace(preset("mamba-smoke"), total_steps=16 * 6 * 8, checkpoint_every=4, threads=1,
                  mamba=replace(preset("mamba-smoke").mamba, min_buffer=100))  # fmt: skip
    first = make_run(cfg, run, progress=False)
    first.run()
    assert first.learner.rounds > 0
    data = load_checkpoint(run)
    policy, saved = policy_from_checkpoint(data)
    assert isinstance(policy, MambaAgent) and saved == cfg
    for k, v in first.policy.state_dict().items():
        torch.testing.assert_close(policy.state_dict()[k], v)
    resumed = make_run(replace(cfg, total_steps=16 * 6 * 12), run, resume=True, progress=False)
    assert (resumed.update, resumed.learner.episodes, resumed.learner.rounds) == (
        8,
        first.learner.episodes,
        first.learner.rounds,
    )
    assert resumed.learner.entropy == first.learner.entropy
    resumed.run()
    assert load_checkpoint(run)["update"] == 12
    rows = list(csv.DictReader((run / "log.csv").open()))  # MAMBA's own losses in the CSV, not PPO's
    assert all(rows[-1][f"losses/{k}"] for k in MAMBA.LOSS_KEYS) and "losses/policy" not in rows[0]


def test_train_and_eval_cli_take_mamba(tmp_path):
    # 10 updates of 96 environment steps, past min_buffer (200) from the third; the CLI's path, not learning
    proc = srmt("train", "--preset", "mamba-smoke", "--total-steps", "960", "--log-every", "10", "--out", "run",
                "--threads", "1", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    logged = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert logged[-1]["update"] == 10 and any(k.startswith("losses/") for k in logged[-1])
    proc = srmt("eval", "--checkpoint", "run", "--lengths", "3", "--out", "res.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    records = json.loads((tmp_path / "res.json").read_text())
    assert len(records) == 10 and {r["algorithm"] for r in records} == {"MAMBA"}
    bad = srmt("train", "--preset", "mamba-smoke", "--attention-heads", "3", "--out", "bad", cwd=tmp_path)
    assert bad.returncode != 0 and "attention_heads: 3 does not divide mamba_hidden 64" in bad.stderr


@pytest.mark.slow
def test_mamba_learns_the_corridor(tmp_path):
    run = tmp_path / "run"
    make_run(replace(preset("mamba-smoke"), total_steps=16 * 6 * 300, threads=1), run, progress=False).run()
    csr = [json.loads(line).get("charts/CSR", 0.0) for line in (run / "log.jsonl").read_text().splitlines()]
    assert csr[0] < 0.2 and max(csr) >= 0.9, csr
