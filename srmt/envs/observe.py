"""Observations read off the engine's state: each a function ``env -> (B, N, C, S, S)`` float32,
``S = 2 * obs_radius + 1``, centred on the agent. Picked by name (``GridEnv(observation=...)``)."""

from __future__ import annotations

from collections.abc import Callable

import torch


def window_offsets(env) -> torch.Tensor:
    """Flat canvas offsets of a (2r+1)^2 window around a cell, row-major: (S*S,)."""
    r, W = env.r, env.W
    d = torch.arange(-r, r + 1, device=env.device)
    return (d[:, None] * W + d[None, :]).reshape(-1)


def gather_windows(env, plane: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Windows of ``plane`` (B, cells[+1]) around ``centres`` (B, N) -> (B, N, S*S)."""
    idx = centres[:, :, None] + window_offsets(env)  # (B, N, S*S)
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
    off = window_offsets(env)
    # One gather for all three channels: obstacles, board, and the board's (zero) sink for channel 2.
    off3 = torch.stack([off, off + plane, off])  # (3, S*S)
    idx = env.pos[:, :, None, None] + off3  # (B, N, 3, S*S)
    idx[:, :, 2] = plane + env.cells
    obs = env.planes.reshape(env.B, -1).gather(1, idx.reshape(env.B, -1)).reshape(env.B, env.N, 3, S * S)
    obs[:, :, 2] = goal_marker(env)
    return obs.reshape(env.B, env.N, 3, S, S)


OBSERVATIONS: dict[str, Callable] = {"pogema": pogema_observation}
