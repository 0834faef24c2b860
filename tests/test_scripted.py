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


def test_pibt_with_preferences_in_c_makes_the_python_references_decisions():
    """The collision shield's PIBT (each agent's own ranking of its moves instead of its distances) in C
    against the Python reference: the same actions at every step under random rankings, conflict-free,
    with nothing drawn from the environments' streams."""
    from srmt.scripted import _pibt_library

    if _pibt_library() is None:
        pytest.skip("no C compiler")
    cases = [Case(0, seed, 60, 64, "lifelong-mazes") for seed in range(3)]
    envs = [eval_env(cases), eval_env(cases)]
    planners = [PIBT(envs[0], torch.arange(3), random_ties=False),
                PIBT(envs[1], torch.arange(3), native=False, random_ties=False)]  # fmt: skip
    started = [rng.bit_generator.state for rng in planners[0].rngs]
    for env in envs:
        env.reset()
    rng = np.random.default_rng(0)
    moved = 0
    for _ in range(60):
        preferences = rng.random((3, 64, 5))
        before = envs[0].pos.clone()
        a, b = (p.actions(preferences) for p in planners)
        assert torch.equal(a, b)
        intended = before + envs[0].moves[a]
        assert all(len(set(row.tolist())) == 64 for row in intended)  # one agent per cell
        moved += int((a > 0).sum())
        for env, actions in zip(envs, (a, b)):
            env.step(actions)
    assert moved > 30 * 64
    planners[0].sync_rngs()
    assert [rng.bit_generator.state for rng in planners[0].rngs] == started


def test_an_unobstructed_agent_takes_its_first_preferred_free_move():
    env = eval_env([Case(0, 0, 20, 1, "lifelong-mazes")])
    env.reset()
    planner = PIBT(env, torch.arange(1), random_ties=False)
    free = env.obstacles[0, : env.cells] == 0
    cell = int(env.pos[0, 0])
    open_moves = [k for k in range(1, 5) if bool(free[cell + int(env.moves[k])])]
    assert open_moves  # a maze cell has a free neighbour
    for want in open_moves:
        preferences = np.ones((1, 1, 5))
        preferences[0, 0, want] = 0.0
        assert int(planner.actions(preferences)[0, 0]) == want
    blocked = [k for k in range(1, 5) if k not in open_moves]
    if blocked:  # a wall ranked first is skipped for the next ranked move: here, staying
        preferences = np.full((1, 1, 5), 2.0)
        preferences[0, 0, blocked[0]], preferences[0, 0, 0] = 0.0, 1.0
        assert int(planner.actions(preferences)[0, 0]) == 0


def test_pibt_follower_takes_the_planners_waypoint_where_nothing_pushes():
    """One agent alone: PIBT-follower's move is the one onto its Follower planner's waypoint at every step."""
    from srmt.eval.runner import scripted_act_fn

    env = eval_env([Case(0, 2, 40, 1, "lifelong-mazes")], observation="follower")
    obs, _ = env.reset()
    act = scripted_act_fn(env, "pibt-follower", torch.arange(1))
    steps = 0
    for step in range(40):
        if bool(env.pos[0, 0] == env.goal[0, 0]):
            env.step(torch.zeros(1, 1, dtype=torch.long))
            continue
        actions, _ = act(obs, None, None, None, step)
        assert int(env.pos[0, 0] + env.moves[actions[0, 0]]) == int(env.planner.waypoint[0, 0])
        obs, *_ = env.step(actions)
        steps += 1
    assert steps > 20


