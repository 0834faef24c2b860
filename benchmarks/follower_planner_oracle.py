"""Checks srmt's Follower planner against the published one and records the reference the tests replay.

The published planner (``follower_cpp/planner.h`` of AIRI-Institute/learn-to-follow) is built from a
checkout of that repository with pybind11 in a scratch directory (nothing of it enters srmt), then fed,
agent by agent and step by step, what the published wrapper (``follower/planning.py``) feeds it: the
canvas obstacles, the agent's window of POGEMA's agent board with its own cell cleared, its position and
goal. Its paths are compared with ``FollowerPlanner``'s on the same engine run.

    python benchmarks/follower_planner_oracle.py LEARN_TO_FOLLOW_CHECKOUT [--record tests/data/follower_planner.json.gz]

needs g++, Python headers and ``pip install pybind11``.
"""

from __future__ import annotations

import argparse
import gzip
import importlib
import json
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import numpy as np

from srmt.bench import random_run
from srmt.envs.planner import window_prefix
from srmt.tasks.lifelong import lifelong_train_env

CASE = dict(num_envs=3, agents=48, steps=64, seed=7)


def build_published(checkout: Path, where: Path):
    import pybind11

    header = (checkout / "follower_cpp/planner.h").read_text()
    binding = (checkout / "follower_cpp/planner.cpp").read_text().split("<%")[0]
    (where / "planner.h").write_text(header)
    (where / "planner.cpp").write_text(binding)
    target = where / f"planner{sysconfig.get_config_var('EXT_SUFFIX')}"
    subprocess.run(["g++", "-O2", "-std=c++17", "-shared", "-fPIC", f"-I{pybind11.get_include()}",
                    f"-I{sysconfig.get_paths()['include']}", str(where / "planner.cpp"), "-o", str(target)],
                   check=True)  # fmt: skip
    sys.path.insert(0, str(where))
    return importlib.import_module("planner").planner


def engine_run(num_envs: int, agents: int, steps: int, seed: int):
    """Our engine with the planner under seeded random actions (the run the test replays)."""
    env = lifelong_train_env(num_envs, agents=agents, observation="follower", seed=seed)
    return random_run(env, steps, seed)


def compare(published, record: Path | None) -> None:
    W = None
    planners = None
    mismatches = total = 0
    ours = {"waypoint": [], "path": []}
    for t, env in enumerate(engine_run(**CASE)):
        W, r = env.W, env.r
        if t == 0:
            planners = []
            for b in range(env.B):
                # POGEMA's grid: the map and its border, which our canvas holds at its top left
                h, w = (s + 2 * r for s in env.layouts[b].shape)
                grid = env.obstacles[b, : env.cells].reshape(env.H, env.W)[:h, :w].int().tolist()
                pen = published(grid, True, True, True).precompute_penalty_matrix(r)
                ours_pen = env.planner.penalty[b].reshape(env.H, env.W)[:h, :w].numpy()
                ok = np.array_equal(np.array(pen, dtype=np.float32), ours_pen)
                print(f"env {b}: static penalties {'equal' if ok else 'DIFFER'}")
                row = []
                for _ in range(env.N):
                    p = published(grid, True, True, True)
                    p.set_abs_start((0, 0))
                    p.set_penalties(pen)
                    row.append(p)
                planners.append(row)
        board = env.board[:, : env.cells].reshape(env.B, env.H, env.W).double().numpy()
        step_way, step_path = [], []
        for b in range(env.B):
            for n in range(env.N):
                pos, goal = int(env.pos[b, n]), int(env.goal[b, n])
                pr, pc, gr, gc = pos // W, pos % W, goal // W, goal % W
                p = planners[b][n]
                if pos != goal:
                    window = board[b, pr - r : pr + r + 1, pc - r : pc + r + 1].copy()
                    window[r, r] = 0.0
                    p.update_occupations(window, (pr - r, pc - r), (gr, gc))
                    p.update_path((pr, pc), (gr, gc))
                full = [i * W + j for i, j in p.get_path()]  # (row, col) of the crop = of our canvas
                theirs_way = full[1] if len(full) > 1 else goal
                theirs = window_prefix(full, full[0] if full else pos, r, W)
                mine = env.planner.path[b, n, : int(env.planner.path_len[b, n])].tolist()
                total += 1
                if theirs != mine or theirs_way != int(env.planner.waypoint[b, n]):
                    mismatches += 1
                step_way.append(theirs_way)
                step_path.append(theirs)
        ours["waypoint"].append(step_way)
        ours["path"].append(step_path)
    print(f"{CASE}: {total - mismatches}/{total} agent-steps with the published planner's path and waypoint")
    if record is not None:
        record.parent.mkdir(parents=True, exist_ok=True)
        with gzip.GzipFile(record, "wb", mtime=0) as f:
            f.write(json.dumps({"case": CASE, "published": ours}).encode())
        print(f"recorded {record}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkout", type=Path, help="a checkout of AIRI-Institute/learn-to-follow")
    ap.add_argument("--record", type=Path, help="write the published planner's paths here (test data)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        compare(build_published(args.checkout, Path(tmp)), args.record)


if __name__ == "__main__":
    main()
