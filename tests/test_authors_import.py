"""``srmt import-authors``: the authors' weights in our network (the authors variant) give the action logits
their own inference computed. The recordings (tests/data/authors/*.npz, from
benchmarks/authors/record_logits.py run in their stack on checkpoints of their trainer after 262,144
agent-steps) hold their preprocessed observations, the agents' activity, their logits and their weights."""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_refused, srmt

from srmt.authors_import import authors_model_config, import_authors
from srmt.checkpoint import load_checkpoint
from srmt.training import policy_from_checkpoint

DATA = Path(__file__).parent / "data" / "authors"
CORES = ("srmt", "rmt", "empty")


def their_run(tmp_path: Path, core: str, recording: str = "262k", train_step: int = 16,
              env_steps: int = 262144) -> tuple[Path, np.lib.npyio.NpzFile]:  # fmt: skip
    """Their run folder as their trainer leaves it: config.json and checkpoint_p0/*.pth (a torch pickle
    holding numpy scalars, as sample-factory writes it), from the recording ``<core>-<recording>.npz``."""
    record = np.load(DATA / f"{core}-{recording}.npz")
    run = tmp_path / f"authors-{core}"
    (run / "checkpoint_p0").mkdir(parents=True)
    (run / "config.json").write_text(str(record["config"]))
    weights = OrderedDict((k.removeprefix("weights/"), torch.from_numpy(record[k])) for k in record.files
                          if k.startswith("weights/"))  # fmt: skip
    path = run / "checkpoint_p0" / f"checkpoint_{train_step:09d}_{env_steps}.pth"
    torch.save({"model": weights, "env_steps": env_steps, "train_step": train_step,
                "best_performance": np.float64(0.0)}, path)  # fmt: skip
    return path, record


