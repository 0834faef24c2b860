"""The Bottleneck task: maps, instances, the SRMT observation, the five rewards, shortest paths."""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np
import pytest
import torch

from srmt.config import preset
from srmt.envs import GridEnv, make_layout
from srmt.envs.paths import bfs_next
from srmt.scripted import path_following_actions
from srmt.tasks import (
    MAP_SETS,
    TEST_LENGTHS,
    TRAIN_LENGTHS,
    Case,
    bottleneck_train_env,
    eval_env,
    map_set,
)
from srmt.tasks.bottleneck import bottleneck_ascii, bottleneck_obstacles, bottleneck_starts_goals

STAY, UP, DOWN, LEFT, RIGHT = range(5)

# The reference's instances: (a0 start, a1 start, a0 goal, a1 goal) per test seed, rows relative to L where marked.
SPEC_TABLE = {
    0: ((1, 5), ("L+3", 2), ("L+2", 0), (0, 0)),
    1: ((0, 4), ("L+3", 8), ("L+2", 1), (1, 8)),
    2: ((1, 2), ("L+2", 2), ("L+2", 7), (0, 0)),
    3: ((1, 0), ("L+2", 2), ("L+2", 7), (1, 5)),
    4: ((1, 8), ("L+3", 4), ("L+3", 8), (1, 0)),
    5: ((1, 7), ("L+2", 7), ("L+2", 4), (1, 2)),
    6: ((0, 4), ("L+3", 3), ("L+3", 3), (1, 3)),
    7: ((1, 5), ("L+3", 8), ("L+3", 6), (1, 2)),
    8: ((1, 2), ("L+2", 8), ("L+2", 2), (1, 7)),
    9: ((0, 7), ("L+3", 2), ("L+2", 5), (1, 6)),
}


def _cell(spec, L):
    row, col = spec
    if isinstance(row, str):
        row = L + int(row.split("+")[1])
    return (row, col)


@pytest.mark.parametrize("L", [3, 20, 1000])
def test_test_seed_instances_equal_the_spec_table(L):
    for seed, (a0, a1, g0, g1) in SPEC_TABLE.items():
        starts, goals = bottleneck_starts_goals(L, seed)
        assert [tuple(c) for c in starts] == [_cell(a0, L), _cell(a1, L)], f"starts, seed {seed}"
        assert [tuple(c) for c in goals] == [_cell(g0, L), _cell(g1, L)], f"goals, seed {seed}"


def test_bottleneck_map_shape():
    assert bottleneck_ascii(2) == "\n".join(
        [".........", ".........", "####.####", "####.####", ".........", "........."]
    )
    assert bottleneck_obstacles(1000).shape == (1004, 9)


@pytest.mark.parametrize("L", [0, -3, 2.5])
def test_bad_corridor_length(L):
    with pytest.raises(ValueError, match="length: the corridor length must be an integer >= 1"):
        bottleneck_obstacles(L)


def test_map_sets():
    assert len(MAP_SETS["bottleneck-train"].lengths) == 16 and TRAIN_LENGTHS[-1] == 27
    assert len(TEST_LENGTHS) == 58 and TEST_LENGTHS[-1] == 1000
    assert map_set("bottleneck-test").episode_steps(1000) == 2100
    assert map_set("bottleneck-train").episode_steps(5) == 512
    assert len(MAP_SETS["bottleneck-quick"].lengths) == 5
    with pytest.raises(ValueError, match="valid: bottleneck-test, bottleneck-train, bottleneck-quick"):
        map_set("maze")


def test_fresh_instances_change_every_episode_fixed_do_not():
    for instances, expect_change in (("fresh", True), ("fixed", False)):
        env = bottleneck_train_env(2, instances=instances, episode_steps=3, lengths=(3,))
        env.reset(seed=1)
        starts = set()
        for _ in range(12):
            env.step(torch.zeros(2, 2, dtype=torch.long))
            if int(env.t[0]) == 0:
                starts.add(tuple(env.pos[0].tolist()))
        assert (len(starts) > 1) == expect_change, instances


def test_instances_per_map_repeat_fixed_instances_across_environments():
    def instances(env) -> list[tuple]:
        env.reset(seed=1)
        return [(tuple(env.pos[b].tolist()), tuple(env.goal[b].tolist())) for b in range(env.B)]

    lengths = (3, 5)
    pooled = instances(bottleneck_train_env(40, instances="fixed", lengths=lengths, instances_per_map=4))
    for m in range(len(lengths)):  # environment g runs map g % 2: 20 environments, 4 instances among them
        assert len(set(pooled[m::2])) == 4
        assert pooled[m::2][:4] == pooled[m::2][4:8]  # the k-th of its map: g // 2 % 4
    own = instances(bottleneck_train_env(40, instances="fixed", lengths=lengths))
    assert len(set(own[0::2])) > 4  # without a pool each environment draws its own
    # a process's slice holds the same instances as the one-process run's environments
    part = instances(bottleneck_train_env(10, instances="fixed", lengths=lengths, instances_per_map=4, env_offset=10,
                                          total_envs=40))  # fmt: skip
    assert part == pooled[10:20]
    with pytest.raises(ValueError, match="instances_per_map: 4 needs instances fixed"):
        replace(preset("bottleneck-sparse"), instances_per_map=4).validate()
    with pytest.raises(ValueError, match="only the Bottleneck"):
        replace(preset("crowd-sparse"), instances="fixed", instances_per_map=4).validate()


