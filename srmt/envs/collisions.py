"""The three POGEMA collision systems, resolved for a whole batch at once.

A resolver gets a ``Moves`` (flat canvas indices of positions and targets, who moves, the engine's
occupancy grid) and returns ``(moved, late_enter)`` ``(B, N)`` bool: who moves, and who entered a
cell that a higher-index agent left in the same step (POGEMA writes its agent board in index order,
so such a cell ends up marked empty there, see ``grid.py``; only ``soft`` allows it).

All work is O(B * N): conflicts are found through per-cell grids, never by comparing agent pairs.
The results equal POGEMA 1.4.0's sequential ``Pogema.move_agents``; ``tests/test_pogema_parity.py``
checks that on random maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Moves:
    pos: torch.Tensor  # (B, N) long, current cells
    target: torch.Tensor  # (B, N) long, cells the actions lead to (own cell for "stay")
    movers: torch.Tensor  # (B, N) bool, active agents whose action is not "stay"
    active: torch.Tensor  # (B, N) bool
    target_is_obstacle: torch.Tensor  # (B, N) bool
    occ: torch.Tensor  # (B, cells + 1) int32, index of the active agent on each cell, -1 if none
    scratch: torch.Tensor  # (B, cells + 1) int32, all zero; resolvers may use it and must re-zero it
    sink: int  # a cell index that masked-out scatters write to

    def per_cell_max(self, mask: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """For each agent, the max of ``values`` (>= 1) over the agents in ``mask`` sharing its
        target; 0 where none does. One scatter and one gather on the scratch grid."""
        cells = torch.where(mask, self.target, self.sink)
        self.scratch.scatter_reduce_(1, cells, values.to(self.scratch.dtype), "amax")
        out = self.scratch.gather(1, self.target)
        self.scratch.scatter_(1, cells, 0)
        return out

    def per_cell_count(self, mask: torch.Tensor) -> torch.Tensor:
        """For each agent, how many agents in ``mask`` share its target."""
        cells = torch.where(mask, self.target, self.sink)
        self.scratch.scatter_add_(1, cells, torch.ones_like(cells, dtype=self.scratch.dtype))
        out = self.scratch.gather(1, self.target)
        self.scratch.scatter_(1, cells, 0)
        return out


def block_both(m: Moves):
    """A move fails if its target is an obstacle, holds an active agent (moving or not), or is the
    target of another active agent. Swaps, following and vertex conflicts all leave agents in place."""
    occupied = m.occ.gather(1, m.target) >= 0
    contested = m.per_cell_count(m.active) > 1
    moved = m.movers & ~m.target_is_obstacle & ~occupied & ~contested
    return moved, torch.zeros_like(moved)


def priority(m: Moves):
    """Agents move one after another in index order; a move into an obstacle or a cell held at that
    moment fails.

    Agent i's move depends only on lower-index agents: it fails if a lower-index agent entered its
    target first, or if the target's occupant is still there (it has a higher index, stays, or
    failed). That dependence is acyclic, so iterating the rule from "nobody moved" reaches the
    sequential outcome (agent i is right after at most i + 1 rounds) and stops at its unique fixed
    point, usually after a few rounds: vectorised over agents and the batch, no loop over agents.
    """
    n = m.pos.shape[1]
    index = torch.arange(n, device=m.pos.device).expand_as(m.pos)
    occ = m.occ.gather(1, m.target).long()  # (B, N): occupant of the target before the step, -1 if none
    has_occ = occ >= 0
    occ0 = occ.clamp(min=0)
    can = m.movers & ~m.target_is_obstacle
    moved = torch.zeros_like(m.movers)
    for _ in range(n + 1):
        first_in = n - m.per_cell_max(moved, n - index)  # lowest index that entered each target; n if none
        vacated = has_occ & (occ < index) & moved.gather(1, occ0)
        new = can & (first_in >= index) & (~has_occ | vacated)
        if torch.equal(new, moved):
            break
        moved = new
    return moved, torch.zeros_like(moved)


def soft(m: Moves):
    """POGEMA's soft system: swaps are reverted, then vertex conflicts with a cascade.

    POGEMA reverts agents one by one (highest index first, recursively). Its outcome is this fixed
    point: a mover fails if its target is an obstacle, if it swaps with the target's occupant, or if
    a lower-index mover wants the same cell; and a mover whose target's occupant stays (or fails)
    fails too. Failures spread along chains of followers until nothing changes; cycles of three or
    more agents whose members all win their cells rotate.
    """
    n = m.pos.shape[1]
    index = torch.arange(n, device=m.pos.device).expand_as(m.pos)
    occ = m.occ.gather(1, m.target).long()  # (B, N): occupant of the target, -1 if none
    has_occ = occ >= 0
    occ0 = occ.clamp(min=0)
    occ_moves = m.movers.gather(1, occ0) & has_occ
    swap = occ_moves & (m.target.gather(1, occ0) == m.pos)
    lowest = n - m.per_cell_max(m.movers, n - index)  # lowest mover index per target cell
    fail = m.movers & (m.target_is_obstacle | swap | (lowest < index))
    follows = m.movers & has_occ  # succeeds only if the occupant moves away
    fail = fail | (follows & ~occ_moves)
    for _ in range(n):
        new_fail = fail | (follows & fail.gather(1, occ0))
        if torch.equal(new_fail, fail):
            break
        fail = new_fail
    moved = m.movers & ~fail
    late_enter = moved & (occ > index)
    return moved, late_enter


COLLISION_SYSTEMS = {"block_both": block_both, "priority": priority, "soft": soft}
