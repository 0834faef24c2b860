"""Crowded bottlenecks: valid, deterministic instances, and mixed crowd sizes in one padded batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from srmt.envs import GridEnv
from srmt.eval.results import make_record
from srmt.tasks import ENGINE_SETTINGS, MAP_SETS, crowd_train_env
from srmt.tasks.crowd import CROWD_TEST_AGENTS, crowd_episode_steps, crowd_layout, crowd_obstacles, room_rows


def reachable(obstacles: np.ndarray, start) -> set:
    from collections import deque

    seen, queue = {tuple(start)}, deque([tuple(start)])
    while queue:
        r, c = queue.popleft()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            inside = 0 <= nr < obstacles.shape[0] and 0 <= nc < obstacles.shape[1]
            if inside and not obstacles[nr, nc] and (nr, nc) not in seen:
                seen.add((nr, nc))
                queue.append((nr, nc))
    return seen


@pytest.mark.parametrize("agents", CROWD_TEST_AGENTS)
@pytest.mark.parametrize("length", [1, 5, 50])
def test_instances_are_valid(agents, length):
    R = room_rows(agents)
    for seed in range(10):
        lay = crowd_layout(length, agents, seed)
        starts, goals = lay.starts, lay.goals[:, 0]
        assert len({tuple(p) for p in starts}) == agents and len({tuple(g) for g in goals}) == agents
        top = starts[:, 0] < R
        assert top.sum() == agents // 2 and bool(top[: agents // 2].all())  # half per room, agents 0.. on top
        goal_top = goals[:, 0] < R
        assert bool((goal_top != top).all())  # every goal in the other room
        assert not lay.obstacles[starts[:, 0], starts[:, 1]].any()
        free = reachable(lay.obstacles, starts[0])
        assert all(tuple(g) in free for g in goals) and all(tuple(p) in free for p in starts)
        assert lay.max_episode_steps == 2 * length + 100 + 10 * (agents - 2)


def test_instances_are_deterministic_per_seed():
    a, b, c = crowd_layout(10, 8, 3), crowd_layout(10, 8, 3), crowd_layout(10, 8, 4)
    assert np.array_equal(a.starts, b.starts) and np.array_equal(a.goals, b.goals)
    assert not (np.array_equal(a.starts, c.starts) and np.array_equal(a.goals, c.goals))
    assert crowd_obstacles(7, 16).shape == (7 + 8, 9) and crowd_episode_steps(5, 2) == 110


def test_bad_crowd_sizes_are_refused():
    for agents in (0, 3, 18):
        with pytest.raises(ValueError, match="agents: an even number from 2 to 16"):
            crowd_layout(5, agents, 0)


def test_mixed_crowd_sizes_step_like_separate_batches():
    layouts = [crowd_layout(L, n, s) for L, n, s in ((5, 2, 0), (12, 6, 1), (3, 8, 2), (20, 4, 3))]
    mixed = GridEnv(layouts, observation="srmt", auto_reset=False, **ENGINE_SETTINGS)
    alone = [GridEnv([lay], observation="srmt", auto_reset=False, **ENGINE_SETTINGS) for lay in layouts]
    obs_m, _ = mixed.reset()
    for env in alone:
        env.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(40):
        actions = torch.randint(0, 5, (mixed.B, mixed.N), generator=g)
        obs_m, rew_m, term_m, _, _ = mixed.step(actions)
        for b, env in enumerate(alone):
            n = env.N
            obs, rew, term, _, _ = env.step(actions[b : b + 1, :n])
            rows, cols = mixed.rowcol(mixed.pos[b, :n])  # map coordinates: the canvases differ in size
            assert torch.equal(torch.stack(env.rowcol(env.pos[0])), torch.stack([rows, cols]))
            assert torch.equal(rew[0], rew_m[b, :n]) and torch.equal(term[0], term_m[b, :n])
            assert torch.equal(obs[0], obs_m[b, :n])
            assert torch.equal(env.active[0], mixed.active[b, :n]) and not mixed.active[b, n:].any()


def test_training_batch_mixes_sizes_and_records_name_them():
    env = crowd_train_env(8, seed=1)
    env.reset(seed=1)
    assert env.exists.sum(1).tolist() == [2, 4, 6, 8, 2, 4, 6, 8]
    cases = MAP_SETS["crowd-test"].cases()
    assert len(cases) == 6 * 4 * 10 and {c.agents for c in cases} == set(CROWD_TEST_AGENTS)
    rec = make_record({"CSR": 1.0}, 5, 0, agents=12, task="crowd")
    assert rec["env_grid_search"] == {"map_name": "crowd-N12-L5", "corridor_length": 5, "num_agents": 12, "seed": 0}


def test_crowd_preset_trains_and_evaluates_on_its_training_maps(tmp_path):
    from dataclasses import replace

    from srmt.config import preset
    from srmt.runlog import read_log
    from srmt.training import make_run

    cfg = replace(preset("crowd-sparse"), num_envs=8, minibatches=2, total_steps=8 * 5 * 8 * 2, eval_every=2,
                  eval_seeds=1, threads=1)  # fmt: skip
    trainer = make_run(cfg, tmp_path / "run", progress=False)
    assert trainer.steps_per_update == 8 * (2 + 4 + 6 + 8) // 4 * 8  # agents counted over the mixed batch
    trainer.run()
    evals = [r for r in read_log(tmp_path / "run") if "charts/eval_CSR" in r]
    assert evals and 0.0 <= evals[-1]["charts/eval_CSR"] <= 1.0
