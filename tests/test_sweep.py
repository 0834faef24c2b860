"""srmt sweep: the grid, its dry run, and a tiny real sweep that is killed and finished by a re-run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
from conftest import srmt

from srmt.config import preset
from srmt.eval.results import load_json
from srmt.models.config import MODEL_SIZES
from srmt.sweep import RunSpec, grid, regime_config

SWEEP = ["sweep", "--regimes", "smoke", "--cores", "srmt,gru", "--rewards", "sparse", "--seeds", "1,2", "--jobs", "2",
         "--out", "out", "--work", "work", "--total-steps", "10240"]  # fmt: skip


def test_grid_order_completes_a_comparison_per_stretch():
    specs = grid(["srmt", "rmt"], ["sparse", "directional"], [1, 2], ["ours", "paper"])
    assert [s.name for s in specs[:4]] == ["ours-sparse-srmt-s1", "ours-sparse-rmt-s1", "paper-sparse-srmt-s1",
                                           "paper-sparse-rmt-s1"]  # fmt: skip
    assert all(s.reward == "sparse" for s in specs[:8]) and len(specs) == 16


def test_paper_regime_applies_the_reference_behaviours():
    ours = regime_config(RunSpec("ours", "sparse", "srmt", 1))
    paper = regime_config(RunSpec("paper", "sparse", "srmt", 1))
    assert (ours.lr, ours.instances, ours.model.attn_mask) == (1e-3, "fresh", "full")
    assert (paper.lr, paper.instances, paper.num_envs) == (1.3e-4, "fixed", 1024)
    assert (paper.model.attn_mask, paper.model.memory_grad, paper.model.reset_memory) == ("causal", "detach", False)
    gru = regime_config(RunSpec("paper", "sparse", "gru", 1))
    assert gru.model.memory_grad == "through" and gru.model.reset_memory  # sample-factory's GRU: BPTT, resets
    # one early-stopping rule for all, evaluations ~410k agent-steps apart in both regimes
    assert ours.stop_when_solved == paper.stop_when_solved > 0
    assert ours.eval_every * 512 * 16 == paper.eval_every * 1024 * 16


def test_paper_sf_regime_is_the_paper_regime_with_sample_factorys_iteration():
    paper = regime_config(RunSpec("paper", "sparse", "srmt", 1))
    sf = regime_config(RunSpec("paper-sf", "sparse", "srmt", 1))
    # the authors' config: batch_size 16384 is one minibatch, num_batches_per_epoch 16 of them an iteration
    assert sf.num_envs * 2 * sf.rollout == 16 * 16384 and sf.minibatches == 16 and sf.epochs == 1
    assert sf.lr_schedule == "kl_adaptive_minibatch"
    same = ("num_envs", "minibatches", "lr_schedule", "eval_every")
    assert {k: v for k, v in sf.to_dict().items() if k not in same} == {
        k: v for k, v in paper.to_dict().items() if k not in same
    }
    with pytest.raises(ValueError, match="qplex is not PPO"):
        regime_config(RunSpec("paper-sf", "sparse", "qplex", 1))


def test_lifelong_regime_trains_the_cpu_preset_with_the_follower_reward_only():
    cfg = regime_config(RunSpec("lifelong", "follower", "rmt", 2))
    assert (cfg.task, cfg.reward, cfg.agents, cfg.model.core, cfg.seed) == ("lifelong-mazes", "follower", 64, "rmt", 2)
    assert cfg.model.hidden == preset("lifelong-mazes-small").model.hidden and cfg.total_steps == 20_000_000
    assert cfg.stop_when_solved == 0  # throughput has no "solved"
    assert cfg.eval_every * cfg.num_envs * cfg.agents * cfg.rollout == 2_048_000  # 250 updates apart
    for bad in (RunSpec("lifelong", "sparse", "srmt", 1), RunSpec("ours", "follower", "srmt", 1),
                RunSpec("lifelong", "follower", "qplex", 1)):  # fmt: skip
        with pytest.raises(ValueError, match="rewards|cores"):
            regime_config(bad)


def test_follower_regime_trains_followerlite_and_the_cores_on_followers_observation():
    lite = regime_config(RunSpec("follower", "follower", "empty", 3))
    assert lite.model == MODEL_SIZES["follower-lite"] and lite.total_steps == 20_447_232 and lite.seed == 3
    assert lite.num_envs * lite.agents * lite.rollout == 16_384  # FollowerLite's batch per gradient step
    assert RunSpec("follower", "follower", "empty", 3).algorithm == "FollowerLite-ours"
    srmt_cfg = regime_config(RunSpec("follower", "follower", "srmt", 1))
    assert (srmt_cfg.model.core, srmt_cfg.model.observation, srmt_cfg.model.obs_radius) == ("srmt", "follower", 3)
    assert srmt_cfg.model.hidden == MODEL_SIZES["lifelong"].hidden
    assert RunSpec("follower", "follower", "srmt", 1).algorithm == "SRMT-follower"
    # the follower-lifelong preset is what the regime trains for a core (srmt train --preset follower-lifelong)
    gru = regime_config(RunSpec("follower", "follower", "gru", 1))
    assert replace(gru, eval_every=0, stop_when_solved=0) == replace(
        preset("follower-lifelong"), eval_every=0, stop_when_solved=0
    )
    assert preset("follower-lifelong").model != replace(MODEL_SIZES["follower-lite"], core="gru")
    with pytest.raises(ValueError, match="rewards"):
        regime_config(RunSpec("follower", "sparse", "empty", 1))


def test_dry_run_prints_the_grid_and_an_estimate(tmp_path):
    proc = srmt(*SWEEP, "--dry-run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "smoke-sparse-gru-s2" in proc.stdout and "estimated total:" in proc.stdout
    assert "4 runs of up to 10,240 agent-steps" in proc.stdout
    assert not (tmp_path / "out").exists()


def test_estimate_reads_the_speed_of_finished_runs_instead_of_measuring_them(tmp_path):
    (tmp_path / "out" / "summary").mkdir(parents=True)
    summary = {"agent_steps": 25600, "train_wall_s": 2.0}  # 12,800 agent-steps/s: no measurement gives that
    (tmp_path / "out" / "summary" / "smoke-sparse-gru-s1.json").write_text(json.dumps(summary))
    proc = srmt(*SWEEP, "--dry-run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "smoke/gru 12,800/s (its finished runs)" in proc.stdout
    assert "measuring the training speed of 1 configuration(s)" in proc.stdout  # srmt only
    assert "smoke/srmt" in proc.stdout and "smoke/srmt 12,800" not in proc.stdout


def test_killed_sweep_finishes_on_rerun_without_redoing_finished_runs(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "srmt", *SWEEP], cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    summaries = tmp_path / "out" / "summary"
    deadline = time.time() + 300
    while time.time() < deadline and not (summaries.exists() and list(summaries.glob("*.json"))):
        time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "run the same command again to continue" in err
    first = {p.name: p.read_bytes() for p in summaries.glob("*.json")}
    assert 1 <= len(first) < 4
    again = srmt(*SWEEP, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert f"{len(first)} finished, {4 - len(first)} to run" in again.stderr
    done = {p.name: p.read_bytes() for p in summaries.glob("*.json")}
    assert len(done) == 4 and all(done[name] == data for name, data in first.items())
    for name in done:
        records = load_json(tmp_path / "out" / "records" / f"{name}.gz")  # compressed: records/<run>.json.gz
        assert len(records) == 20 and {r["regime"] for r in records} == {"smoke"}
        assert json.loads(done[name])["agent_steps"] == 10240
    assert "4 of 4 runs finished" in (tmp_path / "out" / "progress.md").read_text()


def test_progress_of_a_partial_sweep_keeps_the_runs_finished_before(tmp_path):
    from srmt.sweep import write_progress

    summary = {"stopped_early": False, "first_train_map_csr_0.9_at": None, "agent_steps": 100, "train_wall_s": 60.0,
               "test_CSR": 0.5, "test_ISR": 0.6, "test_SoC": 300.0}  # fmt: skip
    (tmp_path / "summary").mkdir()
    (tmp_path / "summary" / "paper-sparse-gru-s1.json").write_text(json.dumps(summary))
    table = write_progress(tmp_path, grid(["srmt"], ["directional"], [1], ["ours"])).read_text()
    assert "1 of 2 runs finished" in table
    rows = [line.split(" | ")[0] for line in table.splitlines() if line.startswith(("| paper-", "| ours-"))]
    assert rows == ["| paper-sparse-gru-s1", "| ours-directional-srmt-s1"]  # sparse before directional
    assert "| paper | sparse | gru | 1 | 0 of 1 | — | 0.500 |" in table  # the learning-speed table


def test_progress_shows_a_run_that_another_sweep_trains_as_running(tmp_path):
    """Two sweeps on one --work and --out (each run locked by the one that trains it): either one's table
    reads "running" for the run the other holds, and "to do" once it lets go."""
    from srmt.sweep import claim, write_progress

    specs = grid(["srmt", "rmt"], ["directional"], [1], ["ours"])
    work = tmp_path / "work"

    def status(name: str) -> str:
        table = write_progress(tmp_path / "out", specs, set(), work).read_text()
        return next(line.split(" | ")[1] for line in table.splitlines() if line.startswith(f"| {name} "))

    other = claim(work, specs[0].name)  # the other sweep's lock
    assert status(specs[0].name) == "running" and status(specs[1].name) == "to do"
    assert not (work / f"{specs[1].name}.lock").exists()  # looking creates no lock
    other.close()
    assert status(specs[0].name) == "to do"


def test_qplex_joins_the_grid_as_a_core():
    ours = regime_config(RunSpec("ours", "directional", "qplex", 2))
    paper = regime_config(RunSpec("paper", "directional", "qplex", 2))
    assert (ours.algo, ours.reward, ours.seed, ours.instances, paper.instances) == ("qplex", "directional", 2,
                                                                                   "fresh", "fixed")  # fmt: skip
    assert ours.total_steps == 20_000_000 and ours.stop_when_solved > 0
    assert (
        ours.eval_every * ours.num_envs * ours.rollout * 2
        == regime_config(RunSpec("ours", "sparse", "srmt", 1)).eval_every * 512 * 16
    )
    assert RunSpec("ours", "sparse", "qplex", 1).algorithm == "QPLEX"


def test_dry_run_with_qplex(tmp_path):
    proc = srmt("sweep", "--algos", "ppo,qplex,mamba", "--cores", "gru", "--regimes", "smoke", "--rewards", "sparse",
                "--seeds", "1", "--dry-run", "--out", "out", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    for name in ("smoke-sparse-gru-s1", "smoke-sparse-qplex-s1", "smoke-sparse-mamba-s1"):
        assert name in proc.stdout
    bad = srmt("sweep", "--algos", "dreamer", "--dry-run", cwd=tmp_path)
    assert bad.returncode != 0 and "algos: unknown dreamer" in bad.stderr


def test_ship_best_takes_the_best_training_map_score_and_the_lowest_seed_on_ties(tmp_path):
    from srmt.checkpoint import load_checkpoint, save_checkpoint
    from srmt.sweep import ship_best

    specs = grid(["gru", "rmt"], ["sparse"], [1, 2, 3], ["ours"])
    scores = {("gru", 1): [0.9, 0.95], ("gru", 2): [1.0, 1.0], ("gru", 3): [1.0, 1.0],
              ("rmt", 1): [1.0, 1.0], ("rmt", 2): [1.0, 1.0], ("rmt", 3): [0.5, 0.7]}  # fmt: skip
    (tmp_path / "out" / "summary").mkdir(parents=True)
    for spec in specs:
        save_checkpoint(tmp_path / "work" / spec.name, 0, {"best_score": scores[(spec.core, spec.seed)],
                        "seed": spec.seed}, keep=0, name="best.pt")  # fmt: skip
        if spec.name != "ours-sparse-rmt-s3":
            (tmp_path / "out" / "summary" / f"{spec.name}.json").write_text("{}")
    shipped = ship_best(specs, tmp_path / "out", tmp_path / "work", tmp_path / "ckpt")
    assert [p.name for p in shipped] == ["gru-sparse.pt"]  # rmt has an unfinished seed: nothing shipped
    assert load_checkpoint(shipped[0])["seed"] == 2

    def finished_elsewhere(runs, scores):  # runs of another machine: only their out/best copies are here
        for spec, score in zip(runs, scores):
            save_checkpoint(tmp_path / "out" / "best", 0, {"best_score": score, "seed": spec.seed}, keep=0,
                            name=f"{spec.name}.pt")  # fmt: skip
            (tmp_path / "out" / "summary" / f"{spec.name}.json").write_text("{}")
        return ship_best(runs, tmp_path / "out", tmp_path / "no-work-here", tmp_path / "ckpt")

    shipped = finished_elsewhere(grid(["gru"], ["sparse"], [1, 2], ["crowd"]), ([0.5, 0.5], [0.75, 0.5]))
    assert [p.name for p in shipped] == ["gru-crowd-sparse.pt"] and load_checkpoint(shipped[0])["seed"] == 2
    # imitation then PPO: the fine-tuned policies are shipped, not the imitation stage's
    both = grid(["gru"], ["follower"], [1, 2], ["imitation-follower", "imitation-follower-ppo"])
    shipped = finished_elsewhere(both, ([0.9], [0.5], [0.4], [0.6]))  # seed 1 both stages, then seed 2
    assert [p.name for p in shipped] == ["gru-imitation-lifelong-mazes.pt"] and load_checkpoint(shipped[0])["seed"] == 2
    # PPO on Follower's observation: its own name beside the lifelong regime's
    shipped = finished_elsewhere(grid(["gru"], ["follower"], [1, 2], ["follower"]), ([1.1], [1.2]))
    assert [p.name for p in shipped] == ["gru-follower-lifelong-mazes.pt"] and load_checkpoint(shipped[0])["seed"] == 2


def test_learning_curve_reads_the_evaluations_and_gives_the_first_solved_step(tmp_path):
    from srmt.sweep import first_solved_at, learning_curve

    rows = [{"update": 1, "agent_steps": 100, "charts/CSR": 0.5},  # a training-log row, no evaluation
            {"update": 2, "agent_steps": 200, "charts/eval_CSR": 0.25, "charts/eval_ISR": 0.5, "charts/lr": 1e-3},
            {"update": 3, "agent_steps": 300, "charts/eval_CSR": 0.95, "charts/eval_ISR": 1.0, "charts/lr": 1.5e-3,
             "losses/entropy": 1.2345678},
            {"update": 4, "agent_steps": 400, "charts/eval_CSR": 0.5, "charts/eval_ISR": 0.75}]  # fmt: skip
    (tmp_path / "log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    curve = learning_curve(tmp_path)
    assert curve["lr"][-1] is None  # a value missing from an evaluation's row stays a gap (JSON null)
    assert {k: v for k, v in curve.items() if k not in ("lr", "entropy")} == {
        "agent_steps": [200, 300, 400], "CSR": [0.25, 0.95, 0.5], "ISR": [0.5, 1.0, 0.75]}  # fmt: skip
    assert curve["lr"][:2] == [1e-3, 1.5e-3] and curve["entropy"][1] == 1.235  # 4 significant digits
    assert first_solved_at(curve) == 300 and first_solved_at(curve, 0.99) is None


def test_curves_command_plots_summaries_and_refuses_other_files(tmp_path):
    for seed, csr in ((1, [0.0, 1.0]), (2, [0.5, 0.75, 1.0])):
        steps = [100 * (i + 1) for i in range(len(csr))]
        summary = {"reward": "sparse", "algorithm": "SRMT", "regime": "ours",
                   "train_map_curve": {"agent_steps": steps, "CSR": csr}}  # fmt: skip
        (tmp_path / f"s{seed}.json").write_text(json.dumps(summary))
    ok = srmt("curves", "s1.json", "s2.json", "--out", "fig", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "fig" / "learning_curves_CSR.png").stat().st_size > 1000
    (tmp_path / "records.json").write_text("[]")
    bad = srmt("curves", "records.json", "--out", "fig", cwd=tmp_path)
    assert bad.returncode != 0 and "not a sweep run summary" in bad.stderr and "Traceback" not in bad.stderr


def test_curves_place_a_fine_tuning_run_after_the_run_it_starts_from():
    from srmt.eval.plots import run_curves

    def summary(name, algorithm, steps, values, **extra):
        curve = {"agent_steps": steps, "throughput": values}
        return {"name": name, "reward": "follower", "algorithm": algorithm, "agent_steps": steps[-1],
                "train_map_curve": curve, **extra}  # fmt: skip

    imitation = summary("im-s1", "SRMT-im", [100, 200], [0.25, 0.5])
    tuned = summary("ppo-s1", "SRMT-ppo", [1000, 2000], [0.75, None], starts_from="im-s1")
    orphan = summary("ppo-s2", "SRMT-ppo", [1000, 2000], [0.5, 1.0], starts_from="im-s2")  # its start not given
    curves, parent = run_curves([imitation, tuned, orphan], "throughput")
    assert parent == {"SRMT-ppo": "SRMT-im"}
    assert curves[("follower", "SRMT-im")] == [([100, 200], [0.25, 0.5])]
    (steps, values), (orphan_steps, _) = curves[("follower", "SRMT-ppo")]
    assert steps == [1200, 2200] and values[0] == 0.75 and np.isnan(values[1])  # null: a gap, not a zero
    assert orphan_steps == [1000, 2000]


def test_a_parked_run_resumes_on_a_machine_without_its_run_folder(tmp_path):
    import shutil

    import torch

    from srmt.checkpoint import list_checkpoints, load_checkpoint
    from srmt.runlog import read_log
    from srmt.sweep import park, run_one
    from srmt.training import make_run

    spec, work, out = RunSpec("smoke", "sparse", "gru", 1), tmp_path / "work", tmp_path / "out"
    first = make_run(regime_config(spec, 12800, threads=1), work / spec.name, progress=False)
    first.run()  # the first half of a 25,600-step run, then "the machine goes away"
    (work / spec.name / "sweep_wall_s.json").write_text('{"train_s": 12.0}')  # as WallClock keeps it
    assert park(work / spec.name, out / "inflight" / spec.name)
    assert not park(work / spec.name, out / "inflight" / spec.name)  # nothing new to park
    before = read_log(work / spec.name)
    shutil.rmtree(work)  # a fresh clone: only what was committed (out/) is there

    summary = run_one(spec, work, out, 25600, threads=1)
    assert summary["agent_steps"] == 25600 and summary["train_wall_s"] >= 12.0  # the parked time counts
    after = read_log(work / spec.name)
    assert after[: len(before)] == before and len(after) > len(before)  # continued, not restarted
    assert list_checkpoints(work / spec.name / "checkpoints")
    assert not (out / "inflight" / spec.name).exists()  # finished: the parked copy is gone
    evaluated = list_checkpoints(work / spec.name / "checkpoints")[-1]  # the smoke task has no best.pt
    kept, trained = load_checkpoint(out / "best" / f"{spec.name}.pt"), load_checkpoint(evaluated)
    assert kept["model"].keys() == trained["model"].keys()
    assert all(torch.equal(kept["model"][k], trained["model"][k]) for k in kept["model"])
    assert "optimizer" in trained and "optimizer" not in kept  # the kept policy holds what acting needs


def test_a_lifelong_run_reports_throughput_where_others_report_csr(tmp_path):
    from srmt.sweep import scores_in_words, write_progress

    bottleneck = {"test_CSR": 0.25, "test_ISR": 0.5}
    lifelong = {"stopped_early": False, "first_train_map_csr_0.9_at": None, "agent_steps": 100, "train_wall_s": 60.0,
                "test_avg_throughput": 0.5742, "best_train_map_score": [0.8125, 0.0]}  # fmt: skip
    assert scores_in_words(bottleneck) == "test CSR 0.250 ISR 0.500"
    assert scores_in_words(lifelong) == "throughput 0.574"
    (tmp_path / "summary").mkdir()
    (tmp_path / "summary" / "lifelong-follower-srmt-s1.json").write_text(json.dumps(lifelong))
    table = write_progress(tmp_path, grid(["srmt", "rmt"], ["follower"], [1], ["lifelong"])).read_text()
    assert "| best training-map throughput | test throughput (all N) |\n|---|---|---|---|---|---|\n" in table
    assert "| lifelong-follower-srmt-s1 | done | 100 | 1.0 min | 0.812 | 0.574 |\n" in table
    assert "| lifelong-follower-rmt-s1 | to do | | | | |\n" in table  # as many cells as the header
    assert "CSR" not in table  # a lifelong run has no CSR to reach
    mixed = write_progress(tmp_path, grid(["srmt"], ["follower"], [1], ["lifelong", "ours"])).read_text()
    assert "| lifelong-follower-srmt-s1 | done | 100 | 1.0 min | — | throughput 0.574 | | |\n" in mixed


def test_wall_clock_is_on_disk_while_the_run_goes_and_adds_up_over_resumptions(tmp_path):
    from srmt.sweep import WallClock

    path = tmp_path / "sweep_wall_s.json"
    with WallClock(path, resume=False, every=0.05):
        time.sleep(0.3)
        during = json.loads(path.read_text())["train_s"]  # what a run killed now would leave behind
    first = json.loads(path.read_text())["train_s"]
    assert 0.0 < during <= first and first >= 0.3
    with WallClock(path, resume=True, every=10.0) as clock:
        time.sleep(0.1)
    assert clock.total() >= first + 0.1 and json.loads(path.read_text())["train_s"] >= first + 0.1
    with WallClock(path, resume=False) as fresh:  # a run started again from nothing
        pass
    assert fresh.total() < first


def test_a_run_that_another_sweep_is_training_is_skipped(tmp_path):
    import fcntl

    (tmp_path / "work").mkdir()
    name = RunSpec("smoke", "sparse", "srmt", 1).name
    with open(tmp_path / "work" / f"{name}.lock", "a") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # the other sweep
        args = [*SWEEP]
        args[args.index("srmt,gru")], args[args.index("1,2")] = "srmt", "1"
        result = srmt(*args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert f"skipped  {name}: another sweep is training it" in result.stderr
    assert "left to the sweep that is training them" in result.stderr
    assert not (tmp_path / "out" / "summary").exists() and not (tmp_path / "work" / name).exists()


def test_a_signal_to_the_sweeps_process_group_stops_each_run_once_with_its_checkpoint(tmp_path):
    # Ctrl-C signals the terminal's whole process group; before the runs had their own session, each got
    # the signal twice (directly and forwarded) and the second ended it before its stop checkpoint
    args = ["sweep", "--regimes", "smoke", "--cores", "gru", "--rewards", "sparse", "--seeds", "1", "--jobs", "1",
            "--out", "out", "--work", "work", "--total-steps", "100000000"]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "srmt", *args], cwd=tmp_path, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    log = tmp_path / "work" / "smoke-sparse-gru-s1" / "log.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and not (log.exists() and log.read_text().count("\n") >= 1):
        time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    child = (tmp_path / "work" / "smoke-sparse-gru-s1.stderr").read_text()
    assert "stopped by SIGTERM; checkpoint" in child, child
    assert list((tmp_path / "out" / "inflight" / "smoke-sparse-gru-s1" / "checkpoints").glob("*.pt"))


def test_a_run_started_by_a_sweep_stops_when_the_sweep_is_killed_outright(tmp_path):
    stopped = tmp_path / "stopped"
    run = (f"import os, signal, sys, time\n"
           f"signal.signal(signal.SIGTERM, lambda *_: (open({str(stopped)!r}, 'w').close(), sys.exit(0)))\n"
           f"from srmt.runfolder import stop_with_parent\n"
           f"stop_with_parent(int(sys.argv[1]))\n"
           f"print('ready', flush=True)\n"
           f"time.sleep(60)\n")  # fmt: skip
    sweep = (f"import os, signal, subprocess, sys\n"
             f"p = subprocess.Popen([sys.executable, '-c', {run!r}, str(os.getpid())], stdout=subprocess.PIPE,\n"
             f"                     start_new_session=True, text=True)\n"
             f"p.stdout.readline()\n"
             f"os.kill(os.getpid(), signal.SIGKILL)\n")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", sweep], timeout=120)
    assert proc.returncode == -signal.SIGKILL
    deadline = time.time() + 60
    while time.time() < deadline and not stopped.exists():
        time.sleep(0.1)
    assert stopped.exists(), "the run went on after its sweep was killed"


def test_a_park_holds_the_best_policy_as_weights_only(tmp_path):
    """Resuming needs the newest checkpoint; the best policy so far is parked for the final evaluation
    only, so without the optimiser and random states (a third of the bytes of a full checkpoint)."""
    import shutil

    import torch

    from srmt.checkpoint import list_checkpoints, load_checkpoint
    from srmt.sweep import park
    from srmt.training import make_run

    spec, run, parked = RunSpec("smoke", "sparse", "gru", 1), tmp_path / "run", tmp_path / "parked"
    make_run(regime_config(spec, 12800, threads=1), run, progress=False).run()
    newest = list_checkpoints(run / "checkpoints")[-1]
    shutil.copyfile(newest, run / "best.pt")  # as the trainer writes it: a whole checkpoint
    assert park(run, parked)
    kept, full = load_checkpoint(parked / "best.pt"), load_checkpoint(run / "best.pt")
    assert "optimizer" in full and "optimizer" not in kept and "rng_torch" not in kept
    assert all(torch.equal(kept["model"][k], full["model"][k]) for k in full["model"])
    assert kept["best_score"] == full["best_score"]
    assert (parked / "checkpoints" / newest.name).read_bytes() == newest.read_bytes()  # what resuming reads
    assert (parked / "best.pt").stat().st_size < (run / "best.pt").stat().st_size / 2


def test_a_sweep_on_a_dask_cluster_gives_the_records_of_a_local_sweep(tmp_path):
    """``--executor dask://`` hands each run to a Dask worker (a local cluster started here, a worker process
    of one thread): the records, summary and weights are those of the same sweep on this machine."""
    distributed = pytest.importorskip("distributed")
    import torch

    from srmt.checkpoint import load_checkpoint

    args = ["sweep", "--regimes", "smoke", "--cores", "gru", "--rewards", "sparse", "--seeds", "2",
            "--total-steps", "5120", "--threads", "1"]  # fmt: skip
    local = srmt(*args, "--jobs", "2", "--out", "local", "--work", "wl", cwd=tmp_path)
    assert local.returncode == 0, local.stderr
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        address = "dask://" + cl.scheduler_address.removeprefix("tcp://")
        remote = srmt(*args, "--executor", address, "--out", "dask", "--work", "wd", cwd=tmp_path)
        assert remote.returncode == 0, remote.stderr
        assert "1 to run on the Dask cluster" in remote.stderr and "finished smoke-sparse-gru-s2" in remote.stderr
        again = srmt(*args, "--executor", address, "--out", "dask", "--work", "wd", cwd=tmp_path)
        assert "1 finished, 0 to run" in again.stderr, again.stderr
    for name in ("smoke-sparse-gru-s2",):
        ours, theirs = (load_json(tmp_path / d / "records" / f"{name}.json.gz") for d in ("local", "dask"))
        assert len(ours) == 20 and ours == theirs
        a, b = (json.loads((tmp_path / d / "summary" / f"{name}.json").read_text()) for d in ("local", "dask"))
        assert a["agent_steps"] == b["agent_steps"] == 5120
        assert a["train_map_curve"] == b["train_map_curve"]
        # the smoke runs score zero, so the trained weights are what shows that the two trained alike
        wa, wb = (load_checkpoint(tmp_path / d / "best" / f"{name}.pt")["model"] for d in ("local", "dask"))
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    bad = srmt(*args, "--executor", "ray://x:1", "--out", "x", cwd=tmp_path)
    assert bad.returncode != 0 and "executor: expected local or dask://HOST:PORT" in bad.stderr


def test_one_paper_setting_regimes_change_that_setting_alone():
    from srmt.sweep import ONE_SETTING, PAPER_SETTINGS

    ONE_PAPER_SETTING = {k: ONE_SETTING[k] for k in PAPER_SETTINGS}

    base = regime_config(RunSpec("authors-net-ours", "sparse", "srmt", 1))
    paper = regime_config(RunSpec("authors-net", "sparse", "srmt", 1))
    for name, changes in ONE_PAPER_SETTING.items():
        cfg = regime_config(RunSpec(f"authors-net-ours+{name}", "sparse", "srmt", 1))
        differ = {k for k, v in cfg.to_dict().items() if v != base.to_dict()[k]} - {"eval_every"}
        assert differ == set(changes), name
        if name != "sf-batch":  # the paper regime's own value (sf-batch: sample-factory's iteration, paper-sf's)
            assert all(getattr(paper, k) == v for k, v in changes.items()), name
    sf = regime_config(RunSpec("paper-sf", "sparse", "srmt", 1))
    assert all(getattr(sf, k) == v for k, v in ONE_PAPER_SETTING["sf-batch"].items())
    # the five paper settings together (not sample-factory's iteration) are the authors-net regime
    together = replace(base, **{k: v for d in ONE_PAPER_SETTING.values() if d is not ONE_PAPER_SETTING["sf-batch"]
                                for k, v in d.items()})  # fmt: skip
    assert replace(together, eval_every=paper.eval_every) == paper
    # the authors' trainer's instances on authors-net-sf: 16 per map, everything else authors-net-sf's
    theirs = regime_config(RunSpec("authors-net-sf+their-instances", "sparse", "srmt", 1))
    assert replace(theirs, instances_per_map=0) == regime_config(RunSpec("authors-net-sf", "sparse", "srmt", 1))
    assert theirs.instances_per_map == 16
    # and on our network in the paper regime's reference mode
    mine = regime_config(RunSpec("paper-sf+their-instances", "sparse", "srmt", 1))
    assert replace(mine, instances_per_map=0) == sf and mine.model.attn_mask == "causal"
    # then sample-factory's loss and initialisation on either, nothing else changed
    for base in ("authors-net-sf+their-instances", "paper-sf+their-instances"):
        cfg = regime_config(RunSpec(f"{base}+sf-loss+sf-init", "sparse", "srmt", 1))
        without = regime_config(RunSpec(base, "sparse", "srmt", 1))
        assert (cfg.loss, cfg.model.init) == ("sample-factory", "sample-factory")
        assert replace(cfg, loss="ppo", model=replace(cfg.model, init="ppo")) == without


def test_imitation_follower_regimes_imitate_on_followers_observation_then_fine_tune_the_same_network():
    imitate = regime_config(RunSpec("imitation-follower", "follower", "srmt", 2))
    tune = regime_config(RunSpec("imitation-follower-ppo", "follower", "srmt", 2))
    assert (imitate.algo, imitate.model.observation) == ("imitation", "follower")
    assert imitate.total_steps == 16 * 64 * 128 * 20  # 20 rounds
    assert tune.model == imitate.model == regime_config(RunSpec("follower", "follower", "srmt", 1)).model
    assert (tune.algo, tune.total_steps, tune.critic_warmup, tune.seed) == ("ppo", 8_192_000, 20, 2)
    assert tune.lr == preset("follower-lite").lr
    assert tune.num_envs * tune.agents * tune.rollout * tune.eval_every == 2_048_000
    empty = regime_config(RunSpec("imitation-follower", "follower", "empty", 1)).model
    assert empty.hidden == MODEL_SIZES["lifelong"].hidden  # one network for every core, not FollowerLite's


def test_the_kickstart_regime_is_the_fine_tuning_with_the_teacher_in_the_loss_and_starts_from_the_same_run():
    from srmt.sweep import FINE_TUNE_STEPS, prerequisite

    tune = regime_config(RunSpec("imitation-follower-ppo", "follower", "rmt", 3))
    kick = regime_config(RunSpec("imitation-follower-kickstart", "follower", "rmt", 3))
    assert replace(kick, kickstart=0.0, kickstart_steps=0) == tune  # nothing else differs
    assert (kick.kickstart, kick.kickstart_steps, kick.imitation.expert) == (1.0, FINE_TUNE_STEPS // 2, "pibt")
    spec = RunSpec("imitation-follower-kickstart", "follower", "rmt", 3)
    assert prerequisite(spec) == RunSpec("imitation-follower", "follower", "rmt", 3)
    from srmt.training import algo_label

    assert algo_label(replace(kick, init_algo="imitation")) == "imitation+ppo-kickstart"


def test_the_follower_kickstart_regime_is_the_follower_regime_from_scratch_with_the_teacher_in_the_loss():
    from srmt.sweep import KICKSTART_STEPS, prerequisite
    from srmt.training import algo_label

    plain = regime_config(RunSpec("follower", "follower", "gru", 2))
    kick = regime_config(RunSpec("follower-kickstart", "follower", "gru", 2))
    assert replace(kick, kickstart=0.0, kickstart_steps=0) == plain  # nothing else differs
    assert (kick.kickstart, kick.kickstart_steps, kick.imitation.expert, kick.init_from) == (
        1.0,
        KICKSTART_STEPS,
        "pibt",
        "",
    )
    assert prerequisite(RunSpec("follower-kickstart", "follower", "gru", 2)) is None  # from scratch
    assert algo_label(kick) == "ppo-kickstart"
    assert RunSpec("follower-kickstart", "follower", "empty", 1).algorithm == "EMPTY-follower-kickstart"


def test_a_fine_tuning_run_waits_for_its_imitation_run_and_starts_from_its_evaluated_policy(tmp_path, monkeypatch):
    from srmt import sweep
    from srmt.checkpoint import load_checkpoint
    from srmt.imitation.config import ImitationConfig

    imitate, tune = (RunSpec(r, "follower", "gru", 1) for r in ("imitation-follower", "imitation-follower-ppo"))
    out, work = tmp_path / "out", tmp_path / "work"
    with pytest.raises(ValueError, match=r"^regimes: imitation-follower-ppo-follower-gru-s1 start\(s\) from a run "
                       r"neither finished in .* nor in this sweep \(sweep imitation-follower first\)$"):  # fmt: skip
        sweep.check_prerequisites([tune], out, ordered=True)
    sweep.check_prerequisites([imitate, tune], out, ordered=True)  # the scheduler runs the imitation first
    with pytest.raises(ValueError, match=r"from a run not finished in"):
        sweep.check_prerequisites([imitate, tune], out, ordered=False)
    assert sweep._can_start(imitate, out, [imitate, tune], {}, work)
    assert not sweep._can_start(tune, out, [imitate, tune], {}, work)  # its imitation is still to do
    assert not sweep._can_start(tune, out, [tune], {imitate.name: 0}, work)  # or running
    held = sweep.claim(work, imitate.name)  # or trained by a second sweep on the same work folder
    assert not sweep._can_start(tune, out, [tune], {}, work)
    held.close()
    assert sweep._can_start(tune, out, [tune], {}, work)  # (that sweep stopped: it fails with why)
    with pytest.raises(ValueError, match=r"starts from imitation-follower-follower-gru-s1's policy, and .* not exist"):
        sweep.run_one(tune, work, out, None, 1)

    # The chain on a small task: the two regimes' roles with the Bottleneck's configs.
    small = replace(preset("bottleneck-sparse"), num_envs=16, rollout=16, eval_every=0, threads=1, log_every=1,
                    model=replace(preset("bottleneck-sparse").model, core="gru"))  # fmt: skip
    configs = {"imitation-follower": replace(small, algo="imitation", total_steps=16 * 2 * 16 * 2, epochs=1,
                                             imitation=ImitationConfig(buffer_rounds=2, window=8)),
               "imitation-follower-ppo": replace(small, total_steps=16 * 2 * 16, critic_warmup=1)}  # fmt: skip
    monkeypatch.setattr(sweep, "regime_config", lambda spec, *_: configs[spec.regime])
    monkeypatch.setitem(sweep.TEST_SUITES, "imitation-follower", ("custom", [3]))
    monkeypatch.setitem(sweep.TEST_SUITES, "imitation-follower-ppo", ("custom", [3]))
    sweep.run_one(imitate, work, out, None, 1)
    assert sweep._can_start(tune, out, [tune], {}, work)
    summary = sweep.run_one(tune, work, out, None, 1)
    started = json.loads((work / tune.name / "config.json").read_text())["init_from"]
    assert started == str(out / "best" / f"{imitate.name}.pt")
    assert summary["algorithm"] == "GRU-imitation-follower-ppo" and summary["starts_from"] == imitate.name
    records = load_json(out / "records" / f"{tune.name}.json.gz")
    assert {r["algo"] for r in records} == {"imitation+ppo"}
    assert {r["algo"] for r in load_json(out / "records" / f"{imitate.name}.json.gz")} == {"imitation"}
    shipped = json.loads(load_checkpoint(out / "best" / f"{tune.name}.pt")["config"])
    assert (shipped["algo"], shipped["init_algo"]) == ("ppo", "imitation")


def test_a_run_another_sweep_finished_since_this_one_started_is_not_run_again(tmp_path, monkeypatch):
    """Two sweeps on one --out: the run this one listed as to do at its start but the other finished since
    is skipped when its turn comes (it was run a second time, its test included, 2026-12-24)."""
    from srmt import sweep

    specs = grid(["gru"], ["directional"], [1], ["ours"])
    calls = {"n": 0}

    def finished(out, spec):  # unfinished when the sweep lists its runs, finished from then on
        calls["n"] += 1
        return None if calls["n"] == 1 else {"agent_steps": 1, "train_wall_s": 1.0}

    def no_training(*args, **kwargs):
        raise AssertionError("the finished run was started again")

    monkeypatch.setattr(sweep, "finished", finished)
    monkeypatch.setattr(sweep, "check_prerequisites", lambda *args, **kwargs: None)
    monkeypatch.setattr(sweep, "write_progress", lambda *args, **kwargs: None)
    monkeypatch.setattr(sweep.subprocess, "Popen", no_training)
    assert sweep.run_sweep(specs, tmp_path / "out", tmp_path / "work", jobs=1, total_steps=None, park_every=0) == 0
    assert calls["n"] >= 2
