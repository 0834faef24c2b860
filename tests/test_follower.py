"""Follower in our harness: its planner (against the published planner's recorded paths, against the
Python reference, against an independent Dijkstra), its observation, and the published FollowerLite
weights mapped onto our network (against onnxruntime's recorded outputs)."""

from __future__ import annotations

import gzip
import heapq
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ROOT

from srmt.bench import random_run
from srmt.envs import planner as P
from srmt.envs.grid import GridEnv
from srmt.envs.layout import make_layout
from srmt.tasks.lifelong import lifelong_train_env

DATA = Path(__file__).parent / "data"


def _load(name: str) -> dict:
    with gzip.open(DATA / name) as f:
        return json.load(f)


def _random_run(num_envs: int, agents: int, steps: int, seed: int, **kw):
    """Our engine with Follower's observation under seeded random actions (the recording of
    benchmarks/follower_planner_oracle.py is of this run)."""
    env = lifelong_train_env(num_envs, agents=agents, observation="follower", seed=seed, **kw)
    return random_run(env, steps, seed)


def test_planner_paths_are_the_published_planners():
    """Every agent-step of a recorded run: the same path cells in the window and the same waypoint as the
    published C++ planner (learn-to-follow's planner.h, built and fed by the oracle script)."""
    rec = _load("follower_planner.json.gz")
    case = rec["case"]
    for t, env in enumerate(_random_run(**case)):
        lengths = env.planner.path_len.reshape(-1).tolist()
        paths = env.planner.path.reshape(-1, env.planner.L).tolist()
        ours = [p[:n] for p, n in zip(paths, lengths)]
        assert ours == rec["published"]["path"][t], f"step {t}"
        assert env.planner.waypoint.reshape(-1).tolist() == rec["published"]["waypoint"][t], f"step {t}"


@pytest.mark.parametrize("weight", [1.0, 2.5])
def test_c_planner_equals_the_python_reference(weight):
    """Each update of a random run, redone by the Python reference from the state before it; at the
    published congestion weight 1 and at another."""
    if P._library() is None:
        pytest.skip("no C compiler: the planner runs its Python reference")
    env = next(_random_run(2, 12, 0, seed=4))
    pl = env.planner
    pl.dynamic_cost = weight
    keys = ("seen", "h", "h_goal", "path", "path_len", "waypoint")
    gen = torch.Generator().manual_seed(9)
    for _ in range(12):
        before = {k: getattr(pl, k).clone() for k in keys}
        env.step(torch.randint(0, 5, (env.B, env.N), generator=gen))
        got = {k: getattr(pl, k).clone() for k in keys}
        for k, v in before.items():
            getattr(pl, k).copy_(v)
        pl._update_reference(env.pos.clone(), env.goal.clone(), env.active & (env.pos != env.goal))
        for k in ("seen", "h", "h_goal", "path_len", "waypoint"):
            assert torch.equal(getattr(pl, k), got[k]), k
        valid = torch.arange(pl.L) < pl.path_len[..., None]
        assert torch.equal(pl.path[valid], got["path"][valid])


def _dijkstra(free: np.ndarray, cost: np.ndarray, start: int, goal: int, W: int) -> float:
    """Cheapest sum of entered cells' costs, by a textbook Dijkstra (heapq, closed set)."""
    best = {start: 0.0}
    heap, done = [(0.0, start)], set()
    while heap:
        d, x = heapq.heappop(heap)
        if x in done:
            continue
        done.add(x)
        if x == goal:
            return d
        for n in (x + 1, x - 1, x + W, x - W):
            if free[n] and d + cost[n] < best.get(n, np.inf):
                best[n] = d + cost[n]
                heapq.heappush(heap, (best[n], n))
    return np.inf


