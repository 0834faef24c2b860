"""Differential test: our batched engine against the real pogema 1.4.0, step by step.

Random maps (sizes 5-40, densities 0-0.4, 1-64 agents), every collision system x every on_target
mode, random actions; positions, active flags, rewards, terminated/truncated, observations and the
end-of-episode metrics must be identical at every step.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

pogema = pytest.importorskip("pogema")

from srmt.envs.pogema_adapter import env_from_grid_configs, layout_from_grid_config  # noqa: E402

COLLISIONS = ("block_both", "priority", "soft")
ON_TARGET = ("finish", "nothing", "restart")


def random_configs(rng: np.random.Generator, count: int, collision: str, on_target: str, obs_radius: int):
    configs = []
    while len(configs) < count:
        h, w = (int(v) for v in rng.integers(5, 41, size=2))
        density = float(rng.uniform(0.0, 0.4))
        max_agents = max(1, min(64, int(h * w * (1 - density) / 6)))
        gc = pogema.GridConfig(
            width=w,
            height=h,
            density=density,
            num_agents=int(rng.integers(1, max_agents + 1)),
            obs_radius=obs_radius,
            collision_system=collision,
            on_target=on_target,
            seed=int(rng.integers(0, 2**31)),
            max_episode_steps=int(rng.integers(8, 200)),
        )
        try:
            pogema.pogema_v0(grid_config=gc).reset()
        except OverflowError:  # pogema could not place the agents; draw another map
            continue
        configs.append(gc)
    return configs


def dense_configs(collision: str, on_target: str):
    """Crowded small maps, where conflicts of every kind happen on most steps."""
    configs = []
    for seed in range(6):
        configs.append(
            pogema.GridConfig(
                size=6 + seed % 3,
                density=0.1,
                num_agents=8 + seed,
                obs_radius=2,
                collision_system=collision,
                on_target=on_target,
                seed=1000 + seed,
                max_episode_steps=60,
            )
        )
    return configs


def pogema_positions(env) -> np.ndarray:
    return np.asarray(env.unwrapped.grid.positions_xy, dtype=np.int64)


def run_side_by_side(configs, seed: int):
    ours = env_from_grid_configs(configs, auto_reset=False)
    refs = [pogema.pogema_v0(grid_config=gc) for gc in configs]
    obs, _ = ours.reset()
    for ref in refs:
        ref.reset()
    r = ours.r
    alive = [True] * len(refs)
    rng = np.random.default_rng(seed)
    steps = 0
    while any(alive):
        actions = torch.from_numpy(rng.integers(0, 5, size=(ours.B, ours.N)))
        obs, reward, terminated, truncated, info = ours.step(actions)
        rows, cols = ours.rowcol(ours.pos)
        for b, ref in enumerate(refs):
            if not alive[b]:
                continue
            n = configs[b].num_agents
            ro, rr, rterm, rtrunc, rinfo = ref.step(actions[b, :n].tolist())
            where = f"config {b} ({configs[b].collision_system}, {configs[b].on_target}) step {int(ours.t[b])}"
            pos = np.stack([rows[b, :n].numpy(), cols[b, :n].numpy()], 1) + r
            np.testing.assert_array_equal(pos, pogema_positions(ref), err_msg=f"positions, {where}")
            active = [bool(i["is_active"]) for i in rinfo] if "is_active" in rinfo[0] else [True] * n
            np.testing.assert_array_equal(ours.active[b, :n].numpy(), active, err_msg=f"active, {where}")
            np.testing.assert_array_equal(reward[b, :n].numpy(), np.asarray(rr, np.float32), err_msg=f"reward, {where}")
            np.testing.assert_array_equal(terminated[b, :n].numpy(), rterm, err_msg=f"terminated, {where}")
            np.testing.assert_array_equal(truncated[b, :n].numpy(), rtrunc, err_msg=f"truncated, {where}")
            np.testing.assert_array_equal(obs[b, :n].numpy(), np.stack(ro), err_msg=f"observation, {where}")
            ref_done = all(rterm) or all(rtrunc)
            assert bool(info["done"][b]) == ref_done, f"done, {where}"
            if ref_done:
                ep = info["episode"]
                k = int((ep["env_ids"] == b).nonzero()[0, 0])
                for key, value in rinfo[0]["metrics"].items():
                    assert float(ep[key][k]) == pytest.approx(value), f"metric {key}, {where}"
                alive[b] = False
        steps += 1
        if not any(alive):
            break
        # Finished environments keep stepping on our side (no auto-reset); we stop comparing them.
    return steps


@pytest.mark.parametrize("collision,on_target", list(itertools.product(COLLISIONS, ON_TARGET)))
def test_random_maps_match_pogema(collision, on_target):
    rng = np.random.default_rng(abs(hash((collision, on_target))) % 2**32)
    for obs_radius in (1, 3, 5):
        configs = random_configs(rng, 8, collision, on_target, obs_radius)
        run_side_by_side(configs, seed=int(rng.integers(2**31)))


@pytest.mark.parametrize("collision,on_target", list(itertools.product(COLLISIONS, ON_TARGET)))
def test_crowded_maps_match_pogema(collision, on_target):
    run_side_by_side(dense_configs(collision, on_target), seed=7)


def test_layout_matches_pogema_grid():
    """Obstacles, starts and goals drawn from a seed equal what pogema's Grid draws."""
    for seed in range(20):
        gc = pogema.GridConfig(size=12, density=0.3, num_agents=8, seed=seed, obs_radius=3)
        lay = layout_from_grid_config(gc)
        grid = pogema.pogema_v0(grid_config=gc)
        grid.reset()
        g = grid.unwrapped.grid
        np.testing.assert_array_equal(lay.obstacles, g.get_obstacles(ignore_borders=True).astype(bool))
        np.testing.assert_array_equal(lay.starts + 3, np.asarray(g.positions_xy))
        np.testing.assert_array_equal(lay.goals[:, 0] + 3, np.asarray(g.finishes_xy))


