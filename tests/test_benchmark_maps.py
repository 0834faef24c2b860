"""Our generators rebuild the POGEMA benchmark's published maps exactly."""

from __future__ import annotations

from pathlib import Path

import pytest

from srmt.tasks.benchmark_maps import benchmark_map, map_names, read_maps_yaml, to_ascii

DATA = Path(__file__).parent / "data" / "pogema_benchmark"


@pytest.mark.parametrize("kind", ["mazes", "random"])
def test_validation_maps_equal_the_published_ones(kind):
    published = read_maps_yaml((DATA / f"{kind}-maps.yaml").read_text())
    names = map_names(f"validation-{kind}")
    assert len(names) == 128 and set(names) == set(published)
    equal = [name for name in names if to_ascii(benchmark_map(name)) == published[name]]
    assert len(equal) == 128


def test_training_sets_and_bad_names():
    assert len(map_names("training-mazes")) == 2048 and map_names("training-random")[0] == "training-random-seed-128"
    assert benchmark_map("training-mazes-seed-0128").shape[0] in range(17, 22)
    with pytest.raises(ValueError, match="not in validation-mazes"):
        benchmark_map("validation-mazes-seed-128")
    with pytest.raises(ValueError, match="unknown benchmark map"):
        benchmark_map("moving-ai-seed-1")


def test_warehouse_map_is_read_from_the_benchmark_file():
    maps = read_maps_yaml((DATA / "warehouse-maps.yaml").read_text())
    rows = maps["wfi_warehouse"].splitlines()
    assert (len(rows), len(rows[0])) == (33, 46)


def test_lifelong_training_runs_on_the_training_maps(tmp_path):
    from dataclasses import replace

    from srmt.config import preset
    from srmt.runlog import read_log
    from srmt.tasks import lifelong_train_env
    from srmt.training import make_run

    env = lifelong_train_env(3, agents=8, episode_steps=16, seed=1)
    env.reset(seed=1)
    assert env.exists.sum(1).tolist() == [8, 8, 8] and env.on_target == "restart" and env.r == 5
    cfg = replace(preset("lifelong-mazes-small"), num_envs=2, agents=8, episode_steps=16, minibatches=2,
                  total_steps=2 * 8 * 8 * 4, eval_every=2, eval_seeds=1, threads=1)  # fmt: skip
    make_run(cfg, tmp_path / "run", progress=False).run()
    rows = read_log(tmp_path / "run")
    assert any("charts/eval_throughput" in r for r in rows) and (tmp_path / "run" / "best.pt").exists()
    assert rows[-1]["charts/episodes"] >= 0 and rows[-1]["agent_steps"] == 2 * 8 * 8 * 4


def test_lifelong_training_takes_another_collision_system_and_evaluation_keeps_soft():
    from dataclasses import replace

    from srmt.config import preset
    from srmt.tasks import eval_env, make_train_env, train_map_cases

    cfg = replace(preset("follower-lifelong"), num_envs=2, agents=8, episode_steps=16)
    assert make_train_env(cfg).collision_system == "soft"
    assert make_train_env(replace(cfg, collisions="priority")).collision_system == "priority"
    assert eval_env(train_map_cases(cfg.task, 1, 16)[:2], observation="follower").collision_system == "soft"
    unknown, elsewhere = dict(collisions="hard"), dict(collisions="priority", task="bottleneck")
    for bad, message in ((unknown, "collisions: unknown value 'hard'"), (elsewhere, "collisions: only the lifelong")):
        with pytest.raises(ValueError, match=message):
            replace(cfg, **bad).validate()


def test_the_warehouse_is_the_published_map():
    from srmt.tasks.benchmark_maps import WFI_WAREHOUSE

    published = read_maps_yaml((DATA / "warehouse-maps.yaml").read_text())["wfi_warehouse"]
    assert published == WFI_WAREHOUSE and len(WFI_WAREHOUSE.split()) == 33
