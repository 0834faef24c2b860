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


def bfs_next(free: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """Next-step fields for ``free`` (M, h, w) bool maps and ``goals`` (M,) flat indices in h*w.

    Returns (M, h*w) long flat indices. Cells outside the maps count as obstacles.
    """
    M, h, w = free.shape
    W = w + 2
    padded = torch.zeros(M, h + 2, W, dtype=torch.bool, device=free.device)
    padded[:, 1:-1, 1:-1] = free
    ok = padded.reshape(M, -1)
    grow, gcol = goals // w, goals % w
    g = (grow + 1) * W + gcol + 1
    dist = torch.full_like(ok, _BIG, dtype=torch.int32)
    dist.scatter_(1, g[:, None], 0)
    big = torch.full((M, W), _BIG, dtype=torch.int32, device=free.device)
    shifts = (-W, W, -1, 1)  # up, down, left, right: POGEMA's move order, also the tie-break order

    def neighbours(d: torch.Tensor) -> list[torch.Tensor]:
        ext = torch.cat([big, d, big], 1)  # the map's padding ring keeps +-1 shifts from wrapping rows
        return [ext[:, W + s : W + s + d.shape[1]] for s in shifts]

    while True:
        nd = torch.stack(neighbours(dist)).amin(0) + 1
        new = torch.where(ok, torch.minimum(dist, nd), dist)
        if torch.equal(new, dist):
            break
        dist = new
    cells = torch.arange(ok.shape[1], device=free.device).expand(M, -1)
    nxt = cells.clone()
    chosen = torch.zeros_like(ok)
    for s, nb in zip(shifts, neighbours(dist)):
        take = ok & ~chosen & (dist < _BIG) & (dist > 0) & (nb == dist - 1)
        nxt = torch.where(take, cells + s, nxt)
        chosen |= take
    # Back from the padded (h+2, W) grid to (h, w) indices.
    inner = nxt.reshape(M, h + 2, W)[:, 1:-1, 1:-1].reshape(M, -1)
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
        by_shape: dict[tuple[int, int], list[int]] = {}
        for k, e in enumerate(envs):
            by_shape.setdefault(env.layouts[e].shape, []).append(k)
        for (h, w), ks in by_shape.items():
            free = torch.stack([torch.from_numpy(~env.layouts[envs[k]].obstacles) for k in ks]).to(env.device)
            goal_flat = torch.tensor([keys[k][1] for k in ks], device=env.device)
            goals = (goal_flat // W - r) * w + goal_flat % W - r
            nxt = bfs_next(free, goals)  # (M, h*w) in map coordinates
            canvas = (nxt // w + r) * W + nxt % w + r
            rows = torch.arange(h, device=env.device)[:, None] + r
            cols = torch.arange(w, device=env.device)[None, :] + r
            where = (rows * W + cols).reshape(-1)
            for j, k in enumerate(ks):
                field = torch.arange(env.cells + 1, device=env.device)
                field[where] = canvas[j]
                self._cache[keys[k]] = field
