"""Follower's planner (Skrynnik et al., "Learn to Follow", AAAI 2024) for the engine: per agent, a path on
the global static map that avoids where the agent has seen others, instead of the shortest path that
ignores everyone.

Each step, for every agent not standing on its goal:

1. a new goal resets the agent's record of seen agents and recomputes its heuristic ``h``, a Dijkstra from
   the goal in which entering a cell costs its static penalty;
2. every cell of the agent's window (radius ``env.r``, POGEMA's agent board, its own cell left out) that
   holds an agent adds 1 to the agent's count of that cell;
3. A* from the agent's cell to its goal, entering cell ``n`` costing ``penalty[n] + seen[n]``, gives the path
   (``dynamic_cost`` weighs ``seen``: 1 as published, 0 for none).

The static penalty of a free cell is ``max_mean / mean``, ``mean`` its mean BFS distance to all other
reachable cells and ``max_mean`` the largest over the map, so the cells in the middle of everything, where
paths crowd, cost up to ``max_mean / min_mean`` and the remote ones 1. The path's cells inside the window
(from the agent's own, until the path first leaves it) are what the ``follower`` observation marks; its
second cell, the *waypoint*, is what the ``follower`` reward pays +0.01 for reaching on the next step.

The paths are the published planner's (``follower_cpp/planner.h`` of AIRI-Institute/learn-to-follow),
tie-breaks included: float32 costs summed in its order, its open list's exact heap order (libstdc++'s), its
quirks (the start's own g stays unset, so a neighbour can push it again; the search stops at the first pop
of the goal, stale or not). Agents on their goal keep their last path, as the published wrapper skips them.

``planner.c`` runs it batched over environments and agents on torch's threads; ``reference_*`` below is
the same algorithm in plain Python, the fallback without a C compiler and the tests' reference.
Cost per step: one A* per agent (~441 cells on a 21 x 21 maze), measured by ``srmt bench planner``.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np
import torch

from ..native import clib

INF_COST = np.float32(1e9)


class _Planner(ctypes.Structure):  # planner.c's Planner
    _fields_ = [("N", ctypes.c_int64), ("W", ctypes.c_int64), ("cells", ctypes.c_int64), ("R", ctypes.c_int64),
                ("L", ctypes.c_int64), ("static_cost", ctypes.c_int), ("dynamic_cost", ctypes.c_float)]  # fmt: skip


@functools.cache
def _library() -> ctypes.CDLL | None:
    return clib.build(Path(__file__).with_name("planner.c"), ("planner_parts", "static_penalties"))


class FollowerPlanner:
    """Planner state of every agent of a ``GridEnv``: ``path`` (B, N, L) canvas cells from the agent's own
    (``path_len`` (B, N) of them valid, 0 where its goal is unreachable), ``waypoint`` (B, N) the path's
    second cell (the goal where there is no path). ``L = (2 env.r + 1)^2``, the most a window holds."""

    def __init__(self, env, static_cost: bool = True, dynamic_cost: float = 1.0, cache_size: int = 4096):
        self.env = env
        self.static_cost, self.dynamic_cost = static_cost, dynamic_cost
        B, N, cells = env.B, env.N, env.cells
        self.L = (2 * env.r + 1) ** 2
        self.seen = torch.zeros(B, N, cells)
        self.h = torch.zeros(B, N, cells)
        self.h_goal = torch.full((B, N), -1, dtype=torch.long)
        self.path = torch.zeros(B, N, self.L, dtype=torch.long)
        self.path_len = torch.zeros(B, N, dtype=torch.long)
        self.waypoint = torch.zeros(B, N, dtype=torch.long)
        self.penalty = torch.ones(B, cells)
        self._penalties: dict[int, torch.Tensor] = {}  # map key -> (cells,) float32
        self.cache_size = cache_size

    def _ctx(self) -> _Planner:
        env = self.env
        return _Planner(env.N, env.W, env.cells, env.r, self.L, int(self.static_cost), float(self.dynamic_cost))

    def reset(self, ids: torch.Tensor) -> None:
        """Fresh planners for environments ``ids`` (at an episode's start, after the engine's reset)."""
        env = self.env
        for b in ids.tolist():
            key = env.map_keys[b]
            if key not in self._penalties:
                if len(self._penalties) >= self.cache_size:
                    self._penalties.clear()
                self._penalties[key] = self._static_penalty(b)
            self.penalty[b] = self._penalties[key]
        self.seen[ids] = 0.0
        self.h_goal[ids] = -1
        self.path_len[ids] = 0
        mask = torch.zeros(env.B, dtype=torch.bool)
        mask[ids] = True
        self.update(mask)

    def _static_penalty(self, b: int) -> torch.Tensor:
        env = self.env
        obstacles = env.obstacles[b, : env.cells].contiguous().cpu()
        h, w = env.layouts[b].shape
        if not self.static_cost:
            return torch.ones(env.cells)
        lib = _library()
        if lib is None:
            return torch.from_numpy(reference_static_penalty(obstacles.numpy().reshape(env.H, env.W), env.r, h, w))
        out = torch.empty(env.cells)
        lib.static_penalties(ctypes.byref(self._ctx()), ctypes.c_int64(env.r), ctypes.c_int64(h), ctypes.c_int64(w),
                             clib.ptr(obstacles), clib.ptr(out))  # fmt: skip
        return out

    def update(self, envs: torch.Tensor | None = None) -> None:
        """Plans for every active agent not on its goal (of environments ``envs`` (B,) bool, or all)."""
        env = self.env
        update = env.active & (env.pos != env.goal)
        if envs is not None:
            update &= envs.to(update.device)[:, None]
        pos, goal, update = env.pos.cpu().contiguous(), env.goal.cpu().contiguous(), update.cpu().contiguous()
        lib = _library()
        if lib is None:
            self._update_reference(pos, goal, update)
            return
        planes = env.planes.cpu().contiguous()
        args = [clib.ptr(t) for t in (planes, self.penalty, pos, goal, update.view(torch.uint8), self.seen, self.h,
                                      self.h_goal, self.path, self.path_len, self.waypoint)]  # fmt: skip
        clib.run(lib.planner_parts, self._ctx(), clib.split(env.B), args)

    def _update_reference(self, pos: torch.Tensor, goal: torch.Tensor, update: torch.Tensor) -> None:
        env = self.env
        planes = env.planes.cpu().numpy()
        for b, n in update.nonzero().tolist():
            obst, board = planes[b, 0, : env.cells], planes[b, 1, : env.cells]
            seen, h = self.seen[b, n].numpy(), self.h[b, n].numpy()
            p, g = int(pos[b, n]), int(goal[b, n])
            if int(self.h_goal[b, n]) != g:
                seen[:] = 0.0
                h[:] = reference_goal_distances(obst, self.penalty[b].numpy(), g, env.W, self.static_cost)
                self.h_goal[b, n] = g
            r, W = env.r, env.W
            for dr in range(-r, r + 1):
                for dc in range(-r, r + 1):
                    q = p + dr * W + dc
                    if (dr or dc) and board[q] != 0.0:
                        seen[q] += np.float32(1.0)
            cost = self.penalty[b].numpy() if self.static_cost else np.ones_like(seen)
            if self.dynamic_cost:
                cost = cost + np.float32(self.dynamic_cost) * seen
            full = reference_astar(obst, cost, h, p, g, W)
            self.waypoint[b, n] = full[1] if len(full) > 1 else g
            window = window_prefix(full, p, r, W)
            self.path_len[b, n] = len(window)
            self.path[b, n, : len(window)] = torch.tensor(window, dtype=torch.long)


def window_prefix(path: list[int], start: int, r: int, W: int) -> list[int]:
    """The cells of ``path`` (flat, from ``start``) until it first leaves the radius-``r`` window."""
    out = []
    for x in path:
        if abs(x // W - start // W) > r or abs(x % W - start % W) > r:
            break
        out.append(x)
    return out


# ------------------------------------------------------------------------------------------------
# The reference: the same algorithm in Python, float32 throughout.


def _greater(a: tuple, b: tuple) -> bool:
    """std::greater of the published Node: (g, f, cell) tuples, f first, then g, f within 1e-5 equal."""
    return a[1] > b[1] or (abs(float(a[1]) - float(b[1])) < 1e-5 and a[0] > b[0])


def _sift_up(v: list, hole: int, top: int, value: tuple) -> None:
    parent = (hole - 1) // 2
    while hole > top and _greater(v[parent], value):
        v[hole] = v[parent]
        hole = parent
        parent = (hole - 1) // 2
    v[hole] = value


def heap_push(v: list, value: tuple) -> None:
    """libstdc++'s push_heap with std::greater (a min-heap)."""
    v.append(value)
    _sift_up(v, len(v) - 1, 0, value)


