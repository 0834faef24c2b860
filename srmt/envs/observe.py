"""Observations read off the engine's state: each a function ``env -> (B, N, C, S, S)`` float32,
``S = 2 * obs_radius + 1``, centred on the agent. Picked by name (``GridEnv(observation=...)``)."""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable
from pathlib import Path

import torch

from ..native import clib


class _Windows(ctypes.Structure):  # windows.c's Windows
    _fields_ = [("N", ctypes.c_int64), ("W", ctypes.c_int64), ("cells", ctypes.c_int64),
                ("obstacle", ctypes.c_float), ("goal_channel", ctypes.c_int)]  # fmt: skip


GOAL_CHANNELS = {"none": 0, "own": 1, "others": 2}  # windows.c's third channel


@functools.cache  # the build's own cache costs ~10 us a lookup, once per engine step
def _windows_library(side: int) -> ctypes.CDLL | None:
    return clib.build(Path(__file__).with_name("windows.c"), ("windows_parts",), side=side)


def fused_windows(env, obstacle: float, goal_channel: str, path: bool = False) -> torch.Tensor | None:
    """(B, N, 3, S*S) from ``windows.c``: the obstacle window (``obstacle`` where there is one, else
    0) plus, with ``path``, ``path_marker``; the board window; and the ``goal_channel``: zeros
    ("none"), ``goal_marker`` ("own") or ``other_goals_marker`` ("others"). None where the kernel
    does not apply (not a CPU float32 batch, no C compiler): callers then use PyTorch."""
    if env.device.type != "cpu" or env.planes.dtype != torch.float32:
        return None
    S = 2 * env.r + 1
    lib = _windows_library(S)
    if lib is None:
        return None
    pos, goal = env.pos.contiguous(), env.goal.contiguous()
    fields = env.paths.next.contiguous() if path else None
    exists = env.exists.contiguous().view(torch.uint8)
    out = torch.empty(env.B, env.N, 3, S * S)
    ctx = _Windows(env.N, env.W, env.cells, obstacle, GOAL_CHANNELS[goal_channel])
    args = [clib.ptr(t) for t in (env.planes, pos, goal, out, fields, exists)]
    clib.run(lib.windows_parts, ctx, clib.split(env.B), args)
    return out


