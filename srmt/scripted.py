"""Scripted baselines. Shortest-path following, a floor for every table (the random floor draws from
the evaluation's per-episode streams, see ``eval/runner.py``), and PIBT, a congestion-aware planner.
Both read the engine directly: they are not learned and see the whole map, like POGEMA's A* agent."""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np
import torch

from .envs.grid import GridEnv
from .envs.paths import PathFields, bfs_distances, map_fields
from .native import clib


def path_following_actions(env: GridEnv) -> torch.Tensor:
    """Each agent steps to the next cell of its shortest path to its goal, ignoring other agents (the
    engine makes it wait when blocked). (B, N) long."""
    if env.paths is None:
        env.paths = PathFields(env)
        b, n = env.exists.nonzero(as_tuple=True)
        env.paths.refresh(b, n)
    delta = env.paths.step_target(env.pos) - env.pos
    actions = torch.zeros_like(delta)
    for action, d in ((1, -env.W), (2, env.W), (3, -1), (4, 1)):
        actions = torch.where(delta == d, action, actions)
    return actions


# -------------------------------------------------------------------------------------------------
# PIBT: a congestion-aware planner


class DistanceFields:
    """Moves to a goal from every canvas cell, per (map, goal), computed in batches (``native``: pibt.c's
    queue BFS, else PyTorch's ``bfs_distances``) and cached, at most ``cache_size`` of them."""

    def __init__(self, env: GridEnv, native: ctypes.CDLL | None = None, cache_size: int = 8192):
        self.env = env
        self.cache: dict[tuple[int, int], np.ndarray] = {}
        self.base = torch.full((env.cells + 1,), 1 << 30, dtype=torch.int32)
        self.native = native
        self.cache_size = cache_size
        self.addresses: dict[tuple[int, int], int] = {}
        self.generation = 0  # counts the times the cache was emptied (addresses taken before are gone)

    def get(self, b: np.ndarray, goals: np.ndarray) -> list[np.ndarray]:
        return self.lookup(b, goals)[0]

    def lookup(self, b: np.ndarray, goals: np.ndarray) -> tuple[list[np.ndarray], list[int]]:
        """The fields of environments ``b`` and canvas ``goals``, and their memory addresses (for pibt.c)."""
        env = self.env
        keys = [(env.map_keys[int(e)], int(g)) for e, g in zip(b, goals)]
        missing: dict[tuple[int, int], int] = {}
        for key, e in zip(keys, b):
            if key not in self.cache:
                missing.setdefault(key, int(e))
        if missing and len(self.cache) + len(missing) > self.cache_size:  # lifelong goals keep coming
            self.cache.clear()
            self.addresses.clear()
            self.generation += 1
            missing = {}
            for key, e in zip(keys, b):
                missing.setdefault(key, int(e))
        if missing and self.native is not None:
            self.cache.update(zip(missing, self._native(list(missing.values()), [k[1] for k in missing])))
        elif missing:
            fields = map_fields(env, list(missing), list(missing.values()), bfs_distances, self.base)
            self.cache.update({k: v.cpu().numpy() for k, v in fields.items()})
        for key in missing:
            self.addresses[key] = self.cache[key].ctypes.data
        return [self.cache[k] for k in keys], [self.addresses[k] for k in keys]

    def _native(self, envs: list[int], goals: list[int]) -> np.ndarray:
        """(len(goals), cells + 1) int32 fields from pibt.c, on the canvases of environments ``envs``."""
        env = self.env
        free = np.ascontiguousarray((env.obstacles[:, : env.cells] == 0).cpu().numpy()).view(np.uint8)
        out = np.empty((len(goals), env.cells + 1), np.int32)
        queue = np.empty(env.cells, np.int64)
        e, g = np.asarray(envs, np.int64), np.asarray(goals, np.int64)
        args = [a.ctypes.data_as(ctypes.c_void_p) for a in (free, e, g, out, queue)]
        self.native.bfs_fields(args[0], ctypes.c_int64(env.cells), ctypes.c_int64(env.W), args[1], args[2],
                               ctypes.c_int64(len(goals)), args[3], args[4])  # fmt: skip
        return out


# the PIBT variants by name (srmt eval --scripted, imitation --expert) -> PIBT's ``random_ties``
# scripted name -> PIBT's settings. pibt-follower: its agents try their Follower planner's waypoint first
# before the others, which go by distance; so the engine must run the planner (the ``follower`` observation).
PIBT_VARIANTS = {
    "pibt": dict(random_ties=True),
    "pibt-ordered": dict(random_ties=False),
    "pibt-follower": dict(random_ties=False, follow_planner=True),
}


