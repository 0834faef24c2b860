"""The scripted baselines: PIBT's joint moves are conflict-free and it gets through the congestion
that stops shortest-path following."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from srmt.envs.paths import bfs_distances
from srmt.eval.runner import evaluate
from srmt.scripted import PIBT
from srmt.tasks import Case, eval_env


def test_bfs_distances_by_hand():
    free = torch.tensor([[[1, 1, 1], [0, 0, 1], [1, 1, 1]]], dtype=torch.bool)
    d = bfs_distances(free, torch.tensor([6])).reshape(3, 3)  # goal: bottom-left corner
    assert d[2].tolist() == [0, 1, 2] and d[1, 2] == 3 and d[0].tolist() == [6, 5, 4]
    assert int(d[1, 0]) > 1 << 20  # an obstacle


@pytest.mark.parametrize("task, agents", [("lifelong-mazes", 48), ("crowd", 16)])
def test_pibt_never_puts_two_agents_in_one_cell_nor_swaps_them(task, agents):
    length = 0 if task.startswith("lifelong") else 5
    cases = [Case(length, seed, 40, agents, task) for seed in range(4)]
    env = eval_env(cases)
    env.reset()
    planner = PIBT(env, torch.arange(4))
    for _ in range(40):
        before = env.pos.clone()
        actions = planner.actions()
        intended = torch.where(env.active, before + env.moves[actions], before)
        for b in range(env.B):
            live = env.active[b].nonzero().squeeze(1)
            cells = intended[b, live].tolist()
            assert len(set(cells)) == len(cells)  # one agent per cell
            start = dict(zip(before[b, live].tolist(), live.tolist()))
            for i, c in zip(live.tolist(), cells):
                j = start.get(c)
                assert j is None or j == i or intended[b, j] != before[b, i]  # no swaps
        acting = env.active.clone()
        held = torch.zeros_like(acting)  # cells held by an agent at the step's start, per agent's target
        for b in range(env.B):
            held[b] = torch.isin(intended[b], before[b][acting[b]]) & (intended[b] != before[b])
        env.step(actions)
        arrived = env.pos == intended
        if task.startswith("lifelong"):  # soft collisions: nothing ever blocks a conflict-free joint move
            assert bool(arrived[acting].all())
        else:  # block_both holds back an agent that follows another into the cell it leaves, no one else
            assert bool((arrived | held)[acting].all())


def test_pibt_gets_through_congestion_that_stops_path_following():
    crowd = [Case(5, seed, 170, 8, "crowd") for seed in range(3)]
    pibt, following = (evaluate(crowd, scripted=name) for name in ("pibt", "path_following"))
    assert np.mean([r["CSR"] for r in pibt]) > 0.5 > np.mean([r["CSR"] for r in following])
    mazes = [Case(0, seed, 64, 32, "lifelong-mazes") for seed in range(2)]
    pibt, following = (evaluate(mazes, scripted=name) for name in ("pibt", "path_following"))
    assert np.mean([r["avg_throughput"] for r in pibt]) > 3 * np.mean([r["avg_throughput"] for r in following])


@pytest.mark.parametrize("task, agents, cache, random_ties", [
    ("lifelong-mazes", 64, 8192, True), ("lifelong-warehouse", 128, 8192, True), ("crowd", 16, 8192, True),
    ("lifelong-mazes", 64, 100, True), ("lifelong-mazes", 64, 8192, False), ("crowd", 16, 8192, False)])  # fmt: skip
def test_pibt_in_c_makes_the_python_references_decisions(task, agents, cache, random_ties):
    """pibt.c against ``pibt_step`` (Python): the same actions at every step of whole episodes, and the
    environments' random streams left in the same state, on congested lifelong maps and crowded corridors,
    also with a distance-field cache too small for one step's fields (emptied at every step); with ties by
    the move order (``pibt-ordered``) too, which draws nothing after the priorities' tie-breakers."""
    from srmt.scripted import _pibt_library

    if _pibt_library() is None:
        pytest.skip("no C compiler")
    length = 0 if task.startswith("lifelong") else 10
    cases = [Case(length, seed, 60, agents, task) for seed in range(3)]
    envs = [eval_env(cases), eval_env(cases)]
    planners = [PIBT(envs[0], torch.arange(3) + 5, random_ties=random_ties),
                PIBT(envs[1], torch.arange(3) + 5, native=False, random_ties=random_ties)]  # fmt: skip
    started = [rng.bit_generator.state for rng in planners[1].rngs]
    assert planners[0].native is not None and planners[1].native is None
    for planner in planners:
        planner.distances.cache_size = cache
    for env in envs:
        env.reset()
    moved = 0
    for _ in range(60):
        a, b = (p.actions() for p in planners)
        assert torch.equal(a, b)
        moved += int((a > 0).sum())
        for env, actions in zip(envs, (a, b)):
            env.step(actions)
    assert moved > 60 * agents  # the planners moved agents, so equal actions are not two idle policies
    planners[0].sync_rngs()
    assert (planners[0].distances.generation > 10) == (cache == 100)
    for ra, rb, start in zip(planners[0].rngs, planners[1].rngs, started):
        assert ra.bit_generator.state == rb.bit_generator.state
        assert (rb.bit_generator.state == start) == (not random_ties)


def test_distance_fields_in_c_equal_pytorchs_bfs():
    from srmt.scripted import DistanceFields, _pibt_library

    if _pibt_library() is None:
        pytest.skip("no C compiler")
    env = eval_env([Case(0, s, 60, 32, "lifelong-mazes") for s in range(2)])
    env.reset()
    b, n = np.nonzero(np.ones((env.B, env.N), bool))
    goals = env.goal.numpy()[b, n]
    ours = DistanceFields(env, _pibt_library()).get(b, goals)
    reference = DistanceFields(env).get(b, goals)
    assert len(ours) == 64 and all(np.array_equal(x, y) for x, y in zip(ours, reference))
    assert all(0 < int((x < 1 << 30).sum()) < x.size for x in ours)  # reachable cells and blocked ones
