"""srmt's policies as pogema-toolbox algorithms: a toolbox YAML evaluation plays them in real pogema with the
metrics of ``srmt eval --backend pogema`` (the toolbox installs beside srmt without its wandb: README)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("pogema_toolbox")
yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
CONFIG = """
environment:
  name: Environment
  on_target: restart
  collision_system: soft
  obs_radius: 5
  max_episode_steps: 128
  seed: 0
  num_agents: 8
  map_name:
    grid_search: [validation-mazes-seed-000, validation-mazes-seed-005]
algorithms:
  SRMT:
    name: SRMT
    checkpoint: {checkpoint}
"""


@pytest.fixture()
def registered():
    from pogema_toolbox.create_env import Environment, create_env_base
    from pogema_toolbox.registry import ToolboxRegistry

    from srmt.integrations import toolbox
    from srmt.tasks.benchmark_maps import benchmark_map, to_ascii

    ToolboxRegistry.setup_logger("WARNING")
    ToolboxRegistry.register_env("Environment", create_env_base, Environment)
    names = ("validation-mazes-seed-000", "validation-mazes-seed-005")
    ToolboxRegistry.register_maps({name: to_ascii(benchmark_map(name)) for name in names})
    return toolbox.register()


def test_toolbox_yaml_evaluation_matches_srmt_eval_in_pogema(registered, tmp_path):
    from pogema_toolbox.evaluator import evaluation

    from srmt.checkpoint import load_checkpoint
    from srmt.eval.runner import evaluate_in_pogema
    from srmt.eval.suites import narrow_cases, suite_cases
    from srmt.training import policy_from_checkpoint

    assert registered == ["SRMT", "RMT", "GRU", "Empty", "Attention", "PIBT"]
    checkpoint = ROOT / "checkpoints" / "srmt-lifelong-mazes.pt"
    results = evaluation(yaml.safe_load(CONFIG.format(checkpoint=checkpoint)), eval_dir=tmp_path)
    theirs = {r["env_grid_search"]["map_name"]: r["metrics"]["avg_throughput"] for r in results}
    policy, _ = policy_from_checkpoint(load_checkpoint(checkpoint))
    cases = narrow_cases(suite_cases("lifelong-mazes"), agents=[8], maps=[0, 5])
    ours = evaluate_in_pogema(cases, policy, greedy=True)
    assert theirs == pytest.approx({"validation-mazes-seed-000": ours[0]["avg_throughput"],
                                    "validation-mazes-seed-005": ours[1]["avg_throughput"]})  # fmt: skip
    assert min(theirs.values()) > 0.1  # the policy reaches goals, so equal metrics are not two zeros
    assert (tmp_path / "SRMT.json").exists()


def test_toolbox_refuses_a_checkpoint_of_another_core_and_another_radius(registered):
    from pogema_toolbox.evaluator import evaluation

    config = yaml.safe_load(CONFIG.format(checkpoint=ROOT / "checkpoints" / "srmt-lifelong-mazes.pt"))
    config["algorithms"]["SRMT"]["name"] = "GRU"
    with pytest.raises(ValueError, match="holds a srmt policy, not gru"):
        evaluation(config)
    config = yaml.safe_load(CONFIG.format(checkpoint=ROOT / "checkpoints" / "srmt-lifelong-mazes.pt"))
    config["environment"]["obs_radius"] = 3
    with pytest.raises(ValueError, match="set obs_radius: 5"):
        evaluation(config)


def test_toolbox_pibt_in_pogema_equals_pibt_on_our_engine(registered):
    """The scripted PIBT through the toolbox (real pogema moves the agents) scores what it scores on our
    engine with the same seed: the mirror it plans on is pogema's state at every step."""
    import torch
    from pogema_toolbox.evaluator import evaluation

    from srmt.eval.runner import run_episodes, scripted_act_fn
    from srmt.eval.suites import narrow_cases, suite_cases
    from srmt.tasks import eval_env

    config = yaml.safe_load(CONFIG.format(checkpoint=""))
    config["environment"].update(num_agents=32, map_name="validation-mazes-seed-005")
    config["algorithms"] = {"PIBT": {"name": "PIBT", "seed": 3}}
    theirs = evaluation(config)[0]["metrics"]["avg_throughput"]
    env = eval_env(narrow_cases(suite_cases("lifelong-mazes"), agents=[32], maps=[5]), observation="pogema")
    env.reset()
    ours = run_episodes(env, scripted_act_fn(env, "pibt", torch.tensor([3])), torch.zeros(1, 32, 0))
    assert theirs == pytest.approx(float(ours["avg_throughput"][0]))
    assert theirs > 0.5
