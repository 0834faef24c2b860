"""Evaluation suites: lists of cases (corridor length, test seed, episode limit, agents, task)."""

from __future__ import annotations

from collections.abc import Sequence

from ..tasks import MAP_SETS, TEST_SEEDS, Case, suite_name, test_episode_steps

__all__ = ["Case", "parse_lengths", "suite_cases"]


def parse_lengths(text: str) -> list[int]:
    try:
        lengths = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"lengths: expected comma-separated integers like 5,100,1000, got {text!r}") from None
    if not lengths or any(L < 1 for L in lengths):
        raise ValueError(f"lengths: corridor lengths must be integers >= 1, got {text!r}")
    return lengths


def suite_cases(name: str, lengths: Sequence[int] | None = None, seeds: Sequence[int] = TEST_SEEDS) -> list[Case]:
    """A named map set's cases, or the test protocol on custom ``lengths`` (name ``custom``)."""
    if lengths is not None:
        return [Case(int(L), int(s), test_episode_steps(int(L))) for L in lengths for s in seeds]
    if suite_name(name) not in MAP_SETS:
        raise ValueError(f"suite: unknown name {name!r}; valid: {', '.join(MAP_SETS)} (or --lengths)")
    return MAP_SETS[suite_name(name)].cases()
