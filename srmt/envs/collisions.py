"""The three POGEMA collision systems, resolved for a whole batch at once.

Every resolver takes flat cell indices ``pos``/``target`` ``(B, N)`` on the bordered canvas, the
``movers`` mask (active agents whose action is not "stay"), the ``active`` mask and whether each
target is an obstacle, and returns ``(moved, late_enter)`` ``(B, N)`` bool: who moves, and who
entered a cell that a higher-index agent left in the same step. POGEMA writes its agent board in
index order, so such a cell ends up marked empty there (see ``grid.py``); only ``soft`` allows it.

The results equal POGEMA 1.4.0's sequential code (``Pogema.move_agents``); ``tests/test_pogema_parity.py``
checks that on random maps.
"""

from __future__ import annotations

import torch


def _occupant(target: torch.Tensor, pos: torch.Tensor, active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Index of the active agent standing on each agent's target, and whether there is one."""
    eq = (target[:, :, None] == pos[:, None, :]) & active[:, None, :]  # (B, N, N): j stands on i's target
    return eq.any(-1), eq.to(torch.uint8).argmax(-1)


def block_both(pos, target, movers, active, target_is_obstacle):
    """A move fails if its target is an obstacle, holds an active agent (moving or not), or is the
    target of another active agent. Swaps, following and vertex conflicts all leave agents in place."""
    occupied, _ = _occupant(target, pos, active)
    n = pos.shape[1]
    others = ~torch.eye(n, dtype=torch.bool, device=pos.device)
    contested = ((target[:, :, None] == target[:, None, :]) & active[:, None, :] & others).any(-1)
    moved = movers & ~target_is_obstacle & ~occupied & ~contested
    return moved, torch.zeros_like(moved)


def priority(pos, target, movers, active, target_is_obstacle):
    """Agents move one after another in index order; a move into an obstacle or a cell held at that
    moment fails. Inherently sequential over agents, vectorised over the batch."""
    cur = pos.clone()
    moved = torch.zeros_like(movers)
    for i in range(pos.shape[1]):
        t = target[:, i]
        held = ((cur == t[:, None]) & active).any(-1)
        m = movers[:, i] & ~target_is_obstacle[:, i] & ~held
        cur[:, i] = torch.where(m, t, cur[:, i])
        moved[:, i] = m
    return moved, torch.zeros_like(moved)


def soft(pos, target, movers, active, target_is_obstacle):
    """POGEMA's soft system: swaps are reverted, then vertex conflicts with a cascade.

    POGEMA reverts agents one by one (highest index first, recursively). Its outcome is this fixed
    point: a mover fails if its target is an obstacle, if it swaps with the target's occupant, or if
    a lower-index mover wants the same cell; and a mover whose target's occupant stays (or fails)
    fails too. Failures spread along chains of followers until nothing changes; cycles of three or
    more agents whose members all win their cells rotate.
    """
    n = pos.shape[1]
    has_occ, occ = _occupant(target, pos, active)
    occ_moves = movers.gather(1, occ) & has_occ
    swap = occ_moves & (target.gather(1, occ) == pos)
    lower = torch.ones(n, n, dtype=torch.bool, device=pos.device).tril(-1)  # [i, j]: j < i
    outranked = ((target[:, :, None] == target[:, None, :]) & movers[:, None, :] & lower).any(-1)
    fail = movers & (target_is_obstacle | swap | outranked)
    follows = movers & has_occ  # its success depends on its target's occupant moving away
    blocked_by_stayer = follows & ~occ_moves
    fail = fail | blocked_by_stayer
    for _ in range(n):
        new_fail = fail | (follows & fail.gather(1, occ))
        if torch.equal(new_fail, fail):
            break
        fail = new_fail
    moved = movers & ~fail
    index = torch.arange(n, device=pos.device)
    late_enter = moved & has_occ & (occ > index)
    return moved, late_enter


COLLISION_SYSTEMS = {"block_both": block_both, "priority": priority, "soft": soft}
