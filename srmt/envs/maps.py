"""Maps: the Bottleneck generator and its instances (SPEC section 3).

The Bottleneck map is 9 cells wide: two free rows (the top room), ``L`` rows of ``####.####`` (a
corridor one cell wide at column 4), two free rows (the bottom room); ``L + 4`` rows in all.
"""

from __future__ import annotations

import numpy as np

from .layout import Layout, make_layout

BOTTLENECK_WIDTH = 9
CORRIDOR_COL = 4


def bottleneck_obstacles(length: int) -> np.ndarray:
    """(L + 4, 9) bool obstacle array of the Bottleneck map with corridor length ``length``."""
    if not isinstance(length, (int, np.integer)) or length < 1:
        raise ValueError(f"length: the corridor length must be an integer >= 1, got {length!r}")
    grid = np.zeros((length + 4, BOTTLENECK_WIDTH), dtype=bool)
    grid[2 : length + 2, :] = True
    grid[2 : length + 2, CORRIDOR_COL] = False
    return grid


def bottleneck_ascii(length: int) -> str:
    return "\n".join("".join("#" if v else "." for v in row) for row in bottleneck_obstacles(length))


def bottleneck_starts_goals(length: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The reference's instance for ``seed``: agent 0 from the top room to the bottom room, agent 1
    the other way. Drawn with ``default_rng(seed)``, one ``choice`` per coordinate in the order
    a0.row, a0.col, a1.row, a1.col, g0.row, g0.col, g1.row, g1.col."""
    rng = np.random.default_rng(seed)
    top, bottom, cols = range(0, 2), range(length + 2, length + 4), range(BOTTLENECK_WIDTH)

    def draw(rows: range) -> list[int]:
        return [int(rng.choice(rows, 1)[0]), int(rng.choice(cols, 1)[0])]

    a0, a1, g0, g1 = draw(top), draw(bottom), draw(bottom), draw(top)
    return np.array([a0, a1], np.int64), np.array([g0, g1], np.int64)


def bottleneck_layout(length: int, seed: int | None, max_episode_steps: int) -> Layout:
    starts, goals = bottleneck_starts_goals(length, seed)
    return make_layout(bottleneck_obstacles(length), starts, goals, max_episode_steps=max_episode_steps)
