"""Evaluation: statistics, per-episode sampling, our engine vs real POGEMA, records, report, plots, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import srmt

from srmt.eval.results import make_record, markdown_report, paired_test, read_results, seed_means, write_results
from srmt.eval.runner import evaluate, evaluate_in_pogema
from srmt.eval.sampling import episode_uniforms, gumbel_noise
from srmt.eval.stats import bootstrap_ci, mean_ci, wilcoxon
from srmt.eval.suites import Case, parse_lengths, suite_cases
from srmt.models import ActorCritic, ModelConfig


def test_mean_ci_by_hand():
    mean, lo, hi = mean_ci([1, 2, 3, 4, 5])
    # sd = sqrt(2.5) = 1.58114, t_{0.975, 4} = 2.776445, half = 2.776445 * 1.58114 / sqrt(5) = 1.963243
    assert mean == 3.0
    assert lo == pytest.approx(3 - 1.963243, abs=1e-5) and hi == pytest.approx(3 + 1.963243, abs=1e-5)
    assert mean_ci([0.7]) == (0.7, 0.7, 0.7)
    m, lo, hi = bootstrap_ci([0, 1] * 50)
    assert m == 0.5 and 0.38 < lo < 0.45 and 0.55 < hi < 0.62


def test_wilcoxon_against_scipys_documented_example():
    # scipy.stats.wilcoxon's documentation: these 15 differences give W = 24, exact two-sided p = 0.04126.
    d = [6, 8, 14, 16, 23, 24, 28, 29, 41, -48, 49, 56, 60, -67, 75]
    res = wilcoxon(d, [0] * len(d))
    assert res["statistic"] == 24.0
    assert res["pvalue"] == pytest.approx(0.041259765625)
    assert wilcoxon([1, 2], [1, 2])["pvalue"] == 1.0


def test_episode_streams_do_not_depend_on_the_batch():
    a = episode_uniforms(torch.tensor([7, 8, 9]), step=3, num_agents=2, num_actions=5)
    b = episode_uniforms(torch.tensor([9, 7]), step=3, num_agents=2, num_actions=5)
    torch.testing.assert_close(a[2], b[0])
    torch.testing.assert_close(a[0], b[1])
    assert not torch.equal(a[0], a[1])
    # a rollout's steps in one call: each step's values as a call of its own gives them
    steps = episode_uniforms(torch.tensor([7, 8, 9]), torch.tensor([3, 4, 5]), num_agents=2, num_actions=5)
    assert steps.shape == (3, 3, 2, 5) and torch.equal(steps[0], a)
    assert torch.equal(steps[2], episode_uniforms(torch.tensor([7, 8, 9]), step=5, num_agents=2, num_actions=5))
    # Gumbel-max draws follow the softmax.
    logits = torch.tensor([0.0, 1.0, -1.0, 2.0, 0.5])
    seeds = torch.arange(20000)
    draws = (logits + gumbel_noise(seeds, 0, 1, 5)[:, 0]).argmax(-1)
    freq = torch.bincount(draws, minlength=5).float() / len(seeds)
    torch.testing.assert_close(freq, torch.softmax(logits, 0), atol=0.015, rtol=0)


def test_suites_and_lengths():
    assert len(suite_cases("bottleneck-test")) == 580
    assert len(suite_cases("bottleneck-train")) == 160
    assert suite_cases("ignored", lengths=[5, 1000])[-1] == Case(1000, 9, 2100)
    with pytest.raises(ValueError, match="suite: unknown name 'maze'; valid: bottleneck-test"):
        suite_cases("maze")
    with pytest.raises(ValueError, match="lengths: expected comma-separated integers"):
        parse_lengths("5,x")
    with pytest.raises(ValueError, match=">= 1"):
        parse_lengths("0,3")


def random_policy() -> ActorCritic:
    torch.manual_seed(3)
    return ActorCritic(ModelConfig(core="srmt")).eval()


@pytest.mark.parametrize("greedy", [True, False])
def test_our_engine_and_real_pogema_give_identical_episodes(greedy):
    pytest.importorskip("pogema")
    cases = [Case(L, s, 2 * L + 100) for L in (3, 8) for s in range(3)]
    ours = evaluate(cases, random_policy(), greedy=greedy)
    ref = evaluate_in_pogema(cases, random_policy(), greedy=greedy)
    for a, b in zip(ours, ref):
        for key in ("CSR", "ISR", "ep_length"):
            assert a[key] == pytest.approx(b[key]), (key, a, b)


def test_scripted_baselines_and_batching_do_not_change_results():
    cases = [Case(L, s, 2 * L + 100) for L in (3, 40) for s in (0, 1)]
    together = evaluate(cases, scripted="random")
    alone = [evaluate([c], scripted="random")[0] for c in cases]
    assert together == alone
    assert all(r["CSR"] == 0.0 for r in evaluate(cases, scripted="path_following"))


def fake_records():
    rng = np.random.default_rng(0)
    records = []
    for algo, p in (("SRMT", 0.9), ("RMT", 0.5)):
        for train_seed in (1, 2, 3):
            for L in (5, 50):
                for s in range(10):
                    csr = float(rng.random() < p)
                    metrics = {"CSR": csr, "ISR": 0.5 + csr / 2, "SoC": 100.0 - 20 * csr}
                    records.append(make_record(metrics, L, s, algorithm=algo, suite="custom", reward="sparse",
                                               train_seed=train_seed))  # fmt: skip
    return records


def test_records_report_and_plots(tmp_path):
    from srmt.eval.plots import bars_by_reward, generalisation

    records = fake_records() + [make_record({"CSR": 0.0, "ISR": 0.0, "SoC": 200.0}, 5, s, algorithm="Random",
                                            suite="custom") for s in range(3)]  # fmt: skip
    json_path, csv_path = write_results(records, tmp_path / "r.json")
    assert read_results([json_path]) == records
    assert csv_path.read_text().splitlines()[0].startswith("algorithm,reward,train_seed,corridor_length,seed")
    text = markdown_report(records, ("SRMT", "RMT"))
    assert "SRMT CSR" in text and "RMT CSR" in text and "Wilcoxon" in text and "| all |" in text
    assert text.count("### ") == 1 and "Random CSR" in text  # a scripted floor joins the reward's table
    test = paired_test(records, "SRMT", "RMT")
    assert test["pairs"] == 20
    # every training seed shown with the mean over seeds, and SRMT tested against each other method
    per_seed = {k: v for k, v in seed_means(records, "CSR").items()}
    assert sorted(per_seed[("SRMT", "sparse")]) == [1, 2, 3]
    row = f"| SRMT | {per_seed[('SRMT', 'sparse')][1]:.3f} | {per_seed[('SRMT', 'sparse')][2]:.3f} |"
    every = markdown_report(records, ("SRMT", "all"), "CSR,SoC")
    assert row in every and "| method | seed 1 | seed 2 | seed 3 | mean |" in every
    assert "| SRMT vs | pairs | CSR: p (means) | SoC: p (means) |" in every
    assert "| RMT | 20 |" in every and "| Random | 3 |" in every
    with pytest.raises(ValueError, match="no records of algorithm 'GRU'"):
        markdown_report(records, ("SRMT", "GRU"))
    # the direction: SRMT's episodes (p = 0.9) ahead of RMT's (p = 0.5), means over seeds then episodes
    srmt = np.mean([r["metrics"]["CSR"] for r in records if r["algorithm"] == "SRMT"])
    assert test["mean_a"] == pytest.approx(srmt) and test["mean_a"] > test["mean_b"]
    with pytest.raises(ValueError, match="no record has 'avg_throughput'; the records have CSR, ISR, SoC"):
        paired_test(records, "SRMT", "RMT", metric="avg_throughput")  # not "no records of algorithm SRMT"
    with pytest.raises(ValueError, match="no records of algorithm 'GRU'; found RMT, Random, SRMT"):
        paired_test(records, "SRMT", "GRU")
    paths = bars_by_reward(records, tmp_path / "fig") + generalisation(records, tmp_path / "fig")
    assert all(p.exists() and p.stat().st_size > 1000 for p in paths)


def test_mixed_suites_and_bad_files_are_refused(tmp_path):
    a = [make_record({"CSR": 1.0}, 5, 0, algorithm="X", suite="bottleneck-test")]
    b = [make_record({"CSR": 1.0}, 5, 0, algorithm="X", suite="custom")]
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    with pytest.raises(ValueError, match="different suites mixed"):
        read_results([tmp_path / "a.json", tmp_path / "b.json"])
    (tmp_path / "c.json").write_text("{")
    with pytest.raises(ValueError, match="is not JSON"):
        read_results([tmp_path / "c.json"])


def test_eval_cli_scripted_then_report(tmp_path):
    proc = srmt("eval", "--scripted", "path_following", "random", "--lengths", "3,5", "--out", "r.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    records = json.loads((tmp_path / "r.json").read_text())
    assert {r["algorithm"] for r in records} == {"PathFollowing", "Random"} and len(records) == 40
    proc = srmt("report", "r.json", "--compare", "PathFollowing,Random", cwd=tmp_path)
    assert proc.returncode == 0 and "PathFollowing CSR" in proc.stdout


@pytest.mark.parametrize(
    "args,message",
    [
        (["eval", "--scripted", "random", "--suite", "maze"], "suite: unknown name 'maze'"),
        (["eval", "--scripted", "random", "--lengths", "a"], "lengths: expected comma-separated integers"),
        (["eval", "--checkpoint", "missing"], "checkpoint: missing does not exist"),
        (["eval", "--checkpoint", "junk.pt"], "checkpoint: cannot read junk.pt"),
        (["report", "nothing.json"], "results: nothing.json does not exist"),
    ],
)
def test_eval_cli_errors(tmp_path, args, message):
    (tmp_path / "junk.pt").write_bytes(b"junk")
    proc = srmt(*args, cwd=tmp_path)
    assert proc.returncode != 0 and message in proc.stderr and "Traceback" not in proc.stderr


def test_lifelong_report_shows_the_published_throughputs_beside_ours():
    records = [make_record({"avg_throughput": 1.0 + 0.01 * s}, 0, s, agents=n, task="lifelong-mazes", algorithm="PIBT",
                           suite="lifelong-mazes") for n in (8, 64) for s in range(3)]  # fmt: skip
    text = markdown_report(records)
    assert "RHCR (published)" in text and "MAMBA (published)" in text and "not rerun" in text
    row = next(line for line in text.splitlines() if line.startswith("| 64 |"))
    assert "| 2.587 |" in row and "1.010 ±" in row  # RHCR's published mean at 64 agents, and ours
    crowd = [make_record({"CSR": 1.0}, 5, 0, agents=4, task="crowd", algorithm="SRMT", suite="crowd-test")]
    assert "published" not in markdown_report(crowd)


def test_compressed_records_read_back_as_written(tmp_path):
    """A sweep's records/<run>.json.gz: gzip, the same bytes for the same records (no timestamp), read by
    every command that reads records; a file cut short is a one-line error."""
    records = [make_record({"CSR": 1.0, "ISR": 1.0}, 5, s, algorithm="SRMT", suite="custom") for s in range(3)]
    path, csv_path = write_results(records, tmp_path / "r.json.gz", indent=None, csv_too=False)
    first = path.read_bytes()
    assert csv_path is None and first[:2] == b"\x1f\x8b"  # gzip's magic number
    write_results(records, path, indent=None, csv_too=False)
    assert path.read_bytes() == first
    assert read_results([path]) == records
    proc = srmt("report", "r.json.gz", cwd=tmp_path)
    assert proc.returncode == 0 and "1.00 ± 0.00" in proc.stdout, proc.stderr
    (tmp_path / "cut.json.gz").write_bytes(first[: len(first) // 2])
    with pytest.raises(ValueError, match="cannot read"):
        read_results([tmp_path / "cut.json.gz"])
