"""Scripted episodes for the engine: each collision rule, borders, rewards, metrics, resets, padding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from srmt.envs import GridEnv, make_layout

STAY, UP, DOWN, LEFT, RIGHT = range(5)


def env_for(grid: str, system: str, on_target: str = "nothing", r: int = 1, steps: int = 64, **kw) -> GridEnv:
    env = GridEnv([make_layout(grid, max_episode_steps=steps)], obs_radius=r, collision_system=system,
                  on_target=on_target, **kw)  # fmt: skip
    env.reset()
    return env


def cells(env: GridEnv, b: int = 0) -> list[tuple[int, int]]:
    rows, cols = env.rowcol(env.pos[b])
    return [(int(r), int(c)) for r, c in zip(rows, cols)]


def act(env: GridEnv, *actions: int):
    return env.step(torch.tensor([actions]))


# Agents a, b, c; their goals (capitals) are parked out of the way in the second row.
SWAP = "ab..\nAB.."
FOLLOW = "ab..\nAB.."
VERTEX = "a.b\nA.B"


@pytest.mark.parametrize("system", ["block_both", "priority", "soft"])
def test_swap_is_refused_by_every_system(system):
    env = env_for(SWAP, system)
    act(env, RIGHT, LEFT)
    assert cells(env) == [(0, 0), (0, 1)]


@pytest.mark.parametrize(
    "system,expected",
    [("block_both", [(0, 0), (0, 2)]), ("priority", [(0, 0), (0, 2)]), ("soft", [(0, 1), (0, 2)])],
)
def test_following_a_higher_index(system, expected):
    env = env_for(FOLLOW, system)
    act(env, RIGHT, RIGHT)
    assert cells(env) == expected


@pytest.mark.parametrize(
    "system,expected",
    [("block_both", [(0, 2), (0, 0)]), ("priority", [(0, 2), (0, 1)]), ("soft", [(0, 2), (0, 1)])],
)
def test_following_a_lower_index(system, expected):
    env = env_for("ba..\nBA..", system)  # agent a (index 0) at col 1, agent b (index 1) behind it
    act(env, RIGHT, RIGHT)
    assert cells(env) == expected


@pytest.mark.parametrize(
    "system,expected",
    [("block_both", [(0, 0), (0, 2)]), ("priority", [(0, 1), (0, 2)]), ("soft", [(0, 1), (0, 2)])],
)
def test_vertex_conflict_lower_index_wins(system, expected):
    env = env_for(VERTEX, system)
    act(env, RIGHT, LEFT)
    assert cells(env) == expected


def test_soft_chain_blocked_by_obstacle_cascades():
    env = env_for("abc#\nABC.", "soft")
    act(env, RIGHT, RIGHT, RIGHT)  # c walks into the wall, so b and then a cannot follow
    assert cells(env) == [(0, 0), (0, 1), (0, 2)]


@pytest.mark.parametrize("system,rotates", [("block_both", False), ("priority", False), ("soft", True)])
def test_rotation_of_three(system, rotates):
    # a (0,0) -> right, b (0,1) -> down, c (1,1) -> left, (1,0) empty: b follows c, a follows b.
    # A closed cycle needs four cells on a grid; with a gap it is a chain, so use a 2x2 of four agents.
    env = env_for("ab\ndc\n..\nAB\nDC", system)
    act(env, RIGHT, DOWN, LEFT, UP)  # a->b's cell, b->c's, c->d's, d->a's: a 4-cycle
    expected = [(0, 1), (1, 1), (1, 0), (0, 0)] if rotates else [(0, 0), (0, 1), (1, 1), (1, 0)]
    assert cells(env) == expected


@pytest.mark.parametrize("system", ["block_both", "priority", "soft"])
def test_map_border_and_obstacles_stop_moves(system):
    env = env_for("a#\n.A", system)
    act(env, UP)
    act(env, LEFT)
    act(env, RIGHT)
    assert cells(env) == [(0, 0)]


def test_soft_follower_missing_from_pogemas_board():
    """POGEMA marks a cell empty when a lower index follows a higher one into it; staying repairs it."""
    env = env_for(FOLLOW, "soft", r=1)
    obs, *_ = act(env, RIGHT, RIGHT)
    assert cells(env) == [(0, 1), (0, 2)]
    assert obs[0, 0, 1, 1, 1] == 0.0  # agent a does not see itself
    assert obs[0, 1, 1, 1, 0] == 0.0  # nor does b see a
    obs, *_ = act(env, STAY, STAY)
    assert obs[0, 0, 1, 1, 1] == 1.0


def test_finish_rewards_arrival_once_and_agent_disappears():
    env = env_for("aA.\n...\nbB.", "block_both", on_target="finish", r=1)
    obs, rew, term, trunc, info = act(env, RIGHT, STAY)
    assert rew.tolist() == [[1.0, 0.0]]
    assert term.tolist() == [[True, False]]
    assert info["active"].tolist() == [[False, True]]
    assert obs[0, 0, 1, 1, 1] == 0.0  # a left the board: its own (frozen) window no longer shows it
    obs, rew, term, trunc, info = act(env, STAY, STAY)
    assert rew.tolist() == [[0.0, 0.0]] and term.tolist() == [[True, False]]


def test_finish_episode_metrics():
    env = env_for("aA..\n....\nb..B", "block_both", on_target="finish", r=1, steps=10)
    act(env, RIGHT, RIGHT)  # a arrives at step 1
    act(env, STAY, RIGHT)
    _, _, _, _, info = act(env, STAY, RIGHT)  # b arrives at step 3: episode ends
    ep = info["episode"]
    assert ep["CSR"].tolist() == [1.0] and ep["ISR"].tolist() == [1.0]
    assert ep["SoC"].tolist() == [4.0] and ep["makespan"].tolist() == [3.0]
    assert ep["ep_length"].tolist() == [2.0]  # POGEMA's: mean arrival step
    assert ep["SoC_ref"].tolist() == [6.0]  # the reference's N x episode length


def test_truncation_metrics_count_unfinished_agents_at_episode_length():
    env = env_for("a.A\nb.B", "block_both", on_target="finish", r=1, steps=3)
    act(env, RIGHT, STAY)
    act(env, RIGHT, STAY)  # a arrives at step 2
    _, _, _, trunc, info = act(env, STAY, STAY)
    assert trunc.tolist() == [[True, True]]
    ep = info["episode"]
    assert ep["CSR"].tolist() == [0.0] and ep["ISR"].tolist() == [0.5]
    assert ep["SoC"].tolist() == [5.0] and ep["makespan"].tolist() == [3.0]


def test_nothing_mode_needs_all_on_goal_at_once():
    env = env_for("aA\nBb", "block_both")
    _, rew, term, *_ = act(env, RIGHT, STAY)
    assert rew.tolist() == [[0.0, 0.0]] and term.tolist() == [[False, False]]
    _, rew, term, _, info = act(env, STAY, LEFT)
    assert rew.tolist() == [[1.0, 1.0]] and term.tolist() == [[True, True]]
    assert info["episode"]["SoC"].tolist() == [3.0]  # a on goal since step 1, b since step 2


def test_restart_walks_through_goal_sequence():
    layout = make_layout("...\n...", starts=[(0, 0)], goals=[[(0, 1), (0, 2), (1, 2)]], max_episode_steps=10)
    env = GridEnv([layout], obs_radius=1, collision_system="soft", on_target="restart")
    env.reset()
    rewards = [float(act(env, a)[1][0, 0]) for a in (RIGHT, RIGHT, DOWN, LEFT)]
    assert rewards == [1.0, 1.0, 1.0, 0.0]
    rows, cols = env.rowcol(env.goal[0])
    assert (int(rows[0]), int(cols[0])) == (0, 1)  # cycled back to the first goal


def test_observation_at_corner_shows_ring_and_free_outside():
    env = env_for("a..\n...\n..A", "priority", on_target="finish", r=2)
    obs = env.observe()[0, 0]
    # Agent at the map's (0, 0): rows/cols 0 of the 5x5 window lie beyond the ring (free), 1 is the ring.
    expected = np.array(
        [[0, 0, 0, 0, 0], [0, 1, 1, 1, 1], [0, 1, 0, 0, 0], [0, 1, 0, 0, 0], [0, 1, 0, 0, 0]], dtype=np.float32
    )
    np.testing.assert_array_equal(obs[0].numpy(), expected)
    assert obs[1, 2, 2] == 1.0 and obs[1].sum() == 1.0
    assert obs[2, 4, 4] == 1.0 and obs[2].sum() == 1.0  # the goal (2,2) is inside the window's corner


def test_goal_outside_window_is_projected_to_edge():
    env = env_for("a......A", "priority", on_target="finish", r=1)
    assert env.observe()[0, 0, 2, 1, 2] == 1.0


def test_auto_reset_replays_layout_and_reports_final_obs():
    env = env_for("aA", "priority", on_target="finish", r=1)
    obs, rew, term, trunc, info = act(env, RIGHT)
    assert info["done"].tolist() == [True]
    assert cells(env) == [(0, 0)] and env.active.tolist() == [[True]]
    assert info["final_obs"][0, 0, 2, 1, 1] == 1.0  # the last observation: standing on the goal
    assert obs[0, 0, 2, 1, 2] == 1.0  # the new episode's: goal to the right


def test_mixed_sizes_and_agent_counts_in_one_batch():
    small = make_layout("aA", max_episode_steps=5)
    large = make_layout("a...\n..b.\nA..B", max_episode_steps=5)
    env = GridEnv([small, large], obs_radius=1, collision_system="block_both", on_target="finish")
    env.reset()
    assert env.exists.tolist() == [[True, False], [True, True]]
    _, rew, term, _, info = env.step(torch.tensor([[RIGHT, STAY], [DOWN, DOWN]]))
    assert rew.tolist() == [[1.0, 0.0], [0.0, 0.0]]
    assert info["done"].tolist() == [True, False]  # the padded agent does not hold env 0 open


def test_layout_fn_draws_new_instances():
    def fresh(i, rng):
        col = int(rng.integers(1, 4))
        return make_layout("....", starts=[(0, 0)], goals=[(0, col)], max_episode_steps=2)

    env = GridEnv([fresh(0, np.random.default_rng(0))], obs_radius=1, on_target="finish", layout_fn=fresh)
    env.reset(seed=3)
    goals = set()
    for _ in range(20):
        env.step(torch.tensor([[STAY]]))
        goals.add(int(env.rowcol(env.goal[0])[1][0]))
    assert len(goals) > 1


# ------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(
    "grid,kwargs,match",
    [
        ("a.?\nA..", {}, "unknown character '\\?'"),
        ("", {}, "empty"),
        ("a..\nA.", {}, "ragged"),
        ("ab.\nA..", {}, "do not match"),
        ("...\n...", dict(starts=[(0, 0)], goals=[(5, 0)]), r"goals: cell \(5, 0\) is outside"),
        ("#..\n...", dict(starts=[(0, 0)], goals=[(1, 1)]), r"starts: cell \(0, 0\) is an obstacle"),
        ("...\n...", dict(starts=[(0, 0), (0, 0)], goals=[(1, 1), (1, 2)]), "both start on"),
        (".#.\n.#.", dict(starts=[(0, 0)], goals=[(0, 2)]), "unreachable"),
        ("..#\n###", dict(starts=[(0, 0), (0, 1), (0, 0)], goals=[(0, 1)] * 3), "num_agents: 3 agents"),
        ("...\n...", dict(goals=[(0, 0)]), "starts/goals"),
        ("...\n...", dict(starts=[(0, 0)], goals=[(0, 1), (0, 2)]), "goals: expected shape"),
    ],
)
def test_bad_layouts_raise_naming_the_field(grid, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_layout(grid, **kwargs)


def test_bad_engine_arguments():
    layout = make_layout("aA")
    with pytest.raises(ValueError, match="obs_radius"):
        GridEnv([layout], obs_radius=0)
    with pytest.raises(ValueError, match="collision_system: unknown value 'hard'; valid: block_both, priority, soft"):
        GridEnv([layout], collision_system="hard")
    with pytest.raises(ValueError, match="on_target"):
        GridEnv([layout], on_target="vanish")


def test_bad_actions():
    env = env_for("aA", "priority")
    with pytest.raises(ValueError, match=r"actions: expected shape \(1, 1\), got \(2,\)"):
        env.step(torch.tensor([1, 2]))
    with pytest.raises(ValueError, match="actions: values must be in 0..4, got 5"):
        env.step(torch.tensor([[5]]))
    with pytest.raises(ValueError, match="got -1"):
        env.step(torch.tensor([[-1]]))
    with pytest.raises(TypeError, match="integer"):
        env.step(torch.tensor([[1.0]]))
