"""The C observation kernel (``windows.c``) against the engine's PyTorch code, which stays the reference:
both observations, several radii, mixed map sizes with padding agents, along random trajectories."""

from __future__ import annotations

import pytest
import torch

from srmt.envs import GridEnv, make_layout, random_obstacles, random_starts_goals
from srmt.envs import observe as observe_module
from srmt.envs.layout import lifelong_goal_sequences

kernel = pytest.mark.skipif(observe_module._windows_library(5) is None, reason="no C compiler")


def _layouts(sizes_agents: list[tuple[int, int]], steps: int) -> list:
    out = []
    for seed, (size, agents) in enumerate(sizes_agents):
        obstacles = random_obstacles(size, size, 0.3, seed)
        starts, goals = random_starts_goals(obstacles, agents, seed)
        out.append(make_layout(obstacles, starts, lifelong_goal_sequences(obstacles, goals, seed, 8), steps))
    return out


def _pytorch_observation(env: GridEnv, monkeypatch) -> torch.Tensor:
    with monkeypatch.context() as m:
        m.setattr(observe_module, "fused_windows", lambda *args, **kwargs: None)
        return env.observe()


@kernel
@pytest.mark.parametrize("observation", ["pogema", "srmt"])
@pytest.mark.parametrize("radius", [1, 2, 5])
def test_kernel_equals_the_pytorch_observation_along_random_trajectories(observation, radius, monkeypatch):
    # Two map sizes and agent counts in one batch: the smaller maps sit on a padded canvas, with
    # padding agents parked on a cell that may be an obstacle.
    env = GridEnv(_layouts([(8, 6), (12, 9), (8, 3)], steps=12), obs_radius=radius, collision_system="soft",
                  on_target="restart", observation=observation, reward="directional")  # fmt: skip
    env.reset(seed=1)
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):  # past an episode's end: resets too
        fused = env.observe()
        assert fused.shape == (env.B, env.N, 3, 2 * radius + 1, 2 * radius + 1)
        assert torch.equal(fused, _pytorch_observation(env, monkeypatch))
        assert not (torch.signbit(fused) & (fused == 0)).any()  # no -0.0 (equal compares them as 0)
        env.step(torch.randint(0, 5, (env.B, env.N), generator=gen))
    assert observe_module.fused_windows(env, 1.0, "own") is not None  # the kernel did run


@kernel
def test_kernel_rejects_a_window_outside_the_canvas():
    env = GridEnv([make_layout("a.\n.A", max_episode_steps=5)], obs_radius=1)
    env.reset()
    env.pos[0, 0] = 0  # the canvas corner: its window would read before the storage
    with pytest.raises(RuntimeError, match="C kernel failed"):
        env.observe()