class PIBT:
    """Priority Inheritance with Backtracking (Okumura et al., AIJ 2022), one step at a time for every
    environment: agents in priority order take the free neighbouring cell (or their own) closest to
    their goal, ties broken at random; an agent standing in the way inherits the priority and must move
    on first, and when it cannot, the asker tries its next cell. The joint move never puts two agents
    in one cell nor swaps two, so under ``soft`` collisions (the lifelong benchmark's) it is carried out
    as planned; ``block_both`` (the Bottleneck's) also holds back an agent that follows another into the
    cell it leaves, which then moves a step later. An agent's priority grows by
    one every step it is not on its goal and falls back to its random tie-breaker (in [0, 1)) when it
    reaches one, so agents left behind get through a congested corridor in turn. It sees the whole map
    and every agent: a centralised reference, not a learned or decentralised policy.

    ``random_ties=False`` (scripted name ``pibt-ordered``) breaks ties among equally close cells by the move
    order (stay, up, down, left, right) instead of a draw: the same planner with a choice an imitator can
    learn from what it sees. ``follow_planner`` (``pibt-follower``): every agent tries the move onto its
    Follower planner's waypoint first (``_first_cells``), the others by distance, so agents go around the
    cells where they saw others instead of crowding the same shortest corridors."""

    def __init__(self, env: GridEnv, seeds: torch.Tensor, native: bool = True, random_ties: bool = True,
                 follow_planner: bool = False):  # fmt: skip
        if follow_planner and env.planner is None:
            raise ValueError("pibt-follower: the engine runs no planner (it needs the follower observation)")
        self.env = env
        self.random_ties = random_ties
        self.follow_planner = follow_planner
        self.rngs = [np.random.default_rng(int(s)) for s in seeds.tolist()]
        self.tie = np.stack([rng.random(env.N) for rng in self.rngs])  # (B, N)
        self.priority = self.tie.copy()
        self.last_goal = env.goal.cpu().numpy().copy()
        self.moves = {0: 0, -env.W: 1, env.W: 2, -1: 3, 1: 4}  # canvas step -> action
        # pibt.c where it builds (``native``), the same decisions as ``pibt_step`` below, the reference
        self.native = _pibt_library() if native else None
        self.distances = DistanceFields(env, self.native)
        if self.native is not None:
            self._buffers = (np.full(env.cells + 1, -1, np.int64), np.full(env.cells + 1, -1, np.int64))
            self._steps = np.array([0, -env.W, env.W, -1, 1], np.int64)
            self._order = np.empty(env.N, np.int64)
            self._table = np.zeros((env.B, env.N), np.uint64)  # see _field_table
            self._table_goal = np.full((env.B, env.N), -1, np.int64)
            self._table_keys = np.full(env.B, -1, np.int64)
            self._no_fields = np.zeros((env.B, env.N), np.uint64)  # a shield reads no distances
        self._words: np.ndarray | None = None  # (B, 4) the streams' PCG64 states while pibt.c draws from them

    def actions(self, preferences: np.ndarray | None = None) -> torch.Tensor:
        """Every active agent's next move, (B, N). ``preferences`` (B, N, 5), lower first, replaces each
        agent's candidate order (distance to the goal, then the tie-break) by its own ranking of the five
        moves: PIBT as a collision shield for a learned policy (``eval.runner.shielded_act_fn``), nothing
        drawn."""
        env = self.env
        pos, goal = env.pos.cpu().numpy(), env.goal.cpu().numpy()
        active = env.active.cpu().numpy()
        free = env.obstacles[:, : env.cells].cpu().numpy() == 0
        new_goal = goal != self.last_goal
        self.priority = np.where((pos == goal) | new_goal, self.tie, self.priority + 1)
        self.last_goal = goal.copy()
        first = self._first_cells(pos, goal) if self.follow_planner and preferences is None else None
        actions = np.zeros((env.B, env.N), dtype=np.int64)
        if self.native is not None:
            dist = self._no_fields if preferences is not None else self._field_table(goal, active)
            target = self._native_step(pos, free, active, dist, preferences, first)
            delta = np.where(target >= 0, target - pos, 0)
            for action, d in ((1, -env.W), (2, env.W), (3, -1), (4, 1)):
                actions[delta == d] = action
            return torch.from_numpy(actions).to(env.device)
        b_ids, n_ids = np.nonzero(active)
        fields = self.distances.get(b_ids, goal[b_ids, n_ids]) if preferences is None else [None] * len(b_ids)
        dist: dict[int, dict[int, np.ndarray | None]] = {}  # environment -> agent -> distance field of its goal
        for b, n, field in zip(b_ids.tolist(), n_ids.tolist(), fields):
            dist.setdefault(b, {})[n] = field
        steps = (0, -env.W, env.W, -1, 1)
        for b, fields in dist.items():
            rng = self.rngs[b] if self.random_ties else None
            prefs = None if preferences is None else preferences[b]
            target = pibt_step(pos[b], free[b], fields, list(fields), self.priority[b], rng, steps, prefs,
                               None if first is None else first[b])  # fmt: skip
            for i, c in target.items():
                actions[b, i] = self.moves[c - int(pos[b, i])]
        return torch.from_numpy(actions).to(env.device)

    def _first_cells(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """(B, N) the cell each agent tries first under ``follow_planner``: its Follower planner's waypoint,
        -1 (none) for an agent on its goal, whose planner keeps its last path."""
        waypoint = self.env.planner.waypoint.cpu().numpy()
        return np.where(pos != goal, waypoint, -1).astype(np.int64)

    def _field_table(self, goal: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(B, N) addresses of each active agent's distance field, looked up again only for the agents whose
        goal or map changed: a step of 1024 agents then asks the cache for a few fields, not 1024."""
        env = self.env
        keys = np.asarray(env.map_keys, np.int64)
        stale = active & ((goal != self._table_goal) | (keys != self._table_keys)[:, None])
        for _ in range(2):
            b, n = np.nonzero(stale)
            if len(b) == 0:
                break
            generation = self.distances.generation
            self._table[b, n] = self.distances.lookup(b, goal[b, n])[1]
            if self.distances.generation == generation:
                break
            stale = active.copy()  # the cache was emptied: every other address is gone with it
        self._table_goal, self._table_keys = goal.copy(), keys
        return self._table

    def _native_step(self, pos: np.ndarray, free: np.ndarray, active: np.ndarray, dist: np.ndarray,
                     preferences: np.ndarray | None = None, first: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """``pibt_step`` in C for every environment at once: (B, N) next cells, -1 where not planned. The
        streams live in ``self._words`` meanwhile; ``sync_rngs`` writes them back into ``self.rngs``."""
        env = self.env
        if self._words is None:
            word = (1 << 64) - 1
            states = [rng.bit_generator.state["state"] for rng in self.rngs]
            self._words = np.array([[s["state"] >> 64, s["state"] & word, s["inc"] >> 64, s["inc"] & word]
                                    for s in states], np.uint64)  # fmt: skip
        target = np.empty((env.B, env.N), np.int64)
        taken, here = self._buffers
        arrays = (np.ascontiguousarray(pos), np.ascontiguousarray(free).view(np.uint8),
                  np.ascontiguousarray(active).view(np.uint8), np.ascontiguousarray(dist),
                  np.ascontiguousarray(self.priority), self._steps, self._words, target, taken, here,
                  self._order)  # fmt: skip
        sizes = [ctypes.c_int64(v) for v in (env.B, env.N, env.cells, int(self.random_ties))]
        pointers = [a.ctypes.data_as(ctypes.c_void_p) for a in arrays]
        for extra, dtype in ((preferences, np.float64), (first, np.int64)):  # (B, N, 5), (B, N); or NULL
            extra = None if extra is None else np.ascontiguousarray(extra, dtype)
            pointers.append(ctypes.c_void_p(None) if extra is None else extra.ctypes.data_as(ctypes.c_void_p))
        self.native.pibt_batch(*sizes, *pointers)
        return target

    def sync_rngs(self) -> None:
        """Writes the C pass's streams back into the environments' numpy generators."""
        if self._words is None:
            return
        for rng, (hi, lo, _, _) in zip(self.rngs, self._words.tolist()):
            state = rng.bit_generator.state
            state["state"]["state"] = (hi << 64) | lo
            rng.bit_generator.state = state


@functools.cache
def _pibt_library() -> ctypes.CDLL | None:
    return clib.build(Path(__file__).with_name("pibt.c"), ("pibt_step", "pibt_batch", "bfs_fields"))


def pibt_step(pos: np.ndarray, free: np.ndarray, dist: dict[int, np.ndarray | None], agents: list[int],
              priority: np.ndarray, rng: np.random.Generator | None, steps: tuple[int, ...],
              preferences: np.ndarray | None = None, first: np.ndarray | None = None) -> dict[int, int]:  # fmt: skip
    """One PIBT step of one environment: each of ``agents`` (at canvas cells ``pos``) -> its next cell.
    Ties among equally close cells: by ``rng``'s draws, or by the move order where ``rng`` is None. With
    ``preferences`` (N, 5; lower first, by the moves of ``steps``) each agent tries its cells in that order
    instead, and ``dist`` and ``rng`` are not read; with ``first`` (N,) an agent tries that cell (-1: none)
    before the others."""
    here = {int(pos[n]): n for n in agents}
    target: dict[int, int] = {}  # agent -> its next cell
    taken: dict[int, int] = {}  # next cell -> agent

    def plan(i: int, asker: int | None) -> bool:
        cur = int(pos[i])
        if preferences is not None:
            ranked = sorted((float(preferences[i][k]), k) for k, s in enumerate(steps) if free[cur + s])
            order = [cur + steps[k] for _, k in ranked]  # equal keys keep the move order, as pibt.c's sort
        else:
            cells = [cur + s for s in steps if free[cur + s]]
            ahead = -1 if first is None else int(first[i])
            order = sorted(cells, key=lambda c: (-1 if c == ahead else int(dist[i][c]),
                                                 rng.random() if rng is not None else 0.0))  # fmt: skip
        for c in order:
            if c in taken or (asker is not None and c == int(pos[asker])):
                continue
            target[i], taken[c] = c, i
            k = here.get(c)
            if k is not None and k != i and k not in target and not plan(k, i):
                continue  # k stays where it is: c is k's now, try the next cell
            return True
        target[i], taken[cur] = cur, i
        return False

    for i in sorted(agents, key=lambda n: -priority[n]):
        if i not in target:
            plan(i, None)
    return target