def test_planner_path_is_cheapest_with_hand_set_penalties():
    """With unit static costs h is the BFS distance, consistent for steps costing 1 + seen >= 1: every
    A* path then costs what an independent Dijkstra finds, over random maps and hand-set seen counts."""
    rng = np.random.default_rng(0)
    for trial in range(40):
        h, w = rng.integers(4, 9, size=2)
        obst = np.ones((h + 2, w + 2))
        obst[1:-1, 1:-1] = rng.random((h, w)) < 0.25
        W = w + 2
        flat = obst.reshape(-1)
        free_cells = np.flatnonzero(flat == 0)
        if len(free_cells) < 2:
            continue
        start, goal = rng.choice(free_cells, size=2, replace=False)
        seen = np.zeros(flat.size, dtype=np.float32)
        seen[free_cells] = rng.integers(0, 4, size=len(free_cells))
        cost = (1.0 + seen).astype(np.float32)
        hv = P.reference_goal_distances(flat, np.ones_like(cost), int(goal), W, static_cost=False)
        path = P.reference_astar(flat, cost, hv, int(start), int(goal), W)
        want = _dijkstra(flat == 0, cost, int(start), int(goal), W)
        if not np.isfinite(want):
            assert path == [], trial
            continue
        assert path[0] == start and path[-1] == goal
        assert all(abs(a - b) in (1, W) for a, b in zip(path, path[1:])), "not a path of moves"
        assert sum(float(cost[x]) for x in path[1:]) == pytest.approx(want), trial


def test_static_penalties_of_a_corridor():
    """A 1 x 3 corridor: the ends have mean distance 1.5, the middle 1, so penalties 1, 1.5, 1; C and
    the reference agree."""
    lay = make_layout(np.zeros((1, 3), dtype=bool), np.array([[0, 0]]), np.array([[[0, 2]]]), 10)
    env = GridEnv([lay], obs_radius=2, collision_system="soft", on_target="restart", observation="follower-r5")
    env.reset(seed=0)
    r, W = env.r, env.W
    cells = [r * W + r + k for k in range(3)]
    assert env.planner.penalty[0, cells].tolist() == [1.0, 1.5, 1.0]
    obst = env.obstacles[0, : env.cells].reshape(env.H, env.W).numpy()
    ref = P.reference_static_penalty(obst, r, 1, 3)
    np.testing.assert_array_equal(ref, env.planner.penalty[0].numpy())


def test_follower_observation_marks_the_path_and_the_agents():
    env = next(_random_run(1, 8, 0, seed=2))
    obs = env.observe()
    assert obs.shape == (1, 8, 2, 7, 7)
    pl = env.planner
    for n in range(8):
        ch = obs[0, n, 0]
        assert ch[3, 3] == 1.0  # the path starts at the agent
        marked = {tuple(x) for x in (ch == 1).nonzero().tolist()}
        W, p = env.W, int(env.pos[0, n])
        want = set()
        for x in pl.path[0, n, : int(pl.path_len[0, n])].tolist():
            dr, dc = x // W - p // W, x % W - p % W
            if abs(dr) <= 3 and abs(dc) <= 3:
                want.add((dr + 3, dc + 3))
        assert marked == want
        assert obs[0, n, 1, 3, 3] == 1.0  # the agent itself on the board
    assert set(obs.unique().tolist()) <= {-1.0, 0.0, 1.0}


def test_follower_reward_pays_for_the_previous_waypoint():
    """+0.01 exactly for the agents that now stand where their previous plan's second cell was."""
    run = _random_run(2, 16, 6, seed=5, reward="follower")
    env = next(run)
    gen = torch.Generator().manual_seed(1)
    for _ in range(6):
        way = env.planner.waypoint.clone()
        _, reward, *_ = env.step(torch.randint(0, 5, (env.B, env.N), generator=gen))
        want = torch.where(env.pos == way, 0.01, 0.0)
        torch.testing.assert_close(reward, want)


def test_follower_lite_onnx_equals_the_mapped_network():
    """The published ONNX graph's outputs (recorded with onnxruntime) from our network with its weights."""
    from srmt.follower_lite import follower_lite_state_dict, read_onnx_weights
    from srmt.models.config import model_size
    from srmt.models.policy import ActorCritic

    pytest.importorskip("onnx")
    rec = _load("follower_lite_onnx.json.gz")
    net = ActorCritic(model_size("follower-lite"))
    net.load_state_dict(follower_lite_state_dict(read_onnx_weights(ROOT / "checkpoints/follower-lite.onnx")))
    obs = torch.tensor(rec["obs"], dtype=torch.float32)[None]  # (1, M, 2, 7, 7)
    state = net.initial_state(1, obs.shape[1])
    flags = torch.ones(1, obs.shape[1], dtype=torch.bool)
    logits, value, _ = net(obs, state, flags, flags)
    torch.testing.assert_close(logits[0], torch.tensor(rec["action_logits"]), atol=2e-5, rtol=1e-5)
    torch.testing.assert_close(value[0], torch.tensor(rec["values"]), atol=2e-5, rtol=1e-5)
    # the shipped checkpoint holds exactly these weights
    from srmt.checkpoint import load_checkpoint

    shipped = load_checkpoint(ROOT / "checkpoints/follower-lite-published.pt")["model"]
    for k, v in net.state_dict().items():
        assert torch.equal(shipped[k], v), k