def read_windows(env, row_starts: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Window rows of the engine's storage: ``row_starts`` (..., R) storage offsets -> (..., R, S).

    A window of S x S cells is S runs of S consecutive cells, so selecting whole rows reads S values
    per index instead of one, which is what makes large observation radii cheap."""
    S = 2 * env.r + 1
    flat = row_starts.reshape(-1)
    if out is None:
        return env.rows.index_select(0, flat).view(*row_starts.shape, S)
    return torch.index_select(env.rows, 0, flat, out=out.view(flat.numel(), S))


def window_row_starts(env, plane: int, centres: torch.Tensor) -> torch.Tensor:
    """(B, N) canvas cells -> (B, N, S) storage offsets of the window rows around them in ``plane``
    (0 obstacles, 1 POGEMA's agent board)."""
    return (env.env_base + plane * (env.cells + 1) + centres)[..., None] + env.window_rows


def gather_windows(env, plane: int, centres: torch.Tensor) -> torch.Tensor:
    """Windows of ``plane`` (0 obstacles, 1 board) around ``centres`` (B, N) -> (B, N, S*S)."""
    B, N = centres.shape
    return read_windows(env, window_row_starts(env, plane, centres)).view(B, N, -1)


def goal_slot(env) -> torch.Tensor:
    """(B, N): the window cell of each agent's goal, projected onto the window's edge when outside
    (POGEMA's ``get_square_target``)."""
    r, S = env.r, 2 * env.r + 1
    dr = (env.goal // env.W - env.pos // env.W).clamp(-r, r) + r
    dc = (env.goal % env.W - env.pos % env.W).clamp(-r, r) + r
    return dr * S + dc


def goal_marker(env) -> torch.Tensor:
    """One-hot (B, N, S*S) at the agent's goal (``goal_slot``)."""
    S = 2 * env.r + 1
    out = torch.zeros(env.B, env.N, S * S, device=env.device)
    return out.scatter_(2, goal_slot(env)[..., None], 1.0)


def pogema_observation(env) -> torch.Tensor:
    """POGEMA's default observation: obstacles, agents (POGEMA's board), own goal marker."""
    B, N, S = env.B, env.N, 2 * env.r + 1
    fused = fused_windows(env, 1.0, "own")
    if fused is not None:
        return fused.view(B, N, 3, S, S)
    # All three channels in one row selection written straight into the output: obstacle rows,
    # board rows, and rows of zeros for the goal channel, whose one marker is set afterwards.
    rows = env.window_rows
    starts = (env.env_base + env.pos)[..., None] + torch.cat([rows, rows + env.cells + 1, rows])  # (B, N, 3S)
    starts[..., 2 * S :] = env.zero_row
    obs = torch.empty(B, N, 3 * S * S, device=env.device)
    read_windows(env, starts, out=obs)
    obs.scatter_(2, (2 * S * S + goal_slot(env))[..., None], 1.0)
    return obs.view(B, N, 3, S, S)


OBSERVATIONS: dict[str, Callable] = {"pogema": pogema_observation}


def path_marker(env) -> torch.Tensor:
    """(B, N, S*S): 1 on the cells of each agent's shortest path to its goal inside its window, from
    its own cell up to where the path first leaves the window (a path that re-enters later is not
    followed back in)."""
    r, S, W = env.r, 2 * env.r + 1, env.W
    pos = env.pos
    prow, pcol = pos // W, pos % W
    out = torch.zeros(env.B, env.N, S * S, device=env.device)
    out.scatter_(2, torch.full_like(pos, (S * S) // 2)[..., None], 1.0)
    cur, live = pos, torch.ones_like(pos, dtype=torch.bool)
    for _ in range(S * S - 1):
        nxt = env.paths.step_target(cur)
        dr, dc = nxt // W - prow, nxt % W - pcol
        live = live & (nxt != cur) & (dr.abs() <= r) & (dc.abs() <= r)
        if not bool(live.any()):
            break
        slot = torch.where(live, (dr + r) * S + dc + r, (S * S) // 2)
        out.scatter_(2, slot[..., None], 1.0)
        cur = torch.where(live, nxt, cur)
    return out


def srmt_observation(env) -> torch.Tensor:
    """The SRMT reference code's observation, three channels:

    1. obstacles -1, free 0, +1 on the agent's shortest path to its own goal (own cell included);
    2. 1 on every cell holding an agent (POGEMA's board, the agent itself at the centre);
    3. 1 on the goal cells of all other agents of the environment (the own goal shows only as the
       path's end).
    """
    S = 2 * env.r + 1
    fused = fused_windows(env, -1.0, "others", path=True)
    if fused is not None:
        return fused.view(env.B, env.N, 3, S, S)
    obs = torch.stack(
        [
            path_marker(env) - gather_windows(env, 0, env.pos),
            gather_windows(env, 1, env.pos),
            other_goals_marker(env),
        ],
        dim=2,
    )  # (B, N, 3, S*S)
    return obs.reshape(env.B, env.N, 3, S, S)


def other_goals_marker(env) -> torch.Tensor:
    """(B, N, S*S): 1 where the goal of another agent of the environment lies in the window. Computed
    over agent pairs, O(B * N^2): no per-cell plane, which would cost a canvas-sized write per step."""
    r, S, W = env.r, 2 * env.r + 1, env.W
    goal, pos = env.goal, env.pos
    dr = goal[:, None, :] // W - pos[:, :, None] // W  # (B, N_i, N_j): goal of j seen from i
    dc = goal[:, None, :] % W - pos[:, :, None] % W
    eye = torch.eye(env.N, dtype=torch.bool, device=env.device)
    show = (dr.abs() <= r) & (dc.abs() <= r) & env.exists[:, None, :] & ~eye
    slot = torch.where(show, (dr + r) * S + dc + r, S * S)  # S*S: a dump slot, cut off below
    out = torch.zeros(env.B, env.N, S * S + 1, device=env.device)
    return out.scatter_(2, slot, 1.0)[..., : S * S]


OBSERVATIONS["srmt"] = srmt_observation
NEEDS_PATHS = {"srmt"}


def planner_path_marker(env) -> torch.Tensor:
    """(B, N, S*S): 1 on the cells of each agent's path from Follower's planner (``env.planner``) inside its
    window, from its own cell until the path first leaves the engine's window."""
    B, N, r = env.B, env.N, env.r
    S, W = 2 * r + 1, env.W
    planner = env.planner
    path, valid = (
        planner.path.to(env.device),
        torch.arange(planner.L, device=env.device) < planner.path_len.to(env.device)[..., None],
    )  # (B, N, L)
    dr = path // W - (env.pos // W)[..., None] + r
    dc = path % W - (env.pos % W)[..., None] + r
    inside = valid & (dr >= 0) & (dr < S) & (dc >= 0) & (dc < S)
    slot = torch.where(inside, dr * S + dc, S * S)  # S*S: a dump slot, cut off below
    return torch.zeros(B, N, S * S + 1, device=env.device).scatter_(2, slot, 1.0)[..., : S * S]


def follower_observation(env, radius: int | None) -> torch.Tensor:
    """Follower's observation (``planner.py``), two channels of radius ``radius`` (None: the engine's):

    1. obstacles -1, free 0, +1 on the planner's path (from the agent's own cell until the path first
       leaves the engine's window, then cut to ``radius``, as the published preprocessing does);
    2. 1 on every cell holding an agent (POGEMA's board, the agent itself at the centre).
    """
    B, N, r = env.B, env.N, env.r
    S = 2 * r + 1
    obs = torch.stack([planner_path_marker(env) - gather_windows(env, 0, env.pos), gather_windows(env, 1, env.pos)], 2)
    obs = obs.view(B, N, 2, S, S)
    k = r - (r if radius is None else radius)
    return obs[..., k : S - k, k : S - k].contiguous()


def authors_observation(env) -> torch.Tensor:
    """The authors' code's observation (their preprocessing, ``use_static_cost`` and ``use_dynamic_cost``
    false): ``srmt``'s three channels, the path being the one of Follower's planner without costs. Among
    equally short paths it breaks ties as that planner does, where ``srmt``'s BFS fields break them their
    own way (their recorded observations differ from ``srmt``'s on 13 of 144 steps, from this one on none:
    tests/test_authors_import.py)."""
    S = 2 * env.r + 1
    obs = torch.stack(
        [planner_path_marker(env) - gather_windows(env, 0, env.pos), gather_windows(env, 1, env.pos),
         other_goals_marker(env)], 2)  # fmt: skip
    return obs.view(env.B, env.N, 3, S, S)


# Observations that show Follower's planner paths: name -> the planner's settings (``FollowerPlanner``;
# ``dynamic_cost`` the weight of the agents seen, the published planner's 1), and the window radius each
# shows (None: the engine's).
PLANNED = {
    "follower": dict(static_cost=True, dynamic_cost=1.0),
    "follower-r5": dict(static_cost=True, dynamic_cost=1.0),
    "follower-plain": dict(static_cost=False, dynamic_cost=0.0),
    "authors": dict(static_cost=False, dynamic_cost=0.0),
}
FOLLOWER_RADIUS = {"follower": 3, "follower-r5": None, "follower-plain": 3}  # Follower's, for lifelong goals
PLANNED_RADIUS = {**FOLLOWER_RADIUS, "authors": None}
for _name, _radius in FOLLOWER_RADIUS.items():
    OBSERVATIONS[_name] = functools.partial(follower_observation, radius=_radius)
OBSERVATIONS["authors"] = authors_observation


def observation_radius(observation: str, engine_radius: int) -> int:
    """The window radius an observation shows on an engine of ``engine_radius``."""
    radius = PLANNED_RADIUS.get(observation)
    return engine_radius if radius is None else radius


def observation_channels(observation: str) -> int:
    return 2 if observation in FOLLOWER_RADIUS else 3
