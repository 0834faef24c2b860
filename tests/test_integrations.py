"""srmt in the field's tools: PettingZoo's Parallel API over our engine, episode for episode POGEMA's own
PettingZoo integration."""

from __future__ import annotations

import json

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


@pytest.mark.parametrize("core", ["srmt", "rmt", "attention", "gru", "empty"])
def test_onnx_export_of_every_core_plays_like_pytorch(core, tmp_path):
    """One exported step, fed back its own state for a whole 60-step episode of two corridors, gives
    PyTorch's logits, values and states to 1e-5 (relative to their size)."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    import onnx
    import torch

    from srmt.config import TrainConfig
    from srmt.integrations.onnx_export import check_export, export_policy, initial_state
    from srmt.models.config import ModelConfig
    from srmt.models.policy import ActorCritic
    from srmt.tasks import Case

    torch.manual_seed(0)
    cfg = TrainConfig(model=ModelConfig(core=core))
    policy = ActorCritic(cfg.model)
    path = export_policy(policy, cfg, tmp_path / "p.onnx")
    worst, relative = check_export(policy, path, [Case(8, 0, 60), Case(12, 3, 60)])
    assert relative < 1e-5, (worst, relative)
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(meta["initial_state"]) == pytest.approx(initial_state(policy).tolist())
    names = [i.name for i in onnx.load(str(path)).graph.input]
    assert names == ["obs", "state", "reset", "active"]  # a stateless core keeps the same interface