# ------------------------------------------------------------------------------------------
# Shortest paths


def brute_force_distances(free: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    h, w = free.shape
    dist = np.full((h, w), -1)
    dist[goal] = 0
    q = deque([goal])
    while q:
        r, c = q.popleft()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < h and 0 <= nc < w and free[nr, nc] and dist[nr, nc] < 0:
                dist[nr, nc] = dist[r, c] + 1
                q.append((nr, nc))
    return dist


def test_bfs_next_steps_along_shortest_paths_with_documented_tie_break():
    rng = np.random.default_rng(0)
    for _ in range(20):
        h, w = (int(v) for v in rng.integers(3, 15, size=2))
        free = rng.random((h, w)) > 0.3
        goal = tuple(int(v) for v in np.argwhere(free)[rng.integers(free.sum())])
        nxt = bfs_next(torch.from_numpy(free)[None], torch.tensor([goal[0] * w + goal[1]]))[0].numpy()
        dist = brute_force_distances(free, goal)
        for r in range(h):
            for c in range(w):
                n = nxt[r * w + c]
                if not free[r, c] or dist[r, c] <= 0:
                    assert n == r * w + c
                    continue
                first = next(
                    (nr, nc)
                    for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1))
                    if 0 <= nr < h and 0 <= nc < w and dist[nr, nc] == dist[r, c] - 1
                )
                assert divmod(int(n), w) == first


# ------------------------------------------------------------------------------------------
# SRMT observation


def srmt_env(grid: str, r: int = 2, reward: str = "sparse", on_target: str = "finish") -> GridEnv:
    env = GridEnv([make_layout(grid, max_episode_steps=50)], obs_radius=r, observation="srmt", reward=reward,
                  collision_system="block_both", on_target=on_target)  # fmt: skip
    env.reset()
    return env


def test_srmt_observation_cell_by_cell_at_a_corner():
    #   0123
    # 0 a..#
    # 1 .#.B
    # 2 ..Ab
    env = srmt_env("a..#\n.#.B\n..Ab", r=2)
    obs = env.observe()[0]
    # Agent a at (0, 0); window rows/cols -2..2. Row/col 0 of the window: beyond the ring (free);
    # row/col 1: the ring. a's path to A (2, 2): down to (1, 0), (2, 0), then right (2, 1), (2, 2):
    # the window holds (0,0), (1,0), (2,0) and (2,1), (2,2).
    expected0 = np.array(
        [
            [0, 0, 0, 0, 0],
            [0, -1, -1, -1, -1],
            [0, -1, 1, 0, 0],
            [0, -1, 1, -1, 0],
            [0, -1, 1, 1, 1],
        ],
        dtype=np.float32,
    )
    np.testing.assert_array_equal(obs[0, 0].numpy(), expected0)
    assert obs[0, 1].nonzero().tolist() == [[2, 2]]  # only a itself; b at (2, 3) is outside
    assert obs[0, 2].sum() == 0  # b's goal (1, 3) is outside a's window
    # Agent b at (2, 3), goal B (1, 3): path is (2,3) -> (1,3). a's goal A (2, 2) is to b's left.
    # b's window: map rows 0..2 then the ring and beyond; map cols 1..3 then the ring and beyond.
    expected1 = np.array(
        [
            [0, 0, -1, -1, 0],
            [-1, 0, 1, -1, 0],
            [0, 0, 1, -1, 0],
            [-1, -1, -1, -1, 0],
            [0, 0, 0, 0, 0],
        ],
        dtype=np.float32,
    )
    np.testing.assert_array_equal(obs[1, 0].numpy(), expected1)
    assert obs[1, 2].nonzero().tolist() == [[2, 1]]
    assert obs[1, 1].nonzero().tolist() == [[2, 2]]


def test_srmt_path_stops_where_it_leaves_the_window():
    env = srmt_env("a.......A", r=1)
    obs = env.observe()[0, 0, 0]
    np.testing.assert_array_equal(obs[1].numpy(), [-1, 1, 1])


# ------------------------------------------------------------------------------------------
# Rewards: one hand-built episode per variant.


