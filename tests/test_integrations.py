"""srmt in the field's tools: PettingZoo's Parallel API over our engine (episode for episode POGEMA's own
PettingZoo integration), TorchRL, ONNX export and the ONNX example."""

from __future__ import annotations

import json
from pathlib import Path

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


def test_torchrl_env_passes_check_env_specs_and_resets_done_environments():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from srmt.integrations.torchrl import SrmtTorchRLEnv
    from srmt.tasks.bottleneck import bottleneck_train_env
    from srmt.tasks.lifelong import lifelong_train_env

    env = SrmtTorchRLEnv(bottleneck_train_env(4, reward="directional", episode_steps=20))
    check_env_specs(env)
    env.set_seed(3)
    td = env.rollout(65, break_when_any_done=False)
    assert td.batch_size == (4, 65) and td["agents", "observation"].shape == (4, 65, 2, 3, 5, 5)
    assert td["next", "done"].squeeze(-1).sum(1).tolist() == [3, 3, 3, 3]  # 20-step episodes, each reset
    assert bool(td["next", "truncated"].any()) and env.engine.t.tolist() == [5, 5, 5, 5]
    lifelong = SrmtTorchRLEnv(lifelong_train_env(2, agents=8, observation="follower"))
    check_env_specs(lifelong)


def test_torchrl_ippo_example_trains_our_network():
    """A few updates of the example's IPPO (TorchRL's collector, GAE and clipped loss) change srmt's
    network and keep its numbers finite."""
    pytest.importorskip("torchrl")
    import torch

    from srmt.integrations import torchrl_ippo as example

    torch.manual_seed(0)
    net = example.ActorCritic(example.ModelConfig(core="empty"))
    before = {k: v.clone() for k, v in net.state_dict().items()}
    trained, rate = example.train(4 * 16 * 8 * 2, envs=16, log=lambda line: None, net=net)
    after = trained.state_dict()
    assert rate > 0 and all(torch.isfinite(v).all() for v in after.values())
    assert any(not torch.equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize(
    "checkpoint, suite, pick",
    [
        ("srmt-sparse.pt", "bottleneck-test", 37),
        ("empty-directional.pt", "bottleneck-test", 123),
        ("srmt-lifelong-mazes.pt", "lifelong-mazes", 0),
    ],  # fmt: skip
)
def test_onnx_agent_example_plays_like_srmt_eval_in_pogema(checkpoint, suite, pick, tmp_path, monkeypatch):
    """examples/onnx_agent.py (numpy, onnxruntime, pogema) plays a shipped policy greedily in pogema with
    the same actions at every step, and the same metrics, as ``srmt eval --backend pogema --greedy``."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    import importlib.util

    import pogema

    from srmt.checkpoint import load_checkpoint
    from srmt.eval.runner import evaluate_in_pogema, pogema_grid_config
    from srmt.eval.suites import suite_cases
    from srmt.integrations.onnx_export import export_policy
    from srmt.tasks import eval_env
    from srmt.training import policy_from_checkpoint

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("onnx_agent", root / "examples" / "onnx_agent.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    policy, cfg = policy_from_checkpoint(load_checkpoint(root / "checkpoints" / checkpoint))
    path = export_policy(policy, cfg, tmp_path / "p.onnx")
    case = suite_cases(suite)[pick]

    played: list[list[int]] = []
    real = pogema.pogema_v0

    def recording(grid_config):  # srmt's pogema runner, its actions written down
        env = real(grid_config=grid_config)
        step = env.step
        env.step = lambda actions: (played.append(list(actions)), step(actions))[1]
        return env

    monkeypatch.setattr(pogema, "pogema_v0", recording)
    ours = evaluate_in_pogema([case], policy, greedy=True)[0]
    monkeypatch.setattr(pogema, "pogema_v0", real)
    gc = pogema_grid_config(case, eval_env([case]).layouts[0])
    theirs, metrics = example.play(str(path), gc)
    assert len(theirs) == len(played) > 10
    assert theirs == played
    assert metrics == pytest.approx(ours)
