"""srmt in the field's tools: PettingZoo's Parallel API over our engine, episode for episode POGEMA's own
PettingZoo integration."""

from __future__ import annotations

import numpy as np
import pytest

pettingzoo = pytest.importorskip("pettingzoo")
pogema = pytest.importorskip("pogema")

from pettingzoo.test import parallel_api_test  # noqa: E402

from srmt.integrations.pettingzoo import parallel_env  # noqa: E402


def _grid_config(on_target: str, collision: str = "soft"):
    return pogema.GridConfig(size=8, density=0.2, num_agents=4, seed=11, obs_radius=2, max_episode_steps=32,
                             on_target=on_target, collision_system=collision)  # fmt: skip


def test_parallel_api_test_passes_for_a_grid_config_and_a_lifelong_case():
    parallel_api_test(parallel_env(grid_config=_grid_config("finish")), num_cycles=100)
    from srmt.tasks import Case

    env = parallel_env(case=Case(0, 1, 24, 8, "lifelong-mazes"), observation="follower")
    parallel_api_test(env, num_cycles=30)
    obs, _ = env.reset()
    assert obs["player_0"].shape == (2, 7, 7) and env.observation_space("player_0").contains(obs["player_0"])


@pytest.mark.parametrize("on_target", ["finish", "nothing", "restart"])
@pytest.mark.parametrize("collision", ["soft", "priority"])
def test_episode_equals_pogemas_pettingzoo_integration(on_target, collision):
    gc = _grid_config(on_target, collision)
    ref = pogema.pogema_v0(grid_config=pogema.GridConfig(**{**gc.dict(), "integration": "PettingZoo"}))
    ours = parallel_env(grid_config=gc)
    theirs_obs, _ = ref.reset(seed=3)
    our_obs, _ = ours.reset(seed=3)
    rng = np.random.default_rng(0)
    steps = 0
    while True:
        assert theirs_obs.keys() == our_obs.keys()
        for agent in theirs_obs:
            np.testing.assert_array_equal(theirs_obs[agent], our_obs[agent])
            assert our_obs[agent].dtype == np.float32
        assert ref.agents == ours.agents
        if not ref.agents:
            break
        actions = {a: int(rng.integers(0, 5)) for a in ref.agents}
        theirs_obs, *theirs = ref.step(actions)
        our_obs, *mine = ours.step(actions)
        for t, m in zip(theirs[:3], mine[:3]):  # rewards, terminations, truncations
            assert t == m, steps
        steps += 1
    assert steps == 32 or on_target == "finish"
