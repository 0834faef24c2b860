"""Synchronous PPO over the batched engine: rollout, GAE, loss, and the learner on the run loop (``srmt.loop``)."""
