"""QPLEX's own settings (``TrainConfig.qplex``); the shared ones (lr, gamma, gradient clip, budget,
environments) are ``TrainConfig`` fields, set by the ``qplex-<reward>`` presets."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QplexConfig:
    rnn_hidden: int = 64
    """QPLEX: the agent network's GRU width (PyMARL's rnn_hidden_dim)"""
    buffer_episodes: int = 5000
    """QPLEX: whole episodes kept in the replay buffer"""
    batch_episodes: int = 32
    """QPLEX: episodes per gradient step"""
    episodes_per_update: float = 1.0
    """QPLEX: collected episodes per gradient step (PyMARL: 1, one update after every episode)"""
    target_update_episodes: int = 200
    """QPLEX: collected episodes between hard copies into the target networks"""
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_anneal_steps: int = 50_000
    """QPLEX: environment steps (one per environment per step, as PyMARL's t_env) over which epsilon
    falls linearly from epsilon_start to epsilon_end"""
    mixer_embed: int = 64
    """QPLEX: width of the mixer's hypernetworks (hypernet_embed)"""
    num_kernel: int = 4
    """QPLEX: heads of the lambda (importance weight) network"""
    adv_hypernet_layers: int = 1
    """QPLEX: layers of each lambda head's extractors (1: linear; 2 or 3: MLPs of mixer_embed)"""
    double_q: bool = True
    """QPLEX: the target's action from the online network (double Q-learning)"""

    def validate(self) -> None:
        for name in ("rnn_hidden", "buffer_episodes", "batch_episodes", "target_update_episodes", "mixer_embed",
                     "num_kernel"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if self.batch_episodes > self.buffer_episodes:
            raise ValueError(
                f"batch_episodes: {self.batch_episodes} is more than buffer_episodes {self.buffer_episodes}"
            )
        if not self.episodes_per_update > 0:
            raise ValueError(f"episodes_per_update: must be greater than 0, got {self.episodes_per_update}")
        if self.adv_hypernet_layers not in (1, 2, 3):
            raise ValueError(f"adv_hypernet_layers: must be 1, 2 or 3, got {self.adv_hypernet_layers}")
        for name in ("epsilon_start", "epsilon_end"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: must be between 0 and 1, got {getattr(self, name)}")
        if self.epsilon_anneal_steps < 0:
            raise ValueError(f"epsilon_anneal_steps: must be 0 or more, got {self.epsilon_anneal_steps}")

    def epsilon(self, env_steps: int) -> float:
        """The exploration rate after ``env_steps`` environment steps."""
        if self.epsilon_anneal_steps == 0:
            return self.epsilon_end
        done = min(1.0, env_steps / self.epsilon_anneal_steps)
        return self.epsilon_start + done * (self.epsilon_end - self.epsilon_start)
