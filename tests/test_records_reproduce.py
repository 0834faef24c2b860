"""The committed records are reproduced episode by episode by today's code: a few episodes of each
kind of trained policy (every core, both regimes, QPLEX, MAMBA, crowds, lifelong with either
observation), played again from the policy the sweep kept, give the recorded metrics exactly."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from srmt.checkpoint import load_checkpoint
from srmt.eval.play import run_suite
from srmt.eval.suites import suite_cases
from srmt.training import policy_from_checkpoint

ROOT = Path(__file__).resolve().parents[1]
# (sweep, run, the shipped checkpoint of that run, where the sweep's own copy is not kept)
RUNS = [
    ("fig2", "ours-directional-srmt-s1", "checkpoints/srmt-directional.pt"),
    ("fig2", "ours-directional-rmt-s1", "checkpoints/rmt-directional.pt"),
    ("fig2", "ours-moving_negative-empty-s1", "checkpoints/empty-moving_negative.pt"),
    ("fig2", "paper-directional-rmt-s1", None),
    ("fig2", "paper-moving_negative-gru-s1", None),
    ("fig2", "paper-directional-empty-s1", None),
    ("fig2", "paper-directional-attention-s1", None),
    ("fig2", "paper-sparse-empty-s3", None),
    ("fig2", "ours-sparse-qplex-s1", None),
    ("fig2", "ours-directional-mamba-s1", None),
    ("crowd-train", "crowd-sparse-srmt-s1", None),
    ("lifelong-train", "lifelong-follower-srmt-s1", None),
    ("follower-train", "follower-follower-empty-s1", None),
    ("follower-train", "follower-follower-gru-s1", None),  # a memory carried on Follower's observation
]
EPISODES = 6  # spread over each suite


@pytest.mark.parametrize("sweep, name, shipped", RUNS)
def test_committed_records_are_reproduced(sweep, name, shipped):
    results = ROOT / "docs" / "results" / sweep
    records = json.loads(gzip.decompress((results / "records" / f"{name}.json.gz").read_bytes()))
    first = records[0]
    cases = suite_cases(first["suite"])
    assert len(cases) == len(records)  # records are in the suite's case order
    data = load_checkpoint(ROOT / shipped if shipped else results / "best" / f"{name}.pt")
    policy, cfg = policy_from_checkpoint(data)
    # the smallest episodes of each part of the suite, spread over it (the lifelong suites' 8-agent ones)
    small = [i for i, c in enumerate(cases) if c.agents == min(c.agents for c in cases)]
    ids = small[:: max(1, len(small) // EPISODES)][:EPISODES]
    played, _ = run_suite([cases[i] for i in ids], suite=first["suite"], policy=policy, cfg=cfg,
                          algorithm=first["algorithm"], checkpoint=first["checkpoint"])  # fmt: skip
    for i, record in zip(ids, played):
        assert record["env_grid_search"] == records[i]["env_grid_search"]
        assert record["metrics"] == records[i]["metrics"], (name, i)
        for key in ("algorithm", "suite", "greedy", "backend", "reward", "train_seed", "core"):
            assert record[key] == records[i][key], key
