"""Observations read off the engine's state: each a function ``env -> (B, N, C, S, S)`` float32,
``S = 2 * obs_radius + 1``, centred on the agent. Picked by name (``GridEnv(observation=...)``)."""

from __future__ import annotations

from collections.abc import Callable

import torch


def gather_windows(env, plane: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Windows of ``plane`` (B, cells[+1]) around ``centres`` (B, N) -> (B, N, S*S)."""
    idx = centres[:, :, None] + env.window  # (B, N, S*S)
    B, N, SS = idx.shape
    return plane.gather(1, idx.reshape(B, N * SS)).reshape(B, N, SS)


def goal_marker(env) -> torch.Tensor:
    """One-hot (B, N, S*S) at the agent's goal, projected onto the window's edge when outside
    (POGEMA's ``get_square_target``)."""
    r, S = env.r, 2 * env.r + 1
    goal = env.goal
    dr = (goal // env.W - env.pos // env.W).clamp(-r, r) + r
    dc = (goal % env.W - env.pos % env.W).clamp(-r, r) + r
    out = torch.zeros(env.B, env.N, S * S, device=env.device)
    return out.scatter_(2, (dr * S + dc)[..., None], 1.0)


def pogema_observation(env) -> torch.Tensor:
    """POGEMA's default observation: obstacles, agents (POGEMA's board), own goal marker."""
    S, plane = 2 * env.r + 1, env.cells + 1
    off = env.window
    # One gather for all three channels: obstacles, board, and the board's (zero) sink for channel 2.
    off3 = torch.stack([off, off + plane, off])  # (3, S*S)
    idx = env.pos[:, :, None, None] + off3  # (B, N, 3, S*S)
    idx[:, :, 2] = plane + env.cells
    obs = env.planes.reshape(env.B, -1).gather(1, idx.reshape(env.B, -1)).reshape(env.B, env.N, 3, S * S)
    obs[:, :, 2] = goal_marker(env)
    return obs.reshape(env.B, env.N, 3, S, S)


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
    """The SRMT reference's observation (SPEC section 4), three channels:

    1. obstacles -1, free 0, +1 on the agent's shortest path to its own goal (own cell included);
    2. 1 on every cell holding an agent (POGEMA's board, the agent itself at the centre);
    3. 1 on the goal cells of all other agents of the environment (the own goal shows only as the
       path's end).
    """
    S = 2 * env.r + 1
    obs = torch.stack(
        [
            path_marker(env) - gather_windows(env, env.obstacles, env.pos),
            gather_windows(env, env.board, env.pos),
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
