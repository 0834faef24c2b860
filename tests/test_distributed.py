"""Data-parallel training and sharded evaluation under torchrun (2 CPU processes, gloo)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from srmt import distributed
from srmt.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "srmt"]
ONE = [sys.executable, "-m", "srmt"]
# A small Bottleneck run: 32 environments (16 per process) in 4 minibatches, KL-adaptive lr, raw advantages.
BOTTLENECK = ["train", "--preset", "bottleneck-sparse", "--num-envs", "32", "--total-steps", str(32 * 2 * 8 * 6),
              "--eval-every", "0", "--log-every", "1"]  # fmt: skip
# The smoke preset: 2 epochs, normalised advantages (their mean and spread taken over both processes).
SMOKE = ["train", "--preset", "smoke", "--total-steps", str(64 * 8 * 12), "--log-every", "1"]


def run(cmd, cwd, timeout=300):
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def losses(folder: Path) -> list[list[float]]:
    rows = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    return [[r["losses/policy"], r["losses/value"], r["losses/kl"], r["charts/lr"]] for r in rows]


@pytest.mark.parametrize("args", [SMOKE, BOTTLENECK], ids=["smoke", "bottleneck"])
def test_two_processes_train_like_one_process_on_the_union_batch(tmp_path, args):
    one = run([*ONE, *args, "--out", "one"], tmp_path)
    two = run([*TORCHRUN, *args, "--out", "two"], tmp_path)
    assert one.returncode == 0, one.stderr
    assert two.returncode == 0, two.stderr[-3000:]
    a, b = load_checkpoint(tmp_path / "one"), load_checkpoint(tmp_path / "two")
    assert a["update"] == b["update"] and a["agent_steps"] == b["agent_steps"]
    for key in a["model"]:
        torch.testing.assert_close(b["model"][key], a["model"][key], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(torch.tensor(losses(tmp_path / "two")), torch.tensor(losses(tmp_path / "one")),
                               atol=1e-4, rtol=1e-3)  # fmt: skip


def test_sharded_evaluation_writes_the_one_process_records(tmp_path):
    args = ["eval", "--checkpoint", str(ROOT / "checkpoints" / "srmt-sparse-seed1.pt"), "--lengths", "3,5,20"]
    one = run([*ONE, *args, "--out", "one.json"], tmp_path)
    two = run([*TORCHRUN, *args, "--out", "two.json"], tmp_path)
    assert one.returncode == 0 and two.returncode == 0, two.stderr[-3000:]
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("one.json", "two.json"))
    assert len(a) == 30 and a == b


def test_killed_distributed_run_resumes_from_its_checkpoint(tmp_path):
    cmd = [*TORCHRUN, "train", "--preset", "smoke", "--out", "run", "--total-steps", str(64 * 8 * 60),
           "--log-every", "5", "--checkpoint-every", "40"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=tmp_path, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    log = tmp_path / "run" / "log.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and len(log.read_text().splitlines()) >= 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)  # torchrun passes it on to both processes
    _, err = proc.communicate(timeout=120)
    assert "srmt: stopped by SIGTERM" in err and "torchrun --nproc-per-node 2 srmt train --out run --resume" in err
    stopped = load_checkpoint(tmp_path / "run")["update"]
    assert stopped % 40 != 0  # written at the signal, not a periodic one
    resumed = run([*TORCHRUN, "train", "--out", "run", "--resume"], tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    updates = [json.loads(line)["update"] for line in log.read_text().splitlines()]
    assert updates == sorted(set(updates)) and stopped in updates and updates[-1] == 60


def _diverging_worker(rank: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2")
    ctx = distributed.from_environment()
    distributed.init(ctx, torch.device("cpu"))
    params = [torch.nn.Parameter(torch.ones(3))]
    distributed.check_in_sync(params, ctx)  # equal: passes
    params[0].data[1] += rank * 1e-7
    try:
        distributed.check_in_sync(params, ctx)
        Path(out, f"{rank}.txt").write_text("in sync")
    except RuntimeError as err:
        Path(out, f"{rank}.txt").write_text(str(err))
    distributed.shutdown(ctx)


def test_weights_that_differ_between_processes_are_caught(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_diverging_worker, args=(port, str(tmp_path)), nprocs=2)
    for rank in (0, 1):
        assert "weights differ" in (tmp_path / f"{rank}.txt").read_text()
