"""Unseen geometries: two-room tasks whose connection is not the Bottleneck's straight corridor, to test
what the Bottleneck's policies learnt (zero-shot; nothing trains on them). Suite ``bottleneck-shapes``.

Every map is 9 cells wide (the Bottleneck's width; the ``rooms`` family's lower room is deeper): a top room
of 2 free rows, a band of ``L`` wall rows that the family cuts its passage through, a bottom room. The
engine settings, observation and reward are the Bottleneck's, so any Bottleneck or crowd checkpoint plays
them. Families (passage cells per band row; see docs/shapes.png):

- ``zigzag``: one corridor one cell wide that turns every four rows, between columns 2 and 6 (each turn a
  row of five cells): ``L + 4 * floor((L - 1) / 4)`` cells from room to room;
- ``parallel``: two corridors, a straight one at column 1 (``L`` cells) and one zig-zagging between
  columns 5 and 7, turning every three rows (``L + 2 * floor((L - 1) / 3)`` cells);
- ``bay``: the straight corridor at column 4 with one passing cell beside it (column 5) in its middle row;
- ``branch``: the straight corridor with a dead-end side branch of three cells (columns 1-3) in its middle
  row;
- ``rooms``: the straight corridor between rooms of unequal size, 2 rows above and 5 below.

Instance for (family, L, seed): with ``default_rng(seed)``, agent 0's start in the top room, agent 1's in
the bottom room, then agent 0's goal in the bottom room and agent 1's in the top room, each a ``choice``
among the room's cells. Episode limit ``2 P + 100``, ``P`` the shortest passage's cells from room to room
(the Bottleneck's ``2 L + 100``, where ``P = L``).
"""

from __future__ import annotations

import numpy as np

from ..envs.layout import Layout, make_layout
from .bottleneck import BOTTLENECK_WIDTH, CORRIDOR_COL, ENGINE_SETTINGS, check_length
from .case import Case
from .task import Task

FAMILIES = ("zigzag", "parallel", "bay", "branch", "rooms")
SHAPE_LENGTHS = (5, 10, 20, 40)
ROOM_ROWS = 2
BIG_ROOM_ROWS = 5  # the rooms family's bottom room


def _zigzag(band: np.ndarray, period: int, cols: tuple[int, int]) -> None:
    """Cuts into ``band`` (L, W) a corridor that runs down column ``cols[0]``, turns along a whole row to
    ``cols[1]`` every ``period`` rows, runs down there, turns back, ...; the last row is never a turn."""
    L = band.shape[0]
    for r in range(L):
        k = r // period
        if r % period == period - 1 and r != L - 1:
            band[r, min(cols) : max(cols) + 1] = False
        else:
            band[r, cols[k % 2]] = False


def shape_grid(family: str, length: int) -> tuple[np.ndarray, int, int]:
    """The family's obstacles (rows, 9) bool, and the numbers of rows of its top and bottom rooms."""
    check_length(length)
    if family not in FAMILIES:
        raise ValueError(f"family: unknown shape {family!r}; valid: {', '.join(FAMILIES)}")
    bottom = BIG_ROOM_ROWS if family == "rooms" else ROOM_ROWS
    band = np.ones((length, BOTTLENECK_WIDTH), dtype=bool)
    middle = length // 2
    if family == "zigzag":
        _zigzag(band, 4, (2, 6))
    elif family == "parallel":
        band[:, 1] = False
        _zigzag(band, 3, (7, 5))
    else:
        band[:, CORRIDOR_COL] = False
        if family == "bay":
            band[middle, CORRIDOR_COL + 1] = False
        elif family == "branch":
            band[middle, 1:CORRIDOR_COL] = False
    grid = np.zeros((ROOM_ROWS + length + bottom, BOTTLENECK_WIDTH), dtype=bool)
    grid[ROOM_ROWS : ROOM_ROWS + length] = band
    return grid, ROOM_ROWS, bottom


def passage_cells(family: str, length: int) -> int:
    """``P``: the cells of the shortest passage between the rooms (BFS from the top room's last row)."""
    grid, top, bottom = shape_grid(family, length)
    free = ~grid
    frontier = {(top - 1, c) for c in range(grid.shape[1])}
    seen, steps = set(frontier), 0
    target = top + length  # the bottom room's first row
    while frontier:
        if any(r == target for r, _ in frontier):
            return steps - 1
        nxt = set()
        for r, c in frontier:
            for q in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if 0 <= q[0] < grid.shape[0] and 0 <= q[1] < grid.shape[1] and free[q] and q not in seen:
                    seen.add(q)
                    nxt.add(q)
        frontier, steps = nxt, steps + 1
    raise AssertionError(f"{family} L={length}: no passage between the rooms")  # a generator bug


def shape_episode_steps(family: str, length: int) -> int:
    return 2 * passage_cells(family, length) + 100


def shape_starts_goals(family: str, length: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    grid, top, bottom = shape_grid(family, length)
    rng = np.random.default_rng(seed)
    W = grid.shape[1]
    top_cells = [(r, c) for r in range(top) for c in range(W)]
    bottom_cells = [(r, c) for r in range(grid.shape[0] - bottom, grid.shape[0]) for c in range(W)]

    def draw(cells: list[tuple[int, int]]) -> list[int]:
        return list(cells[int(rng.choice(len(cells)))])

    a0, a1, g0, g1 = draw(top_cells), draw(bottom_cells), draw(bottom_cells), draw(top_cells)
    return np.array([a0, a1], np.int64), np.array([g0, g1], np.int64)


def shape_layout(family: str, length: int, seed: int | None, max_episode_steps: int) -> Layout:
    grid, _, _ = shape_grid(family, length)
    starts, goals = shape_starts_goals(family, length, seed)
    return make_layout(grid, starts, goals, max_episode_steps=max_episode_steps)


class ShapeTask(Task):
    """One unseen geometry's family (``shapes-<family>``), under the Bottleneck's rules; nothing trains on it."""

    settings = ENGINE_SETTINGS

    def __init__(self, family: str):
        self.family = family
        self.name = f"shapes-{family}"

    def layout(self, case: Case) -> Layout:
        return shape_layout(self.family, case.length, case.seed, case.max_steps)

    def episode_steps(self, length: int, agents: int = 2) -> int:
        return shape_episode_steps(self.family, length)

    def record_grid(self, case: Case) -> dict:  # the family is a column of the tables
        return {"map_name": f"{self.family}-L{case.length}", "family": self.family, "corridor_length": case.length,
                "seed": case.seed}  # fmt: skip


SHAPE_TASKS = tuple(ShapeTask(f) for f in FAMILIES)
