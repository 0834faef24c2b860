"""The benchmarks' rate measurement."""

import itertools

import pytest

from srmt import bench


def test_calls_per_second_reports_the_best_window(monkeypatch):
    # A fake clock: each call of fn takes 1/8 s during the first second, then 1/16 s (exact in binary).
    now = [0.0]
    durations = iter(())
    monkeypatch.setattr(bench.time, "perf_counter", lambda: now[0])

    def fn():
        now[0] += next(durations)

    def slow_then_fast():
        return itertools.chain([0.125] * 8, itertools.repeat(0.0625))

    now[0], durations = 0.0, slow_then_fast()
    assert bench.calls_per_second(fn, 3.0, warmup=0, windows=1) == pytest.approx(40 / 3)  # 8 slow + 32 fast calls
    now[0], durations = 0.0, slow_then_fast()
    assert bench.calls_per_second(fn, 3.0, warmup=0, windows=3) == 16.0  # windows of 8, 16 and 16 calls
    now[0], durations = 0.0, itertools.repeat(5.0)  # a call longer than a window still counts once
    assert bench.calls_per_second(fn, 3.0, warmup=1, windows=3) == 0.2


def test_train_bench_keeps_the_thread_count_it_is_given(capsys):
    import json

    import torch

    from srmt.threads import cpu_count

    before = torch.get_num_threads()
    # one thread more than the cores: never what the adaptive count picks, so a trainer that replaced
    # the bench's setting with its own would show here
    wanted = cpu_count() + 1
    try:
        bench.run_train_bench(seconds=0.05, preset_name="smoke", as_json=True, cores=("gru",), threads=wanted)
        header = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert header["torch_threads"] == wanted and header["results"][0]["train_agent_steps_per_s"] > 0
    finally:
        torch.set_num_threads(before)


def test_expert_bench_times_the_planning_of_both_pibts(capsys):
    import json

    rows = bench.run_expert_bench(seconds=0.03, as_json=True, envs=2, agents=8)
    assert [r["expert"] for r in rows] == ["pibt-c", "pibt-python"]
    assert all(r["labelled_agent_steps_per_s"] > 0 for r in rows)
    header = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert header["bench"] == "expert" and (header["envs"], header["agents"]) == (2, 8)
