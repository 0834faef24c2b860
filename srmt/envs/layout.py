"""One environment instance as plain numpy data: the map, the starts and the goals.

Coordinates are ``(row, col)`` with row 0 at the top, as POGEMA's ``(x, y)``. Everything here runs
once per episode on the CPU; the batched engine (``grid.py``) turns layouts into tensors.

The random generators reproduce POGEMA 1.4.0's random streams (``numpy.random.default_rng(seed)``
draws in the same order), so a seed gives the same instance here as in the ``pogema`` package.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

FREE_CHARS = {"."}
OBSTACLE_CHARS = {"#"}


@dataclass(frozen=True)
class Layout:
    """A single environment instance.

    ``goals`` holds a sequence per agent: ``(N, K, 2)``. K is 1 for ``finish``/``nothing``; for
    lifelong (``restart``) runs the agent walks through its sequence, cycling after the last goal as
    POGEMA does with given sequences.
    """

    obstacles: np.ndarray  # (H, W) bool
    starts: np.ndarray  # (N, 2) int64
    goals: np.ndarray  # (N, K, 2) int64
    max_episode_steps: int = 64

    @property
    def num_agents(self) -> int:
        return int(self.starts.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.obstacles.shape[0]), int(self.obstacles.shape[1])


def parse_ascii(text: str) -> tuple[np.ndarray, list[tuple[int, int]], list[tuple[int, int]]]:
    """Reads a POGEMA ASCII map: ``.`` free, ``#`` obstacle, ``a``..``z`` an agent's start and the
    same capital letter its goal. Rows are separated by white space, as POGEMA splits them.

    Returns ``(obstacles (H, W) bool, starts, goals)``; agents are ordered by letter.
    """
    rows = text.split()
    if not rows:
        raise ValueError("map: the map is empty")
    width = len(rows[0])
    starts: dict[str, tuple[int, int]] = {}
    goals: dict[str, tuple[int, int]] = {}
    grid = np.zeros((len(rows), width), dtype=bool)
    for r, line in enumerate(rows):
        if len(line) != width:
            raise ValueError(f"map: row {r} has {len(line)} cells, row 0 has {width} (the map is ragged)")
        for c, ch in enumerate(line):
            if ch in OBSTACLE_CHARS:
                grid[r, c] = True
            elif ch in FREE_CHARS:
                pass
            elif "a" <= ch <= "z":
                if ch in starts:
                    raise ValueError(f"map: agent '{ch}' appears twice")
                starts[ch] = (r, c)
            elif "A" <= ch <= "Z":
                if ch.lower() in goals:
                    raise ValueError(f"map: goal '{ch}' appears twice")
                goals[ch.lower()] = (r, c)
            else:
                raise ValueError(f"map: unknown character {ch!r} at row {r}, col {c} (use . # a-z A-Z)")
    if sorted(starts) != sorted(goals):
        raise ValueError(f"map: agents {sorted(starts)} and goals {sorted(g.upper() for g in goals)} do not match")
    names = sorted(starts)
    return grid, [starts[n] for n in names], [goals[n] for n in names]


def as_obstacles(grid: np.ndarray | str) -> np.ndarray:
    """A map given as an ASCII string or an array (non-zero = obstacle) as a (H, W) bool array."""
    if isinstance(grid, str):
        return parse_ascii(grid)[0]
    arr = np.asarray(grid)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"map: expected a non-empty 2-D array, got shape {arr.shape}")
    return arr.astype(bool)


def component_labels(obstacles: np.ndarray) -> np.ndarray:
    """4-connected components of the free cells: (H, W) int32, -1 on obstacles, labels from 0."""
    h, w = obstacles.shape
    labels = np.full((h, w), -1, dtype=np.int32)
    free = ~obstacles
    current = 0
    for r0, c0 in zip(*np.nonzero(free)):
        if labels[r0, c0] >= 0:
            continue
        labels[r0, c0] = current
        queue = deque([(r0, c0)])
        while queue:
            r, c = queue.popleft()
            for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if 0 <= nr < h and 0 <= nc < w and free[nr, nc] and labels[nr, nc] < 0:
                    labels[nr, nc] = current
                    queue.append((nr, nc))
        current += 1
    return labels


def make_layout(
    grid: np.ndarray | str,
    starts=None,
    goals=None,
    max_episode_steps: int = 64,
) -> Layout:
    """Builds and validates a layout. ``goals`` is ``(N, 2)`` or, for lifelong runs, ``(N, K, 2)``.
    Starts and goals default to the letters of an ASCII map."""
    if isinstance(grid, str):
        obstacles, map_starts, map_goals = parse_ascii(grid)
        if starts is None and goals is None:
            starts, goals = map_starts, map_goals
    else:
        obstacles = as_obstacles(grid)
    if starts is None or goals is None:
        raise ValueError("starts/goals: both must be given (or written into the ASCII map)")
    if not len(starts):
        raise ValueError("map: no agents; mark each agent's start with a lower-case letter (a-z) and its goal "
                         "with the same letter in upper case (A-Z)")  # fmt: skip
    starts_arr = np.asarray(starts, dtype=np.int64).reshape(-1, 2) if len(starts) else np.zeros((0, 2), np.int64)
    goals_arr = np.asarray(goals, dtype=np.int64)
    if goals_arr.ndim == 2:
        goals_arr = goals_arr[:, None, :]
    if goals_arr.ndim != 3 or goals_arr.shape[-1] != 2 or goals_arr.shape[0] != starts_arr.shape[0]:
        raise ValueError(
            f"goals: expected shape ({starts_arr.shape[0]}, 2) or ({starts_arr.shape[0]}, K, 2), "
            f"got {tuple(goals_arr.shape)}"
        )
    layout = Layout(obstacles, starts_arr, goals_arr, int(max_episode_steps))
    validate_layout(layout)
    return layout


def validate_layout(layout: Layout) -> None:
    """Raises ValueError naming the first thing wrong with a layout."""
    obstacles, starts, goals = layout.obstacles, layout.starts, layout.goals
    h, w = obstacles.shape
    if h == 0 or w == 0:
        raise ValueError("map: the map is empty")
    n = starts.shape[0]
    if n == 0:
        raise ValueError("starts: no agents")
    if n > int((~obstacles).sum()):
        raise ValueError(f"num_agents: {n} agents but only {int((~obstacles).sum())} free cells")
    if layout.max_episode_steps < 1:
        raise ValueError(f"max_episode_steps: must be >= 1, got {layout.max_episode_steps}")
    for name, cells in (("starts", starts), ("goals", goals.reshape(-1, 2))):
        for r, c in cells:
            if not (0 <= r < h and 0 <= c < w):
                raise ValueError(f"{name}: cell ({r}, {c}) is outside the {h}x{w} map")
            if obstacles[r, c]:
                raise ValueError(f"{name}: cell ({r}, {c}) is an obstacle")
    seen: dict[tuple[int, int], int] = {}
    for i, (r, c) in enumerate(starts):
        if (int(r), int(c)) in seen:
            raise ValueError(f"starts: agents {seen[(int(r), int(c))]} and {i} both start on ({r}, {c})")
        seen[(int(r), int(c))] = i
    labels = component_labels(obstacles)
    for i in range(n):
        comp = labels[starts[i, 0], starts[i, 1]]
        for r, c in goals[i]:
            if labels[r, c] != comp:
                start = tuple(int(v) for v in starts[i])
                raise ValueError(f"goals: goal ({r}, {c}) of agent {i} is unreachable from its start {start}")


# ---------------------------------------------------------------------------------------------
# Random instances with POGEMA 1.4.0's random streams.


def random_obstacles(height: int, width: int, density: float, seed: int | None) -> np.ndarray:
    """Each cell an obstacle with probability ``density`` (POGEMA's ``generate_obstacles``)."""
    if not 0.0 <= density <= 1.0:
        raise ValueError(f"density: must be in [0, 1], got {density}")
    return np.random.default_rng(seed).binomial(1, density, (height, width)).astype(bool)


def random_starts_goals(obstacles: np.ndarray, num_agents: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals in shared connected components, drawn as POGEMA's
    ``generate_positions_and_targets_fast`` draws them: the free cells are shuffled once; walking
    that order, a cell becomes the goal of the oldest-waiting start of its component if there is one,
    else (while starts are still needed) a new start, provided its component has two cells to spare.
    Returns ``(starts (N, 2), goals (N, 2))``.
    """
    labels = component_labels(obstacles)
    sizes = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, np.int64)
    order = [(r, c) for r, c in zip(*np.nonzero(labels >= 0))]
    np.random.default_rng(seed).shuffle(order)
    spare = sizes.astype(np.int64).copy()
    waiting: list[list[int]] = [[] for _ in range(len(sizes))]
    starts: list[tuple[int, int]] = []
    goals: list[tuple[int, int] | None] = [None] * num_agents
    matched = 0
    for r, c in order:
        comp = labels[r, c]
        if waiting[comp]:
            # POGEMA serves the most recent request of the component first (a stack).
            goals[waiting[comp].pop()] = (int(r), int(c))
            matched += 1
            continue
        if len(starts) >= num_agents:
            if matched >= num_agents:
                break
            continue
        if spare[comp] >= 2:
            spare[comp] -= 2
            waiting[comp].append(len(starts))
            starts.append((int(r), int(c)))
    if len(starts) < num_agents or any(g is None for g in goals):
        raise ValueError(f"num_agents: cannot place {num_agents} agents with goals on this map")
    return np.asarray(starts, np.int64), np.asarray(goals, np.int64)


def lifelong_goal_sequences(
    obstacles: np.ndarray,
    first_goals: np.ndarray,
    seed: int | None,
    length: int,
    targets: np.ndarray | None = None,
    obs_radius: int = 0,
) -> np.ndarray:
    """Goal sequences for ``restart`` episodes, as POGEMA 1.4.0 draws them: one generator per agent
    seeded from ``default_rng(seed)``; each next goal is a uniform cell of the agent's component (in
    row-major order), redrawn while it equals the goal just reached, or a cell of ``targets`` (K, 2) in
    their order when the map lists its possible targets. Returns ``(N, length, 2)``.

    With ``targets`` POGEMA compares the drawn cell (map coordinates) with the agent's position in its
    padded coordinates, ``obs_radius`` rows and columns further: so it may draw the goal just reached
    again, and redraws the cell ``(r, r)`` past it instead. Reproduced as it is, so that the benchmark's
    warehouse episodes are POGEMA's.

    ``length = max_episode_steps + 1`` is always enough: every goal after the first costs a step.
    """
    n = first_goals.shape[0]
    labels = component_labels(obstacles) if targets is None else None
    seeds = np.random.default_rng(seed).integers(np.iinfo(np.int32).max, size=n)
    out = np.empty((n, length, 2), dtype=np.int64)
    cells_of: dict[int, np.ndarray] = {}
    for i in range(n):
        if targets is not None:
            cells = targets
        else:
            comp = int(labels[first_goals[i, 0], first_goals[i, 1]])
            if comp not in cells_of:
                cells_of[comp] = np.argwhere(labels == comp)  # row-major, as POGEMA lists them
            cells = cells_of[comp]
        if len(cells) < 2 and length > 1:
            raise ValueError(f"goals: agent {i}'s component has a single cell, no new goal can be drawn")
        rng = np.random.default_rng(seeds[i])
        out[i, 0] = first_goals[i]
        shift = obs_radius if targets is not None else 0
        k = 1
        while k < length:
            # Batched draws give the same stream as POGEMA's one-at-a-time ``choice``.
            for idx in rng.integers(0, len(cells), size=2 * (length - k) + 8):
                cell = cells[idx]
                if cell[0] == out[i, k - 1, 0] + shift and cell[1] == out[i, k - 1, 1] + shift:
                    continue
                out[i, k] = cell
                k += 1
                if k == length:
                    break
    return out
