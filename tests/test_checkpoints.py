"""The trained checkpoints shipped in checkpoints/ load without pickled code and still solve the task."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from srmt.checkpoint import load_checkpoint
from srmt.eval.runner import evaluate
from srmt.eval.suites import suite_cases
from srmt.training import policy_from_checkpoint

SHIPPED = sorted((Path(__file__).parent.parent / "checkpoints").glob("*.pt"))
# Trained in the paper regime (the reference code's behaviours: causal mask, detached memory, no reset): it
# learns late and generalises poorly (RESULTS.md), so it is held to what it does on the shortest corridors only.
PAPER = [p for p in SHIPPED if p.stem.endswith("-paper")]
# Lifelong MAPF on the POGEMA benchmark's mazes or random maps (ours, and Follower's published FollowerLite mapped
# onto our network): another task, held to beating shortest-path following on the maps it trained for.
LIFELONG = [p for p in SHIPPED if "-lifelong-" in p.stem or p.stem.startswith("follower-lite")]
# Trained on crowded bottlenecks (2-8 agents): held to crowds, which 2-agent corridors do not test.
CROWD = [p for p in SHIPPED if "-crowd-" in p.stem]
OURS = [p for p in SHIPPED if p not in PAPER and p not in LIFELONG and p not in CROWD]


@pytest.mark.parametrize("path", OURS, ids=[p.stem for p in OURS])
def test_shipped_checkpoint_solves_short_and_long_corridors(path):
    policy, cfg = policy_from_checkpoint(load_checkpoint(path))
    results = evaluate(suite_cases("custom", lengths=[5, 60]), policy, greedy=False)
    csr = sum(r["CSR"] for r in results) / len(results)
    assert csr >= 0.95, (cfg.model.core, cfg.reward, csr)


@pytest.mark.parametrize("path", PAPER, ids=[p.stem for p in PAPER])
def test_paper_regime_checkpoint_keeps_the_reference_behaviours_and_short_corridors(path):
    policy, cfg = policy_from_checkpoint(load_checkpoint(path))
    m = cfg.model
    assert (cfg.instances, m.attn_mask, m.memory_grad, m.reset_memory) == ("fixed", "causal", "detach", False)
    results = evaluate(suite_cases("custom", lengths=[3]), policy, greedy=False)
    assert sum(r["CSR"] for r in results) / len(results) >= 0.5


@pytest.mark.parametrize("path", LIFELONG, ids=[p.stem for p in LIFELONG])
def test_lifelong_checkpoint_moves_more_goods_than_shortest_path_following(path):
    from srmt.tasks.case import Case

    policy, cfg = policy_from_checkpoint(load_checkpoint(path))
    assert cfg.task in ("lifelong-mazes", "lifelong-random") and cfg.agents == 64, (cfg.task, cfg.agents)
    maps = [Case(0, seed, 128, 32, cfg.task) for seed in range(2)]  # validation maps 0 and 1 of its kind
    ours = np.mean([r["avg_throughput"] for r in evaluate(maps, policy, greedy=False)])
    following = np.mean([r["avg_throughput"] for r in evaluate(maps, scripted="path_following")])
    # Random maps are open enough that following the shortest path works half as well as a trained policy (1.37
    # goals per step at 32 agents on random maps 0-1, against 0.07 on mazes 0-1), so the bar is lower there.
    factor = 2.0 if cfg.task == "lifelong-mazes" else 1.5
    assert ours > factor * following, (ours, following)


def crowd_success(path) -> float:
    from srmt.tasks.case import Case
    from srmt.tasks.crowd import crowd_episode_steps

    policy, cfg = policy_from_checkpoint(load_checkpoint(path))
    assert cfg.task == "crowd"
    cases = [Case(L, seed, crowd_episode_steps(L, n), n, "crowd") for n in (4, 8) for L in (5, 20) for seed in range(5)]
    return float(np.mean([r["CSR"] for r in evaluate(cases, policy, greedy=False)]))


@pytest.mark.parametrize("path", CROWD, ids=[p.stem for p in CROWD])
def test_crowd_checkpoint_brings_crowds_through(path):
    assert crowd_success(path) >= 0.9


def test_checkpoints_are_shipped():
    stems = {p.stem for p in SHIPPED}
    # one per core and finished reward from the reproduction grid (ours regime), and SRMT in the paper's
    for reward in ("sparse", "moving_negative", "directional"):
        assert {f"{core}-{reward}" for core in ("srmt", "rmt", "attention", "gru", "empty")} <= stems
    assert "srmt-sparse-paper" in stems
    assert {f"{core}-lifelong-mazes" for core in ("srmt", "rmt", "gru", "empty")} <= stems
    assert "follower-lite-published" in stems
    # the follower sweep's best seed per core on Follower's observation (Empty's is FollowerLite-ours)
    assert {f"{core}-follower-lifelong-mazes" for core in ("srmt", "rmt", "gru", "empty")} <= stems
    # the best decentralised lifelong policies (README): GRU's second and third PPO stages on the mazes, and the
    # third stage trained on further on the random training maps
    shipped = ("stage2-lifelong-mazes", "stage3-lifelong-mazes", "lifelong-random")
    assert {f"gru-follower-{name}" for name in shipped} <= stems
