"""Evaluation suites: lists of (corridor length, test seed, episode limit)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

from ..envs.tasks import TEST_LENGTHS, TEST_SEEDS, TRAIN_EPISODE_STEPS, TRAIN_LENGTHS, test_episode_steps


class Case(NamedTuple):
    length: int
    seed: int
    max_steps: int


QUICK_LENGTHS = (5, 20, 50, 100, 200)
SUITES = {
    "bottleneck-test": lambda: [Case(L, s, test_episode_steps(L)) for L in TEST_LENGTHS for s in TEST_SEEDS],
    "bottleneck-train": lambda: [Case(L, s, TRAIN_EPISODE_STEPS) for L in TRAIN_LENGTHS for s in TEST_SEEDS],
    "bottleneck-quick": lambda: [Case(L, s, test_episode_steps(L)) for L in QUICK_LENGTHS for s in TEST_SEEDS],
}


def parse_lengths(text: str) -> list[int]:
    try:
        lengths = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"lengths: expected comma-separated integers like 5,100,1000, got {text!r}") from None
    if not lengths or any(L < 1 for L in lengths):
        raise ValueError(f"lengths: corridor lengths must be integers >= 1, got {text!r}")
    return lengths


def suite_cases(name: str, lengths: Sequence[int] | None = None, seeds: Sequence[int] = TEST_SEEDS) -> list[Case]:
    """A named suite, or the test protocol on custom ``lengths`` (name ``custom``)."""
    if lengths is not None:
        return [Case(int(L), int(s), test_episode_steps(int(L))) for L in lengths for s in seeds]
    if name not in SUITES:
        raise ValueError(f"suite: unknown name {name!r}; valid: {', '.join(SUITES)} (or --lengths)")
    return SUITES[name]()
