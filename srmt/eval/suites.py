"""Evaluation suites: lists of cases (corridor length, test seed, episode limit, agents, task)."""

from __future__ import annotations

from collections.abc import Sequence

from ..parsing import parse_list
from ..tasks import MAP_SETS, TEST_SEEDS, Case, suite_name, test_episode_steps

__all__ = ["Case", "narrow_cases", "parse_indices", "parse_lengths", "suite_cases"]


def parse_lengths(text: str) -> list[int]:
    """Corridor lengths like ``5,100,1000``, each checked before any episode runs."""
    from ..tasks.bottleneck import check_length

    lengths = parse_list(text, "lengths", int)
    for L in lengths:
        try:
            check_length(L)
        except ValueError as err:
            raise ValueError(f"lengths: {str(err).removeprefix('length: ')}") from None
    return lengths


def parse_indices(text: str, what: str) -> list[int]:
    """Indices like ``0-15`` or ``3,7,9`` (ranges include both ends)."""
    out: list[int] = []
    for item in parse_list(text, what):
        first, dash, last = item.partition("-")
        try:
            out += list(range(int(first), int(last) + 1)) if dash else [int(item)]
        except ValueError:
            raise ValueError(f"{what}: expected numbers or ranges like 0-15,20, got {item!r} in {text!r}") from None
        if dash and int(last) < int(first):
            raise ValueError(f"{what}: the range {item!r} is empty")
    return out


def narrow_cases(
    cases: list[Case], agents: Sequence[int] | None = None, maps: Sequence[int] | None = None
) -> list[Case]:
    """The cases with those numbers of agents and those map numbers (a case's ``seed``: the lifelong map,
    the warehouse instance, the Bottleneck's test seed); a value the suite does not have is an error."""
    for values, field, what in ((agents, "agents", "agents"), (maps, "seed", "maps")):
        if values is None:
            continue
        have = sorted({getattr(c, field) for c in cases})
        missing = sorted(set(values) - set(have))
        if missing:
            contiguous = len(have) > 2 and have == list(range(have[0], have[-1] + 1))
            shown = f"{have[0]}-{have[-1]}" if contiguous else ", ".join(map(str, have))
            raise ValueError(f"{what}: the suite has no {', '.join(map(str, missing))}; it has {shown}")
        cases = [c for c in cases if getattr(c, field) in set(values)]
    return cases


def suite_cases(name: str, lengths: Sequence[int] | None = None, seeds: Sequence[int] = TEST_SEEDS) -> list[Case]:
    """A named map set's cases, or the test protocol on custom ``lengths`` (name ``custom``)."""
    if lengths is not None:
        return [Case(int(L), int(s), test_episode_steps(int(L))) for L in lengths for s in seeds]
    if suite_name(name) not in MAP_SETS:
        raise ValueError(f"suite: unknown name {name!r}; valid: {', '.join(MAP_SETS)} (or --lengths)")
    return MAP_SETS[suite_name(name)].cases()