def our_logits(policy, record, episode: int, steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    obs = torch.from_numpy(record[f"episode{episode}/obs"])  # (T, N, C, S, S)
    active = torch.from_numpy(record[f"episode{episode}/active"])  # (T, N)
    T, N = active.shape
    state = policy.initial_state(1, N)
    logits = []
    with torch.no_grad():
        for t in range(steps or T):
            y, state = policy.core(policy.encoder(obs[t][None]), state, torch.zeros(1, N, dtype=torch.bool),
                                   active[t][None])  # fmt: skip
            logits.append(policy.actor(y)[0])
    return torch.stack(logits).numpy(), active[: steps or T].numpy()


@pytest.mark.parametrize("core", CORES)
def test_their_weights_give_their_logits_step_by_step_with_memory_carried(tmp_path, core):
    checkpoint, record = their_run(tmp_path, core)
    out = import_authors(checkpoint, tmp_path / f"{core}.pt")
    policy, cfg = policy_from_checkpoint(load_checkpoint(out))
    assert cfg.model.core == core and cfg.reward == "sparse" and cfg.task == "bottleneck"
    assert (cfg.model.variant == "authors") == (core != "empty") and cfg.model.observation == "authors"
    episodes = sum(1 for k in record.files if k.endswith("/logits"))
    assert episodes == 3
    for e in range(episodes):
        ours, active = our_logits(policy, record, e)
        theirs = record[f"episode{e}/logits"]
        assert ours.shape == theirs.shape and ours.shape[0] == 48
        np.testing.assert_allclose(ours[active], theirs[active], atol=1e-5, rtol=0)


def replay_differences(record, episodes: list[tuple[int, int]], observation: str) -> int:
    """Steps at which our engine, replaying their recorded actions from the same instances (``episodes``:
    corridor length and test seed = their seed, per recorded episode), shows other observations than theirs."""
    from srmt.envs.grid import GridEnv
    from srmt.tasks import ENGINE_SETTINGS, Case, case_layout

    steps = 0
    for e, (length, seed) in enumerate(episodes):
        env = GridEnv([case_layout(Case(length, seed, 2 * length + 100))], auto_reset=False, observation=observation,
                      **ENGINE_SETTINGS)  # fmt: skip
        obs, _ = env.reset()
        theirs, actions = record[f"episode{e}/obs"], record[f"episode{e}/actions"]
        for t in range(len(actions)):
            steps += int(not np.array_equal(obs[0].numpy(), theirs[t]))
            obs, *_ = env.step(torch.from_numpy(actions[t])[None])
    return steps


@pytest.mark.parametrize("observation, differing", [("authors", 0), ("srmt", 13)])
def test_our_engine_replays_their_episodes_with_their_observations(observation, differing):
    """The ``authors`` observation equals theirs at every step; ``srmt``'s BFS paths break ties otherwise
    (record_logits.py's default maps, seeds 0, 1, 2)."""
    record = np.load(DATA / "srmt-262k.npz")
    assert replay_differences(record, [(3, 0), (5, 1), (20, 2)], observation) == differing


def test_a_trained_policy_of_theirs_is_ours_over_whole_episodes(tmp_path):
    """Their SRMT seed 1 at 11,272,192 agent-steps (it solves corridors up to L = 30), 8 whole episodes of
    L 5-30 recorded by their inference (record_logits.py --steps 300): the same logits at every step with
    the memory carried, and the same observations from our engine replaying their actions."""
    checkpoint, record = their_run(tmp_path, "srmt", "11m", train_step=688, env_steps=11272192)
    policy, _ = policy_from_checkpoint(load_checkpoint(import_authors(checkpoint, tmp_path / "srmt.pt")))
    episodes = [(int(m.removeprefix("bottlenecks9-v_corr-").removesuffix("_len")), int(s))
                for m, s in zip(record["maps"], record["seeds"])]  # fmt: skip
    assert len(episodes) == 8
    steps = 0
    for e in range(len(episodes)):
        ours, active = our_logits(policy, record, e)
        np.testing.assert_allclose(ours[active], record[f"episode{e}/logits"][active], atol=1e-5, rtol=0)
        steps += len(active)
    assert steps > 900  # whole episodes, not their first steps
    assert replay_differences(record, episodes, "authors") == 0


def test_our_paper_reference_mode_is_not_their_model(tmp_path):
    """The causal, detached, no-reset reference mode without the authors variant's GPT-2 block and first
    step: off by far more than rounding from the first step on (so the logits test can fail)."""
    checkpoint, record = their_run(tmp_path, "srmt")
    policy, _ = policy_from_checkpoint(load_checkpoint(import_authors(checkpoint, tmp_path / "srmt.pt")))
    paper = replace(policy.cfg, variant="paper")
    from srmt.models.policy import ActorCritic

    other = ActorCritic(paper)
    state = {k: v for k, v in policy.state_dict().items()}
    state["core.block.ln_memory.weight"], state["core.block.ln_memory.bias"] = torch.ones(16), torch.zeros(16)
    other.load_state_dict(state)
    ours, _ = our_logits(other.eval(), record, 0, steps=4)
    assert np.abs(ours - record["episode0/logits"][:4]).max() > 1e-2


def test_model_config_of_their_settings():
    settings = json.loads(str(np.load(DATA / "srmt-262k.npz")["config"]))
    model = authors_model_config(settings)
    assert (model.hidden, model.heads, model.history, model.encoder_filters, model.obs_radius) == (16, 4, 8, 8, 2)
    assert (model.attn_mask, model.memory_grad, model.reset_memory) == ("causal", "detach", False)
    assert model.relu_skip and model.variant == "authors"
    assert authors_model_config({**settings, "use_global_memory": False}).core == "rmt"
    with pytest.raises(ValueError, match="only their srmt, rmt and empty models are mapped"):
        authors_model_config({**settings, "attn_core": False, "use_rnn": True})


@pytest.mark.parametrize("core", CORES)
def test_the_authors_net_regime_trains_the_network_their_weights_fill(core):
    """Our trainer beside theirs (sweep regime authors-net): the model their checkpoints convert to, on the
    paper regime's settings (authors-net-ours: the ours regime's), and their cores only."""
    from srmt.sweep import RunSpec, regime_config

    settings = json.loads(str(np.load(DATA / f"{core}-262k.npz")["config"]))
    cfg = regime_config(RunSpec("authors-net", "sparse", core, 1))
    assert cfg.model == authors_model_config(settings)
    paper = regime_config(RunSpec("paper", "sparse", core, 1))
    assert replace(cfg, model=paper.model) == paper
    # authors-net-ours: the same network on the ours regime's settings
    mine = regime_config(RunSpec("authors-net-ours", "sparse", core, 1))
    assert mine.model == cfg.model
    ours = regime_config(RunSpec("ours", "sparse", core, 1))
    assert replace(mine, model=ours.model) == ours
    for regime in ("authors-net", "authors-net-ours"):
        with pytest.raises(ValueError, match="the authors' code has no gru"):
            regime_config(RunSpec(regime, "sparse", "gru", 1))


def test_the_cli_converts_and_refuses_what_is_not_theirs(tmp_path):
    checkpoint, _ = their_run(tmp_path, "rmt")
    done = srmt("import-authors", str(checkpoint), "--out", str(tmp_path / "rmt.pt"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert load_checkpoint(tmp_path / "rmt.pt")["agent_steps"] == 262144
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    assert_refused(["import-authors", str(junk), "--config", str(checkpoint.parent.parent / "config.json"), "--out",
                    str(tmp_path / "x.pt")], "checkpoint: cannot read", tmp_path)  # fmt: skip
    assert_refused(["import-authors", str(tmp_path / "missing.pth"), "--out", str(tmp_path / "x.pt")],
                   "checkpoint: ", tmp_path)  # fmt: skip
    ours = tmp_path / "ours"
    ours.mkdir()
    torch.save({"format": "srmt"}, ours / "x.pth")
    assert_refused(["import-authors", str(ours / "x.pth"), "--config", str(checkpoint.parent.parent / "config.json"),
                    "--out", str(tmp_path / "y.pt")], "has no 'model' weights", tmp_path)  # fmt: skip


def test_the_authors_variant_is_only_what_their_code_runs():
    from srmt.models.config import ModelConfig
    from srmt.models.policy import ActorCritic

    with pytest.raises(ValueError, match="variant: authors is the srmt and rmt cores with attn_mask causal"):
        ActorCritic(ModelConfig(core="srmt", variant="authors"))  # full mask, resets: not theirs
    with pytest.raises(ValueError, match="variant: authors is the srmt and rmt cores"):
        ActorCritic(ModelConfig(core="attention", variant="authors", attn_mask="causal", reset_memory=False))
    with pytest.raises(ValueError, match="variant: unknown value 'gpt'; valid: paper, authors"):
        ActorCritic(ModelConfig(core="rmt", variant="gpt"))


@pytest.mark.parametrize("core", ["srmt", "rmt"])
def test_sample_factory_init_starts_their_network_as_their_trainer_does(core):
    from srmt.models.config import authors_model
    from srmt.models.policy import ActorCritic

    torch.manual_seed(0)
    net = ActorCritic(authors_model(core, init="sample-factory"))
    block = [m for m in net.core.block.modules() if isinstance(m, torch.nn.Linear)]
    weights = torch.cat([m.weight.detach().flatten() for m in block])  # transformers' Conv1D layers in theirs
    assert len(block) == (8 if core == "srmt" else 5) and 0.018 < float(weights.std()) < 0.022
    assert all(float(m.bias.detach().abs().max()) == 0.0 for m in block)
    assert 0.8 < float(net.core.pos.detach().std()) < 1.2  # their nn.Embedding positions
    for layer in (net.actor, net.critic, net.core.memory_head, net.encoder.stem):  # orthogonal, gain 1
        w = layer.weight.detach().flatten(1)
        assert torch.allclose(w @ w.T, torch.eye(w.shape[0]), atol=1e-5), layer
    ours = ActorCritic(authors_model(core))  # the ppo init: a near-uniform policy at the start
    assert torch.allclose(ours.actor.weight @ ours.actor.weight.T, 1e-4 * torch.eye(5), atol=1e-8)
    with pytest.raises(ValueError, match="init: unknown value 'xavier'; valid: ppo, sample-factory"):
        ActorCritic(authors_model(core, init="xavier"))


def test_train_all_started_once_per_core_trains_every_run_once(tmp_path):
    """benchmarks/authors/train_all.sh beside itself (one per core): each run is trained and finished by one
    instance only. train.sh and finish.sh are stand-ins that log the run and write its test records."""
    import subprocess

    here = tmp_path / "benchmarks" / "authors"
    here.mkdir(parents=True)
    (here / "train_all.sh").write_text((Path(__file__).parents[1] / "benchmarks/authors/train_all.sh").read_text())
    log = tmp_path / "trained.log"
    (here / "train.sh").write_text(f'sleep 0.3; echo "$1 $2" >> {log}\n')
    records = tmp_path / "docs" / "results" / "authors"
    records.mkdir(parents=True)
    (here / "finish.sh").write_text(f'touch {records}/"$1"-test.json.gz\n')
    (records / "authors-sparse-srmt-s1-test.json.gz").touch()  # finished before: skipped by both
    dirs = [subprocess.Popen(["bash", str(here / "train_all.sh"), str(tmp_path / "dir")], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True) for _ in range(2)]  # fmt: skip
    outputs = [p.communicate(timeout=60)[0] for p in dirs]
    assert [p.returncode for p in dirs] == [0, 0], outputs
    trained = sorted(" ".join(line.split()[:2]) for line in log.read_text().splitlines())
    assert trained == sorted(["rmt 1", "empty 1", "srmt 2", "rmt 2", "srmt 3", "rmt 3"])  # each once
    assert sum("trained by another instance" in out for out in outputs) >= 1
    assert all(out.startswith("authors-sparse-srmt-s1: done") for out in outputs)
