"""Shortest paths to each agent's current goal, as next-step fields on the canvas.

For an agent with goal g, ``next[c]`` is the cell to step to from cell c on a shortest path to g
(all moves cost 1, other agents ignored): the first neighbour, in POGEMA's move order up, down, left,
right, whose BFS distance to g is one less. ``next[g] = g``; unreachable cells and obstacles point to
themselves. Fields are computed by a BFS over a batch of (map, goal) pairs at once, cropped to the
map's own extent so a 1004-row corridor costs what it must, and cached by (map, goal): training on a
fixed map set hits the cache almost always.
"""

from __future__ import annotations

import torch

_BIG = 1 << 30


def _padded(free: torch.Tensor) -> tuple[torch.Tensor, int]:
    """(M, h, w) -> flat (M, (h+2)(w+2)) with a ring of obstacles, and the padded width."""
    M, h, w = free.shape
    padded = torch.zeros(M, h + 2, w + 2, dtype=torch.bool, device=free.device)
    padded[:, 1:-1, 1:-1] = free
    return padded.reshape(M, -1), w + 2


def _neighbours(d: torch.Tensor, W: int) -> list[torch.Tensor]:
    """The values of each cell's up, down, left and right neighbour (POGEMA's move order, also the
    tie-break order) on a padded flat grid; the padding ring keeps +-1 shifts from wrapping rows."""
    big = torch.full((d.shape[0], W), _BIG, dtype=d.dtype, device=d.device)
    ext = torch.cat([big, d, big], 1)
    return [ext[:, W + s : W + s + d.shape[1]] for s in (-W, W, -1, 1)]


def _bfs_padded(ok: torch.Tensor, W: int, goals: torch.Tensor, w: int) -> torch.Tensor:
    dist = torch.full_like(ok, _BIG, dtype=torch.int32)
    dist.scatter_(1, ((goals // w + 1) * W + goals % w + 1)[:, None], 0)
    while True:
        nd = torch.stack(_neighbours(dist, W)).amin(0) + 1
        new = torch.where(ok, torch.minimum(dist, nd), dist)
        if torch.equal(new, dist):
            return dist
        dist = new


def _unpad(x: torch.Tensor, h: int, w: int) -> torch.Tensor:
    return x.reshape(x.shape[0], h + 2, w + 2)[:, 1:-1, 1:-1].reshape(x.shape[0], -1)


def bfs_distances(free: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """Moves from every cell to the goal on ``free`` (M, h, w) bool maps, ``goals`` (M,) flat indices
    in h*w -> (M, h*w) int32; obstacles and unreachable cells get a huge value."""
    M, h, w = free.shape
    ok, W = _padded(free)
    return _unpad(_bfs_padded(ok, W, goals, w), h, w)


def bfs_next(free: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """Next-step fields for ``free`` (M, h, w) bool maps and ``goals`` (M,) flat indices in h*w.

    Returns (M, h*w) long flat indices. Cells outside the maps count as obstacles.
    """
    M, h, w = free.shape
    ok, W = _padded(free)
    dist = _bfs_padded(ok, W, goals, w)
    cells = torch.arange(ok.shape[1], device=free.device).expand(M, -1)
    nxt = cells.clone()
    chosen = torch.zeros_like(ok)
    for s, nb in zip((-W, W, -1, 1), _neighbours(dist, W)):
        take = ok & ~chosen & (dist < _BIG) & (dist > 0) & (nb == dist - 1)
        nxt = torch.where(take, cells + s, nxt)
        chosen |= take
    inner = _unpad(nxt, h, w)  # back from the padded (h+2, W) grid to (h, w) indices
    return (inner // W - 1) * w + inner % W - 1


class PathFields:
    """Per-agent next-step fields on an engine's canvas: ``next`` (B, N, cells + 1) long."""

    def __init__(self, env, cache_size: int = 8192):
        self.env = env
        self.next = torch.arange(env.cells + 1, device=env.device).repeat(env.B, env.N, 1)
        self._cache: dict[tuple[int, int], torch.Tensor] = {}
        self.cache_size = cache_size

    def step_target(self, cells: torch.Tensor) -> torch.Tensor:
        """Next cell on each agent's path from ``cells`` (B, N)."""
        return self.next.gather(2, cells[..., None]).squeeze(2)

    def refresh(self, b: torch.Tensor, n: torch.Tensor) -> None:
        """Recomputes the fields of agents ``(b[k], n[k])`` for their current goals."""
        env = self.env
        if len(b) == 0:
            return
        goals = env.goal[b, n].tolist()
        keys = [(env.map_keys[bi], g) for bi, g in zip(b.tolist(), goals)]
        missing: dict[tuple[int, int], int] = {}
        for k, key in enumerate(keys):
            if key not in self._cache and key not in missing:
                missing[key] = k
        if missing and len(self._cache) + len(missing) > self.cache_size:
            # Full: start over with just the fields this call needs (those cached a moment ago too).
            self._cache.clear()
            missing = {}
            for k, key in enumerate(keys):
                missing.setdefault(key, k)
        if missing:
            self._compute(list(missing), [int(b[k]) for k in missing.values()])
        self.next[b, n] = torch.stack([self._cache[key] for key in keys])

    def _compute(self, keys: list[tuple[int, int]], envs: list[int]) -> None:
        env = self.env
        r, W = env.r, env.W

        def to_canvas(free: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
            h, w = free.shape[1:]
            nxt = bfs_next(free, goals)  # (M, h*w) in map coordinates
            return (nxt // w + r) * W + nxt % w + r

        base = torch.arange(env.cells + 1, device=env.device)  # obstacles and the canvas outside point to themselves
        self._cache.update(map_fields(env, keys, envs, to_canvas, base))


def map_fields(env, keys: list[tuple[int, int]], envs: list[int], compute, base: torch.Tensor) -> dict:
    """Canvas fields (cells + 1,) for (map key, goal) ``keys``, the map of each being that of environment
    ``envs[k]``: ``compute(free (M, h, w), goals (M,) in map coordinates)`` gives each map cell's value,
    ``base`` every other cell's. Maps of one shape are computed in one batch."""
    r, W = env.r, env.W
    by_shape: dict[tuple[int, int], list[int]] = {}
    for k, e in enumerate(envs):
        by_shape.setdefault(env.layouts[e].shape, []).append(k)
    out = {}
    for (h, w), ks in by_shape.items():
        free = torch.stack([torch.from_numpy(~env.layouts[envs[k]].obstacles) for k in ks]).to(env.device)
        goal_flat = torch.tensor([keys[k][1] for k in ks], device=env.device)
        values = compute(free, (goal_flat // W - r) * w + goal_flat % W - r)  # (M, h*w)
        rows = torch.arange(h, device=env.device)[:, None] + r
        cols = torch.arange(w, device=env.device)[None, :] + r
        where = (rows * W + cols).reshape(-1)
        for j, k in enumerate(ks):
            field = base.clone()
            field[where] = values[j].to(field.dtype)
            out[keys[k]] = field
    return out