@pytest.mark.parametrize(
    "reward,along,off,stay,blocked,arrive",
    [
        ("sparse", 0.0, 0.0, 0.0, 0.0, 1.0),
        ("directional", 0.005, 0.0, 0.0, 0.0, 1.0),
        ("directional_negative", -0.005, -0.01, -0.01, -0.01, 1.0),
        ("moving_negative", -0.01, -0.01, -0.005, -0.01, 1.0),
        ("dense", -0.01, -0.01, -0.01, -0.01, 1.0),
    ],
)
def test_reward_variants_on_a_hand_built_episode(reward, along, off, stay, blocked, arrive):
    env = srmt_env("a..A\n....", r=1, reward=reward)

    def step(action):
        return float(env.step(torch.tensor([[action]]))[1][0, 0])

    # a at (0, 0), goal (0, 3); ties are broken up, down, left, right.
    assert step(DOWN) == pytest.approx(off)  # the path runs right along row 0
    assert step(RIGHT) == pytest.approx(off)  # from (1, 0) the path's next cell is (0, 0)
    assert step(STAY) == pytest.approx(stay)
    assert step(DOWN) == pytest.approx(blocked)  # into the ring below the map: a blocked move
    assert step(UP) == pytest.approx(along)  # (1, 1) -> (0, 1)
    assert step(RIGHT) == pytest.approx(along)
    assert step(RIGHT) == pytest.approx(arrive)


def test_finished_agent_gets_no_shaping():
    env = srmt_env("aA\nb.\n.B", r=1, reward="dense")
    _, rew, *_ = env.step(torch.tensor([[RIGHT, STAY]]))
    assert rew[0].tolist() == pytest.approx([1.0, -0.01])
    _, rew, *_ = env.step(torch.tensor([[RIGHT, STAY]]))
    assert rew[0].tolist() == pytest.approx([0.0, -0.01])


def test_unknown_reward_lists_valid_names():
    with pytest.raises(ValueError, match="reward: unknown value 'shiny'; valid: env, sparse, directional"):
        GridEnv([make_layout("aA")], reward="shiny")


# ------------------------------------------------------------------------------------------


def test_path_following_deadlocks_in_the_corridor():
    env = eval_env([(L, s, 2 * L + 100) for L in (3, 12, 30) for s in range(3)])
    env.reset()
    for _ in range(200):
        _, _, _, _, info = env.step(path_following_actions(env))
        if "episode" in info:
            assert info["episode"]["CSR"].tolist() == [0.0] * len(info["episode"]["env_ids"])
        if bool(info["done"].all()):
            break
    assert bool(info["done"].all())


def test_path_following_solves_a_single_agent():
    env = GridEnv([make_layout("a.#.\n...A")], obs_radius=1, on_target="finish")
    env.reset()
    total = 0.0
    for _ in range(6):
        _, rew, _, _, info = env.step(path_following_actions(env))
        total += float(rew.sum())
    assert total == 1.0


def test_path_cache_overflow_keeps_the_fields_it_needs():
    from srmt.envs.paths import PathFields

    env = eval_env([(L, s, 2 * L + 100) for L in (3, 12, 30) for s in range(3)])
    env.reset()
    full = env.paths.next.clone()
    small = PathFields(env, cache_size=3)  # fewer slots than one refresh needs
    b, n = env.exists.nonzero(as_tuple=True)
    small.refresh(b[:4], n[:4])  # fills the cache
    small.refresh(b, n)  # overflows: must recompute the cached ones too
    assert torch.equal(small.next, full)


def test_lifelong_training_map_evaluation_uses_training_maps_and_validation_length():
    from srmt.tasks import train_map_cases

    cases = train_map_cases("lifelong-mazes", 1, episode_steps=512)
    assert [c.seed for c in cases] == list(range(128, 136))  # training mazes start at seed 128
    assert {(c.max_steps, c.agents, c.task) for c in cases} == {(128, 64, "lifelong-mazes")}
    assert {c.max_steps for c in train_map_cases("lifelong-random", 1, 512)} == {256}


def test_the_benchmark_names_of_the_lifelong_sets_are_aliases():
    from srmt.eval.suites import suite_cases
    from srmt.tasks import map_set, suite_name

    assert suite_cases("validation-mazes") == suite_cases("lifelong-mazes")
    assert map_set("wfi_warehouse") is map_set("lifelong-warehouse")
    assert suite_name("validation-random") == "lifelong-random" and suite_name("crowd-test") == "crowd-test"
    with pytest.raises(ValueError, match="unknown name 'validation-maze'"):
        suite_cases("validation-maze")