def test_lifelong_sequences_match_pogema():
    gc = pogema.GridConfig(size=10, density=0.2, num_agents=5, seed=3, on_target="restart", max_episode_steps=40)
    lay = layout_from_grid_config(gc)
    env = pogema.pogema_v0(grid_config=gc)
    env.reset()
    ref = env.unwrapped.get_lifelong_targets_xy(ignore_borders=True)
    for i, seq in enumerate(ref):
        np.testing.assert_array_equal(lay.goals[i, : len(seq)], np.asarray(seq))


def test_play_in_pogema_drives_the_real_environment_like_ours():
    """Any policy of ours runs inside pogema_v0 on pogema's own observations: same actions, same metrics
    as our engine."""
    from srmt.envs.pogema_adapter import play_in_pogema

    gc = pogema.GridConfig(size=8, density=0.2, num_agents=4, seed=11, obs_radius=2, collision_system="soft",
                           on_target="finish", max_episode_steps=40)  # fmt: skip
    seen = []

    def act(obs, state, reset, active, step):
        assert bool(reset.all()) == (step == 0)
        seen.append(obs)
        g = torch.Generator().manual_seed(len(seen))
        return torch.randint(0, 5, (1, obs.shape[1]), generator=g), state

    ref = play_in_pogema(gc, act, torch.zeros(1, 4, 0))
    ours = env_from_grid_configs([gc], auto_reset=False)
    obs, _ = ours.reset()
    for k, pogema_obs in enumerate(seen):
        torch.testing.assert_close(obs, pogema_obs)
        g = torch.Generator().manual_seed(k + 1)
        obs, _, _, _, info = ours.step(torch.randint(0, 5, (1, ours.N), generator=g))
    ep = info["episode"]
    for key, value in ref.items():
        assert float(ep[key][0]) == pytest.approx(value), key


@pytest.mark.parametrize(
    "task, map_seed, agents, env_seed, steps",
    [("lifelong-mazes", 5, 16, 0, 32), ("lifelong-warehouse", 0, 32, 0, 40), ("lifelong-warehouse", 7, 96, 7, 40)],
)
def test_lifelong_benchmark_cases_are_pogemas_episodes(task, map_seed, agents, env_seed, steps):
    """A lifelong case (a maze with seed 0; the warehouse, a map listing its start and goal cells, with
    its environment seed): pogema places the same agents and first goals, draws the same later goals,
    and scores the same throughput under the same actions."""
    from srmt.tasks import Case, case_layout, eval_env
    from srmt.tasks.benchmark_maps import WFI_WAREHOUSE, benchmark_map, to_ascii

    case = Case(0, map_seed, steps, agents, task)
    lay = case_layout(case)
    grid = (
        WFI_WAREHOUSE
        if task == "lifelong-warehouse"
        else to_ascii(benchmark_map(f"validation-mazes-seed-{map_seed:03d}"))
    )
    gc = pogema.GridConfig(map=grid, num_agents=agents, seed=env_seed, on_target="restart", collision_system="soft",
                           obs_radius=5, max_episode_steps=steps)  # fmt: skip
    env = pogema.pogema_v0(grid_config=gc)
    env.reset()
    np.testing.assert_array_equal(lay.starts + 5, np.asarray(env.unwrapped.grid.positions_xy))
    ref = env.unwrapped.get_lifelong_targets_xy(ignore_borders=True)
    for i, seq in enumerate(ref):
        np.testing.assert_array_equal(lay.goals[i, : len(seq)], np.asarray(seq))
    ours = eval_env([case], observation="pogema")
    ours.reset()
    rng = np.random.default_rng(env_seed)
    for _ in range(steps):
        actions = rng.integers(0, 5, size=agents)
        _, _, _, truncated, infos = env.step(actions.tolist())
        _, _, _, _, info = ours.step(torch.as_tensor(actions)[None])
    assert all(truncated)
    assert float(info["episode"]["avg_throughput"][0]) == pytest.approx(infos[0]["metrics"]["avg_throughput"])