def heap_pop(v: list) -> tuple:
    """libstdc++'s pop_heap then pop_back."""
    top, last = v[0], v.pop()
    n = len(v)
    if n:
        hole = child = 0
        while child < (n - 1) // 2:
            child = 2 * (child + 1)
            if _greater(v[child], v[child - 1]):
                child -= 1
            v[hole] = v[child]
            hole = child
        if n % 2 == 0 and child == (n - 2) // 2:
            child = 2 * (child + 1)
            v[hole] = v[child - 1]
            hole = child - 1
        _sift_up(v, hole, 0, last)
    return top


def _neighbours(x: int, W: int) -> tuple[int, int, int, int]:
    return x + 1, x + W, x - W, x - 1  # right, down, up, left


def reference_goal_distances(obst: np.ndarray, penalty: np.ndarray, goal: int, W: int, static_cost: bool = True):
    """h (cells,) float32: Dijkstra from ``goal``, entering a free cell costing its penalty (or 1)."""
    h = np.full(obst.shape, INF_COST, dtype=np.float32)
    h[goal] = 0.0
    heap: list = []
    heap_push(heap, (np.float32(0), np.float32(0), goal))
    while heap:
        g, _, x = heap_pop(heap)
        for n in _neighbours(x, W):
            if obst[n] != 0.0:
                continue
            gn = np.float32(g + (penalty[n] if static_cost else np.float32(1)))
            if h[n] > gn:
                heap_push(heap, (gn, gn, n))
                h[n] = gn
    return h