def test_the_engine_imports_nothing_from_the_models():
    """srmt/envs is the engine alone: the native-code loader it shares with the models lives in
    srmt/native, so no module of srmt/envs names srmt.models."""
    import ast
    from pathlib import Path

    import srmt.envs

    offenders = []
    for path in Path(srmt.envs.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [("." * node.level) + (node.module or "")]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            offenders += [f"{path.name}: {n}" for n in names if n.startswith(("..models", "srmt.models"))]
    assert offenders == []


# -------------------------------------------------------------------------------------------------
# Task objects: the one place a task is described


def test_every_task_object_builds_its_cases_records_and_settings():
    from srmt.tasks import TASK_OBJECTS, TASKS, get_task
    from srmt.tasks.task import Task

    assert set(TASKS) == {name for name, t in TASK_OBJECTS.items() if t.trainable}
    for ms in MAP_SETS.values():
        for case in ms.cases()[:2]:
            task = get_task(case.task)
            layout = task.layout(case)
            grid = task.record_grid(case)
            assert layout.max_episode_steps == case.max_steps and "map_name" in grid, (ms.name, case)
            assert task.lifelong == (task.settings["on_target"] == "restart") == ms.name.startswith("lifelong-")
    assert get_task("lifelong-mazes").episode_steps() == 128 and get_task("lifelong-random").episode_steps() == 256
    # the tuning sets play training maps, never a validation map, as the validation sets are played
    for kind in ("mazes", "random"):
        train, validation = MAP_SETS[f"lifelong-{kind}-train"].cases(), MAP_SETS[f"lifelong-{kind}"].cases()
        names = {get_task(c.task).record_grid(c)["map_name"] for c in train}
        assert len(names) == 128 and all(n.startswith(f"training-{kind}-seed-") for n in names)
        assert {(c.agents, c.max_steps) for c in train} == {(c.agents, c.max_steps) for c in validation}
    assert get_task("crowd").episode_salt(Case(5, 0, 110, 4, "crowd")) != get_task("bottleneck").episode_salt(
        Case(5, 0, 110)
    )
    assert all(isinstance(t, Task) for t in TASK_OBJECTS.values())
    with pytest.raises(ValueError, match="task: unknown name 'mazes'; valid: bottleneck"):
        get_task("mazes")


def test_a_task_without_training_environments_refuses_to_train():
    from srmt.config import TrainConfig
    from srmt.tasks import make_train_env

    cfg = TrainConfig()
    object.__setattr__(cfg, "task", "lifelong-warehouse")  # past config validation, as a hand-edited run could be
    with pytest.raises(ValueError, match="task: lifelong-warehouse has no training environments; valid: bottleneck"):
        make_train_env(cfg)


def test_a_new_task_is_one_object(monkeypatch):
    """A task added as one Task subclass is evaluated, recorded and trained on with no other change."""
    from srmt.config import TrainConfig
    from srmt.envs.layout import Layout
    from srmt.eval.results import make_record
    from srmt.eval.runner import episode_seed, evaluate
    from srmt.tasks import TASK_OBJECTS, make_train_env, registry, train_map_cases
    from srmt.tasks.bottleneck import ENGINE_SETTINGS
    from srmt.tasks.task import Task

    class Hall(Task):  # one agent walking a straight hall of ``length`` cells
        name = "hall"
        settings = ENGINE_SETTINGS
        trainable = True

        def layout(self, case: Case) -> Layout:
            return make_layout("a" + "." * (case.length - 2) + "A", max_episode_steps=case.max_steps)

        def episode_steps(self, length: int, agents: int = 1) -> int:
            return 2 * length

        def record_grid(self, case: Case) -> dict:
            return {"map_name": f"hall-L{case.length}", "seed": case.seed}

        def episode_salt(self, case: Case) -> int:
            return 7

        def train_env(self, cfg, num_envs, env_offset, device):
            layout = self.layout(Case(6, 0, cfg.episode_steps, 1, self.name))
            return GridEnv([layout] * num_envs, device=device, env_offset=env_offset, **self.settings)

        def train_cases(self, seeds: int, episode_steps: int) -> list[Case]:
            return [Case(6, s, episode_steps, 1, self.name) for s in range(seeds)]

    monkeypatch.setitem(TASK_OBJECTS, "hall", Hall())
    monkeypatch.setattr(registry, "TASKS", (*registry.TASKS, "hall"))
    cases = train_map_cases("hall", 2, 12)
    (a, b) = evaluate(cases, scripted="path_following")
    assert a["CSR"] == b["CSR"] == 1.0 and a["ep_length"] == 5  # five steps down a hall of six cells
    record = make_record(a, 6, 1, agents=1, task="hall", algorithm="path_following")
    assert record["env_grid_search"] == {"map_name": "hall-L6", "seed": 1}
    assert episode_seed(cases[0]) == 6 * 1009 + 7
    cfg = TrainConfig(num_envs=3, episode_steps=12)
    object.__setattr__(cfg, "task", "hall")
    env = make_train_env(cfg)
    assert env.B == 3 and env.N == 1