def test_follower_observation_replays_identically_in_pogema():
    """FollowerLite's episodes on lifelong cases: our engine and real pogema (the mirror's planner fed by
    pogema's grid) score the same throughput under the same sampled actions."""
    pytest.importorskip("pogema")
    from srmt.checkpoint import load_checkpoint
    from srmt.eval.runner import evaluate, evaluate_in_pogema
    from srmt.tasks import Case
    from srmt.training import policy_from_checkpoint

    policy, _ = policy_from_checkpoint(load_checkpoint(ROOT / "checkpoints/follower-lite-published.pt"))
    for case in (Case(0, 3, 48, 16, "lifelong-mazes"), Case(0, 2, 40, 32, "lifelong-warehouse")):
        ours, theirs = evaluate([case], policy)[0], evaluate_in_pogema([case], policy)[0]
        assert ours["avg_throughput"] > 0
        assert ours["avg_throughput"] == pytest.approx(theirs["avg_throughput"])


@pytest.mark.parametrize(
    "model, message",
    [
        (dict(observation="follower", obs_radius=3, obs_channels=2), "is for the lifelong tasks"),
        (dict(observation="follower", obs_radius=5, obs_channels=2), "observes radius 3"),
        (dict(observation="follower", obs_radius=3, obs_channels=3), "has 2 channels"),
        (dict(observation="nope"), "unknown value 'nope'"),
    ],
)
def test_check_observation_refuses_what_a_network_cannot_see(model, message):
    from srmt.models.config import ModelConfig
    from srmt.tasks import check_observation

    task = "bottleneck" if "lifelong" in message else "lifelong-mazes"
    with pytest.raises(ValueError, match=message):
        check_observation(task, ModelConfig(**model))


def test_follower_lite_preset_trains_and_its_checkpoint_plays_with_its_observation(tmp_path):
    """A few PPO updates of FollowerLite's network on Follower's observation; the checkpoint then evaluates
    with that observation (not the default srmt one) and its records say so."""
    from dataclasses import replace

    from srmt.checkpoint import list_checkpoints, load_checkpoint
    from srmt.config import preset
    from srmt.eval.runner import evaluate
    from srmt.tasks import Case
    from srmt.training import policy_from_checkpoint, train

    cfg = replace(preset("follower-lite"), num_envs=2, agents=8, total_steps=2 * 8 * 8 * 3, eval_every=0, threads=1,
                  checkpoint_every=1)  # fmt: skip
    train(cfg, tmp_path / "run", progress=False)
    ckpt = load_checkpoint(list_checkpoints(tmp_path / "run" / "checkpoints")[-1])
    policy, saved = policy_from_checkpoint(ckpt)
    assert saved.model.observation == "follower" and ckpt["agent_steps"] >= cfg.total_steps
    # a 2-channel radius-3 network: it plays only if the engine shows it the follower observation
    # (the default srmt one has 3 channels at radius 5 and would not fit its first convolution)
    result = evaluate([Case(0, 1, 16, 8, "lifelong-mazes")], policy)[0]
    assert set(result) == {"avg_throughput"}


def test_one_observation_flag_switches_a_presets_network_to_it():
    from srmt.cli import build_parser
    from srmt.config import config_from_args, preset

    def parsed(*flags):
        return config_from_args(preset("lifelong-mazes-small"), build_parser().parse_args(["train", *flags]))

    cfg = parsed("--observation", "follower")
    assert (cfg.model.observation, cfg.model.obs_radius, cfg.model.obs_channels) == ("follower", 3, 2)
    cfg = parsed("--observation", "follower-r5")
    assert (cfg.model.obs_radius, cfg.model.obs_channels) == (5, 2)
    assert parsed("--observation", "follower", "--obs-radius", "4").model.obs_radius == 4  # given: kept
    assert parsed().model == preset("lifelong-mazes-small").model
