"""Imitation's own settings (``TrainConfig.imitation``); the shared ones (lr, gradient clip, budget,
environments, ``rollout`` as the length of a round, ``epochs`` and ``minibatches`` as the batches per
round) are ``TrainConfig`` fields, set by the ``imitation-*`` presets."""

from __future__ import annotations

from dataclasses import dataclass

EXPERTS = ("pibt", "pibt-ordered", "pibt-follower")


@dataclass(frozen=True)
class ImitationConfig:
    expert: str = "pibt"
    """imitation, and PPO's --kickstart: the planner whose actions are the labels (pibt: srmt/scripted.py, sees
    the whole map; pibt-ordered: the same with ties among equally close cells by the move order, not drawn;
    pibt-follower: pibt-ordered whose agents try their Follower planner's waypoint first, needs --observation
    follower)"""
    bc_rounds: int = 2
    """imitation: rounds in which the expert drives every environment (behaviour cloning)"""
    beta_decay: float = 0.5
    """imitation: after those, DAgger round k (1, 2, ...) lets the expert drive each environment with
    probability beta_decay^k and the learner the others"""
    buffer_rounds: int = 16
    """imitation: labelled rounds kept and trained on (the aggregate; the oldest leaves first)"""
    window: int = 16
    """imitation: steps per gradient step; the core's state carries from one window of an episode to
    the next (detached), so memory is trained through time within each window"""

    def validate(self) -> None:
        for name in ("buffer_rounds", "window"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if self.bc_rounds < 0:
            raise ValueError(f"bc_rounds: must be 0 or more, got {self.bc_rounds}")
        if not 0 <= self.beta_decay <= 1:
            raise ValueError(f"beta_decay: must be between 0 and 1, got {self.beta_decay}")
        if self.expert not in EXPERTS:
            raise ValueError(f"expert: unknown value {self.expert!r}; valid: {', '.join(EXPERTS)}")

    def beta(self, round_index: int) -> float:
        """The probability that the expert drives an environment in round ``round_index`` (from 0)."""
        if round_index < self.bc_rounds:
            return 1.0
        return self.beta_decay ** (round_index - self.bc_rounds + 1)
