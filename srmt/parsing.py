"""Command-line values, parsed strictly: comma-separated lists and counts written as the docs write
them (``2e7``). Imports nothing heavy, so that the CLI's help stays fast."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TypeVar

T = TypeVar("T")


def count(text: str) -> int:
    """A whole number of things (agent-steps, environments): ``20000000``, ``20_000_000`` or ``2e7``;
    ``2.5`` or ``1e-3`` are not whole and are refused."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"expected a whole number like 20000000 or 2e7, got {text!r}") from None
    if not value.is_integer():
        raise ValueError(f"expected a whole number like 20000000 or 2e7, got {text!r}")
    return int(value)


def parse_list(text: str, what: str, cast: Callable[[str], T] = str, valid: Iterable | None = None) -> list[T]:
    """``a,b,c`` as a list: no empty items (``a,,b``, a trailing comma), each item cast (a failing cast
    names the item) and, with ``valid``, each one of those names; duplicates are refused too."""
    items = [item.strip() for item in text.split(",")]
    if not text.strip() or any(not item for item in items):
        raise ValueError(f"{what}: expected a comma-separated list like a,b without empty items, got {text!r}")
    values = []
    for item in items:
        try:
            values.append(cast(item))
        except ValueError:
            kind = "integers" if cast in (int, count) else "values"
            raise ValueError(f"{what}: expected comma-separated {kind}, got {item!r} in {text!r}") from None
    if valid is not None:
        valid = list(valid)
        bad = [v for v in values if v not in valid]
        if bad:
            raise ValueError(f"{what}: unknown {', '.join(map(str, bad))}; valid: {', '.join(map(str, valid))}")
    repeated = sorted({str(v) for v in values if values.count(v) > 1})
    if repeated:
        raise ValueError(f"{what}: {', '.join(repeated)} given more than once in {text!r}")
    return values