def reference_astar(obst: np.ndarray, cost: np.ndarray, h: np.ndarray, start: int, goal: int, W: int) -> list[int]:
    """The path start..goal (flat cells) of the published A*, entering n costing ``cost[n]`` (float32);
    [] where the goal is the start or unreachable."""
    g = np.full(obst.shape, INF_COST, dtype=np.float32)
    parent = {}
    heap: list = []
    heap_push(heap, (np.float32(0), np.float32(0) + h[start], start))
    cur = -1
    while heap and cur != goal:
        gc, _, cur = heap_pop(heap)
        if g[cur] < gc:
            continue
        for n in _neighbours(cur, W):
            if obst[n] != 0.0:
                continue
            gn = np.float32(gc + cost[n])
            if g[n] > gn:
                heap_push(heap, (gn, np.float32(gn + h[n]), n))
                g[n] = gn
                parent[n] = cur
    if not g[goal] < INF_COST or goal == start:
        return []
    path = [goal]
    while path[-1] != start:
        path.append(parent[path[-1]])
    return path[::-1]


def reference_static_penalty(obst: np.ndarray, r: int, h: int, w: int) -> np.ndarray:
    """(H, W) canvas obstacles with a border ``r`` around an h x w map -> flat (H*W,) float32 penalties."""
    H, W = obst.shape
    flat = obst.reshape(-1)
    mean = np.zeros(H * W, dtype=np.float32)
    free = [row * W + col for row in range(r, r + h) for col in range(r, r + w) if flat[row * W + col] == 0]
    for s in free:
        dist = np.full(H * W, -1, dtype=np.int64)
        dist[s] = 0
        queue, head = [s], 0
        while head < len(queue):
            x = queue[head]
            head += 1
            for n in _neighbours(x, W):
                if flat[n] == 0 and dist[n] < 0:
                    dist[n] = dist[x] + 1
                    queue.append(n)
        total, count = np.float32(0), np.float32(0)
        for d in dist[dist > 0]:  # row-major, as the published running sum
            total = np.float32(total + np.float32(d))
            count = np.float32(count + 1)
        mean[s] = total / count if count > 0 else 0.0
    top = np.float32(max((mean[s] for s in free), default=0.0))
    out = np.zeros(H * W, dtype=np.float32)
    for s in free:
        out[s] = top / mean[s] if mean[s] > 0 else np.float32(1)
    return out