def test_pibt_follower_in_c_makes_the_python_references_decisions():
    """The waypoint-first pass of pibt.c against the Python reference, with ties by the move order and by
    draws (which it still takes for every cell, the waypoint's too)."""
    from srmt.scripted import _pibt_library

    if _pibt_library() is None:
        pytest.skip("no C compiler")
    cases = [Case(0, seed, 40, 64, "lifelong-mazes") for seed in range(2)]
    for random_ties in (False, True):
        envs = [eval_env(cases, observation="follower") for _ in range(2)]
        for env in envs:
            env.reset()
        settings = dict(random_ties=random_ties, follow_planner=True)
        planners = [PIBT(envs[0], torch.arange(2), **settings),
                    PIBT(envs[1], torch.arange(2), native=False, **settings)]  # fmt: skip
        on_waypoint = 0
        for _ in range(40):
            a, b = (p.actions() for p in planners)
            assert torch.equal(a, b)
            on_waypoint += int((envs[0].pos + envs[0].moves[a] == envs[0].planner.waypoint).sum())
            for env, actions in zip(envs, (a, b)):
                env.step(actions)
        assert on_waypoint > 40 * 64 // 2  # most moves follow the planner: the first cells were read


def test_the_shield_carries_out_a_policys_ranking_and_names_its_records():
    """A policy that ranks its moves the same way everywhere, shielded: every step's joint move is PIBT's
    with that ranking as every agent's preferences (greedy), and a lone agent, which nothing pushes, takes
    the action ``policy_act_fn`` samples whenever its cell is free. The records carry ``shield`` and the
    name CORE+CS-PIBT."""
    from srmt.eval.play import run_suite
    from srmt.eval.runner import policy_act_fn, shielded_act_fn
    from srmt.models.config import model_size
    from srmt.models.policy import ActorCritic
    from srmt.training import TrainConfig

    cfg = TrainConfig(model=model_size("follower-lite"))
    policy = ActorCritic(cfg.model)
    bias = torch.tensor([0.0, 1.0, 2.0, 3.0, 9.0])  # right first, then left, down, up, stay
    with torch.no_grad():
        policy.actor.weight.zero_()
        policy.actor.bias.copy_(bias)
    cases = [Case(0, seed, 30, 8, "lifelong-mazes") for seed in range(2)]
    records, results = run_suite(cases, suite="validation-mazes", policy=policy, cfg=cfg, greedy=True,
                                 shield="pibt")  # fmt: skip
    assert {r["algorithm"] for r in records} == {"EMPTY+CS-PIBT"} and {r["shield"] for r in records} == {"pibt"}
    assert len(results) == 2
    envs = [eval_env(cases, observation="follower") for _ in range(2)]
    obs, _ = envs[0].reset()
    envs[1].reset()
    act = shielded_act_fn(policy, envs[0], True, torch.arange(2))
    reference = PIBT(envs[1], torch.arange(2), random_ties=False)
    ranking = (-bias).double().numpy() * np.ones((2, 8, 1))  # (B, N, 5), lower first
    state = policy.initial_state(2, 8)
    reset, active = torch.ones(2, 8, dtype=torch.bool), torch.ones(2, 8, dtype=torch.bool)
    rights = 0
    for step in range(20):
        actions, state = act(obs, state, reset, active, step)
        assert torch.equal(actions, reference.actions(ranking))
        rights += int((actions == 4).sum())
        obs, *_ = envs[0].step(actions)
        envs[1].step(actions)
        reset = torch.zeros_like(reset)
    assert rights > 0  # the ranking's first choice was taken where it could be
    lone = [Case(0, 1, 30, 1, "lifelong-mazes")]
    env = eval_env(lone, observation="follower")
    obs, _ = env.reset()
    with torch.no_grad():
        policy.actor.bias.zero_()  # uniform: every draw differs
    seeds = torch.tensor([7])
    shielded, sampled = shielded_act_fn(policy, env, False, seeds), policy_act_fn(policy, False, seeds)
    state = policy.initial_state(1, 1)
    flags = torch.ones(1, 1, dtype=torch.bool)
    free_draws = 0
    for step in range(30):
        a, _ = shielded(obs, state, flags, flags, step)
        b, _ = sampled(obs, state, flags, flags, step)
        if bool(env.obstacles[0, env.pos[0, 0] + env.moves[b[0, 0]]] == 0):
            assert int(a[0, 0]) == int(b[0, 0])
            free_draws += 1
        obs, *_ = env.step(a)
    assert free_draws > 10
