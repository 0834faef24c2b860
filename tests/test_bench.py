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
