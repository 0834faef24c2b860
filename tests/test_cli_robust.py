"""Every command meets bad input, signals and resumes with a one-line error (exit 2) or a clean stop,
never a traceback, and never touches files it was not asked to write."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import ROOT, assert_refused, srmt

CHECKPOINT = ROOT / "checkpoints" / "srmt-sparse-seed1.pt"
# 60 updates, a log row every 5 and a checkpoint every 40: short enough to train twice per test
SMOKE = ["train", "--preset", "smoke", "--total-steps", str(64 * 8 * 60), "--log-every", "5",
         "--checkpoint-every", "40"]  # fmt: skip


def record(metrics: dict, length: int = 5, seed: int = 0, algorithm: str = "SRMT") -> dict:
    env = {"map_name": f"bottleneck-L{length}", "corridor_length": length, "seed": seed}
    return {"metrics": metrics, "env_grid_search": env, "algorithm": algorithm, "suite": "custom", "reward": "sparse"}


def setup_files(tmp: Path) -> None:
    (tmp / "a_file").write_text("not a folder")
    (tmp / "empty.json").write_text("[]")
    (tmp / "no_agents.map").write_text("....\n.#..\n....\n")
    (tmp / "pogema.json").write_text(json.dumps([record({"CSR": 1.0, "ISR": 1.0, "ep_length": 9.0}, seed=s)
                                                 for s in range(3)]))  # fmt: skip
    torch.save({"format": "srmt-checkpoint", "version": 1, "config": object}, tmp / "pickled.pt")
    logs_only = tmp / "logs_only"
    logs_only.mkdir()
    (logs_only / "log.jsonl").write_text('{"update": 10, "agent_steps": 5120}\n')


# (arguments, exit code, text the single error line must hold)
ERROR_ROWS = [
    (["train", "--preset", "smoke", "--total-steps", "0", "--out", "r0"], "total_steps: must be at least 1"),
    (["train", "--preset", "smoke", "--total-steps", "-5", "--out", "r1"], "total_steps: must be at least 1"),
    (["train", "--preset", "smoke", "--out", "a_file/run"], "a_file is a file, not a folder"),
    (["train", "--preset", "smoke", "--out", "logs_only"], "holds a run's logs but no checkpoint"),
    (["train", "--out", "logs_only", "--resume"], "no checkpoint in logs_only"),
    (["train", "--preset", "smoke", "--minibatches", "100"], "minibatches: 100 is more than num_envs 64"),
    (["eval", "--checkpoint", str(CHECKPOINT), "--lengths", "5", "--out", "a_file/r.json"], "is a file, not a folder"),
    (["eval", "--checkpoint", "pickled.pt", "--lengths", "5", "--out", "r.json"], "pickled Python objects"),
    (["eval", "--checkpoint", "missing.pt", "--out", "r.json"], "missing.pt does not exist"),
    (["eval", "--scripted", "random", "--lengths", "5,x"], "lengths: expected comma-separated integers"),
    (["eval", "--scripted", "pibt", "--shield", "pibt", "--lengths", "5"], "shield: shields the --checkpoint policies"),
    (
        ["eval", "--checkpoint", str(CHECKPOINT), "--shield", "pibt", "--backend", "pogema", "--lengths", "5"],
        "shield: shields the --checkpoint policies, on the srmt backend",
    ),
    (
        ["train", "--preset", "imitation-lifelong-mazes", "--expert", "pibt-follower", "--out", "r2"],
        "expert: pibt-follower follows Follower's planner",
    ),
    (["report", "empty.json"], "results: no records in empty.json"),
    (["report", "pogema.json", "--out", "a_file/t.md"], "is a file, not a folder"),
    (["report", "pogema.json", "--reward", "dense"], "reward: no records with reward 'dense'; found sparse"),
    (["plot", "empty.json"], "results: no records in empty.json"),
    (["plot", "pogema.json", "--out", "a_file/figs"], "is a file, not a folder"),
    (["render", "--scripted", "random", "--map", "no_agents.map", "--out", "x.svg"], "map: no agents"),
    (["render", "--scripted", "random", "--out", "a_file/x.svg"], "is a file, not a folder"),
    (["render", "--scripted", "random", "--out", "x.png"], "must end in .svg or .gif"),
    (["render", "--scripted", "pibt", "--shield", "pibt", "--out", "x.svg"], "shield: shields a --checkpoint policy"),
    (["render", "--scripted", "random", "--threads", "-1", "--out", "x.svg"], "threads: expected 0"),
    (["analyze-memory", "--checkpoint", str(CHECKPOINT), "--out", "a_file/m"], "is a file, not a folder"),
    (["sweep", "--cores", "srmt,lstm", "--dry-run"], "cores: unknown lstm"),
    (["sweep", "--regimes", "nope", "--dry-run"], "regimes: unknown nope"),
    (["sweep", "--threads", "-1", "--dry-run"], "threads: expected 0 (adapt to the load)"),
    (["bench", "env", "--load", "-1"], "load: expected 0 or more"),
]


@pytest.mark.parametrize("args,message", ERROR_ROWS, ids=[" ".join(r[0][:2]) + f" #{i}" for i, r in
                                                           enumerate(ERROR_ROWS)])  # fmt: skip
def test_bad_input_is_one_line_exit_2_and_changes_nothing(tmp_path, args, message):
    setup_files(tmp_path)
    proc = assert_refused(args, message, tmp_path)
    assert "weights_only=False" not in proc.stderr


def test_help_of_every_command(tmp_path):
    for args in (["--help"], ["train", "--help"], ["eval", "--help"], ["report", "--help"], ["sweep", "--help"]):
        proc = srmt(*args, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    train_help = srmt("train", "--help", cwd=tmp_path).stdout
    assert "(default: None)" not in train_help and "from the preset" in train_help
    cfg = json.loads(srmt("train", "--preset", "bottleneck-sparse", "--print-config", cwd=tmp_path).stdout)
    assert cfg["lr"] == 1e-3 and cfg["num_envs"] == 512


def test_report_and_plot_take_records_without_soc(tmp_path):
    setup_files(tmp_path)
    report = srmt("report", "pogema.json", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    assert "1.00 ± 0.00 | \u2014" in report.stdout  # CSR, ISR, then a dash for the missing SoC
    # a reader that leaves early ends the report quietly, not with an error message
    # (``true`` exits before srmt has started, so srmt's first write meets a closed pipe)
    cut = subprocess.run(f"{sys.executable} -m srmt report pogema.json | true", shell=True, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert cut.stderr == "", cut.stderr
    plot = srmt("plot", "pogema.json", "--out", "figs", cwd=tmp_path)
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "figs" / "fig2_scores_by_reward.png").exists()


def test_force_replaces_a_run_folder_with_logs_only(tmp_path):
    setup_files(tmp_path)
    proc = srmt(*SMOKE, "--total-steps", "5120", "--out", "logs_only", "--force", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    updates = [json.loads(line)["update"] for line in (tmp_path / "logs_only" / "log.jsonl").read_text().splitlines()]
    assert updates == [5, 10]  # the old log line (update 10) is gone, only the new run's rows remain


def tensorboard_steps(tb: Path) -> list[int]:
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    steps = []
    for path in sorted(tb.glob("events.*")):
        for event in EventFileLoader(str(path)).Load():
            if event.summary.value and event.summary.value[0].tag == "charts/lr":
                steps.append(event.step)
    return steps


def assert_logs_consistent(run: Path) -> list[int]:
    updates = [json.loads(line)["update"] for line in (run / "log.jsonl").read_text().splitlines()]
    assert updates == sorted(set(updates)), updates  # each update once, in order
    csv_updates = [int(line.split(",")[0]) for line in (run / "log.csv").read_text().splitlines()[1:]]
    assert csv_updates == updates
    steps = tensorboard_steps(run / "tb")
    assert steps == sorted(set(steps)) and len(steps) == len(updates)
    return updates


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_writes_a_checkpoint_and_resume_continues_with_consistent_logs(tmp_path, signum):
    cmd = [sys.executable, "-m", "srmt", *SMOKE, "--out", "run"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "run" / "log.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and len(log.read_text().splitlines()) >= 3):
        time.sleep(0.2)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err and "--resume" in err.strip().splitlines()[-1]
    ckpts = sorted((tmp_path / "run" / "checkpoints").glob("ckpt_*.pt"))
    assert ckpts, "no checkpoint written at the signal"
    stopped_at = int(ckpts[-1].stem.split("_")[1])
    assert stopped_at % 40 != 0  # written at the signal, not a periodic one
    resumed = srmt("train", "--out", "run", "--resume", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    updates = assert_logs_consistent(tmp_path / "run")
    assert stopped_at in updates and updates[-1] == 60


def test_kill_9_then_resume_drops_the_replayed_rows(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "srmt", *SMOKE, "--total-steps", str(64 * 8 * 100), "--out", "run"],
                            cwd=tmp_path, stderr=subprocess.DEVNULL)  # fmt: skip
    log = tmp_path / "run" / "log.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and len(log.read_text().splitlines()) >= 9):
        time.sleep(0.2)  # past the checkpoint at update 40 and on to ~45
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    logged = [json.loads(line)["update"] for line in log.read_text().splitlines()]
    assert 40 < max(logged) < 100  # killed between a checkpoint and the end
    resumed = srmt("train", "--out", "run", "--resume", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert assert_logs_consistent(tmp_path / "run")[-1] == 100


def test_corrupt_newest_checkpoint_resumes_from_the_previous_one(tmp_path):
    proc = srmt(*SMOKE, "--total-steps", str(64 * 8 * 80), "--out", "run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    first_rows = (tmp_path / "run" / "log.jsonl").read_text().splitlines()
    ckpt_dir = tmp_path / "run" / "checkpoints"
    newest = sorted(ckpt_dir.glob("ckpt_*.pt"))[-1]
    newest.write_bytes(newest.read_bytes()[:100])  # truncated, as by a full disk
    (ckpt_dir / "ckpt_000000000999.tmp").write_bytes(b"half")  # a write a kill interrupted
    resumed = srmt("train", "--out", "run", "--resume", "--total-steps", str(64 * 8 * 100), cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert "warning" in resumed.stderr and "ckpt_000000000080.pt" in resumed.stderr
    assert not list(ckpt_dir.glob("*.tmp"))
    assert (ckpt_dir / "ckpt_000000000080.pt.corrupt").exists()
    assert assert_logs_consistent(tmp_path / "run")[-1] == 100
    rows = (tmp_path / "run" / "log.jsonl").read_text().splitlines()
    # resumed from update 40: its rows up to 40 kept, 45 on trained again (their wall-clock speed differs);
    # a resume from 80 would have kept the first run's rows to 80
    assert rows[:8] == first_rows[:8] and rows[8] != first_rows[8] and json.loads(rows[8])["update"] == 45
