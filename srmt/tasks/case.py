"""One evaluation episode of any task."""

from __future__ import annotations

from typing import NamedTuple


class Case(NamedTuple):
    """One evaluation episode: a map and instance of a task, and its episode limit."""

    length: int
    seed: int
    max_steps: int
    agents: int = 2
    task: str = "bottleneck"  # bottleneck | crowd | lifelong-mazes | lifelong-random (seed: the map's)
