"""MAMBA's own settings (``TrainConfig.mamba``). Defaults are the authors' SMAC-optimal configuration,
which the POGEMA benchmark also uses; ``mamba-small-<reward>`` presets shrink it for a CPU."""

from __future__ import annotations

from dataclasses import dataclass

WEIGHT_INITS = ("authors", "pytorch")


@dataclass(frozen=True)
class MambaConfig:
    mamba_hidden: int = 256
    """MAMBA: width of every MLP and of the agent-axis attention (HIDDEN, also EMBED)"""
    deterministic: int = 256
    """MAMBA: GRU state of the world model (DETERMINISTIC)"""
    categoricals: int = 32
    """MAMBA: categorical variables of the stochastic state"""
    classes: int = 32
    """MAMBA: classes of each categorical"""
    attention_layers: int = 3
    """MAMBA: transformer layers over the agent axis in the transition"""
    attention_heads: int = 8
    mamba_dropout: float = 0.1
    """MAMBA: dropout of the transition's transformer"""
    kl_balance: float = 0.8
    """MAMBA: weight of KL(sg posterior || prior) (the prior learns); 1 - it for the posterior"""
    horizon: int = 15
    """MAMBA: imagined steps from each posterior state"""
    lam: float = 0.95
    """MAMBA: lambda of the imagined lambda-returns (gamma is TrainConfig.gamma)"""
    seq_length: int = 20
    """MAMBA: steps of each replayed sequence"""
    batch_seqs: int = 40
    """MAMBA: sequences per world-model and agent update"""
    capacity: int = 250_000
    """MAMBA: replay capacity in environment steps"""
    min_buffer: int = 500
    """MAMBA: environment steps stored before learning starts"""
    model_epochs: int = 60
    """MAMBA: world-model updates per training round"""
    agent_epochs: int = 4
    """MAMBA: actor-critic updates (each an imagination from a fresh batch) per training round"""
    episodes_per_round: float = 1.0
    """MAMBA: collected episodes per training round (the authors: a round after every episode)"""
    ppo_epochs: int = 5
    ppo_minibatch: int = 2000
    """MAMBA: imagined samples (agent-steps) per PPO minibatch"""
    actor_lr: float = 5e-4
    critic_lr: float = 5e-4
    model_lr: float = 2e-4
    entropy: float = 1e-3
    """MAMBA: actor entropy bonus, multiplied by entropy_decay after every PPO minibatch"""
    entropy_decay: float = 0.99998
    weight_init: str = "authors"
    """MAMBA: authors (every weight matrix Xavier-uniform in the world model and critic, orthogonal in the
    actor, as the authors' learner does) | pytorch (PyTorch's layer defaults)"""

    def validate(self) -> None:
        for name in ("mamba_hidden", "deterministic", "categoricals", "classes", "attention_layers", "attention_heads",
                     "horizon", "seq_length", "batch_seqs", "capacity", "ppo_epochs", "ppo_minibatch"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if self.mamba_hidden % self.attention_heads:
            raise ValueError(
                f"attention_heads: {self.attention_heads} does not divide mamba_hidden {self.mamba_hidden}"
            )
        for name in ("kl_balance", "lam", "mamba_dropout"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: must be between 0 and 1, got {getattr(self, name)}")
        for name in ("model_epochs", "agent_epochs", "min_buffer"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be 0 or more, got {getattr(self, name)}")
        if self.weight_init not in WEIGHT_INITS:
            raise ValueError(f"weight_init: must be one of {', '.join(WEIGHT_INITS)}, got {self.weight_init!r}")
        if not self.episodes_per_round > 0:
            raise ValueError(f"episodes_per_round: must be greater than 0, got {self.episodes_per_round}")

    @property
    def stoch(self) -> int:
        return self.categoricals * self.classes

    @property
    def feature(self) -> int:
        """Size of the model state [z, h] that heads, actor and critic read."""
        return self.stoch + self.deterministic
