"""Synchronous PPO over the batched engine: rollout, GAE, loss, trainer."""
