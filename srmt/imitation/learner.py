"""The imitation learner: one update is one round of DAgger (Ross et al., AISTATS 2011).

A round starts every environment afresh (seeded by the round, so a resumed run replays the same
rounds) and plays ``rollout`` steps. At every step the expert (PIBT, which sees the whole map and
every agent) plans the joint move and its actions become the labels of all active agents; the
environments that the expert drives this round (all of them in the first ``bc_rounds``, behaviour
cloning; then each with probability ``beta_decay^k``) carry out its plan, the others the learner's
sampled actions, so later rounds hold the states the learner itself reaches. The round joins the
aggregate (``buffer.py``), and the policy takes ``epochs x minibatches`` batches of whole
environment-rounds drawn from it, each unrolled window by window (``window`` steps per gradient
step, the core's state carried on, detached, from the previous window of the same episode):

    loss = mean over active agent-steps of -log pi(expert action | observation, memory)

Adam at the run's learning rate, gradients clipped at ``max_grad_norm``. Any core: with SRMT the
shared memory is trained through time like the personal one.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from .. import distributed
from ..config import TrainConfig
from ..episodes import EpisodeStats, EpisodeTracker, episode_keys
from ..loop import Learner, NonFinite, fused_adam
from ..models.policy import ActorCritic
from ..scripted import PIBT, PIBT_VARIANTS
from ..threads import adapt_threads
from .buffer import LabelledRounds


class Imitation(Learner):
    LOSS_KEYS = ("cross_entropy", "accuracy", "rollout_agreement", "beta", "grad_norm")
    LOCAL_KEYS = ("imitation_buffer",)  # 190 MB at the lifelong preset's 16 rounds

    def __init__(self, cfg: TrainConfig, env, device: torch.device, ctx: distributed.Context):
        super().__init__(cfg, env, device, ctx)
        if device.type != "cpu":
            raise ValueError("algo: imitation labels with PIBT on the CPU; train it with --device cpu")
        self.policy = ActorCritic(cfg.model).to(device)
        self.optimizer = fused_adam(self.policy.parameters(), lr=cfg.lr, eps=1e-5)
        self.lr = cfg.lr
        self.sampler = torch.Generator(device=device).manual_seed(cfg.seed)
        self.buffer = LabelledRounds(cfg.imitation.buffer_rounds, cfg.model.obs_shape)
        self._stats = EpisodeStats(env.device, episode_keys(env))
        self._distances = None  # the expert's distance fields, kept from one round to the next

    @property
    def stats(self) -> EpisodeStats:
        return self._stats

    def start(self, env_seed: int, update: int) -> None:
        # Every round resets the environments itself, from a seed of the round; this first reset only
        # puts their agents on the board, where the loop counts them.
        self.env.reset(seed=env_seed)

    def update(self, update: int, total_updates: int) -> dict[str, float]:
        adapt_threads()
        beta = self.cfg.imitation.beta(update)
        agreement = self.collect(update, beta)
        losses = self._train()
        losses.update(beta=beta, rollout_agreement=agreement, rounds_held=float(self.buffer.size))
        return losses

    # ---------------------------------------------------------------------------------------------
    # A round: the expert labels every state, the expert or the learner acts

    @torch.no_grad()  # not inference_mode: the round resets the engine, whose tensors live on outside it
    def collect(self, update: int, beta: float) -> float:
        """Plays and labels round ``update``, adds it to the aggregate; returns how often the learner's
        sampled action was the expert's (over active agent-steps)."""
        env, policy, T = self.env, self.policy, self.cfg.rollout
        seed = self.cfg.seed * 7919 + update * 104_729
        obs, info = env.reset(seed=seed)
        episodes = EpisodeTracker(env, info, self._stats)
        expert = PIBT(env, torch.arange(env.B) + seed, **PIBT_VARIANTS[self.cfg.imitation.expert])
        if self._distances is not None:
            expert.distances = self._distances
        self._distances = expert.distances
        drives = torch.rand(env.B, generator=self.sampler) < beta  # (B,) the expert acts in these
        state = policy.initial_state(env.B, env.N, env.device)
        stored = {k: [] for k in LabelledRounds.FIELDS}
        same, acted = 0.0, 0.0
        for _ in range(T):
            label = expert.actions()  # (B, N)
            out = policy.act(obs, state, episodes.reset, episodes.active, generator=self.sampler)
            active = episodes.active
            same += float(((out.action == label) & active).sum())
            acted += float(active.sum())
            for k, v in zip(LabelledRounds.FIELDS, (obs, label, episodes.reset, active)):
                stored[k].append(v)
            obs, reward, _, _, info = env.step(torch.where(drives[:, None], label, out.action))
            episodes.after_step(reward, info)
            state = out.state
        self.buffer.add(*(torch.stack(stored[k]) for k in LabelledRounds.FIELDS))
        return same / max(acted, 1.0)

    # ---------------------------------------------------------------------------------------------
    # Learning from the aggregate

    def _train(self) -> dict[str, float]:
        cfg = self.cfg
        policy, window = self.policy, cfg.imitation.window
        envs = max(1, cfg.num_envs // cfg.minibatches)
        sums = {"cross_entropy": 0.0, "accuracy": 0.0, "grad_norm": 0.0}
        n = 0
        for _ in range(cfg.epochs * cfg.minibatches):
            batch = self.buffer.sample(envs, self.sampler)
            T, B, N = batch["label"].shape
            state = policy.initial_state(B, N, self.device)
            for t in range(0, T, window):
                part = {k: v[t : t + window] for k, v in batch.items()}
                x = policy.encoder(part["obs"])  # (W, B, N, D)
                y, state = policy.core.unroll(x, state, part["reset"], part["active"])
                logits = policy.actor(y)  # (W, B, N, 5)
                mask = part["active"].float()
                count = mask.sum().clamp(min=1.0)
                ce = F.cross_entropy(logits.flatten(0, 2), part["label"].flatten(), reduction="none")
                loss = (ce.reshape(mask.shape) * mask).sum() / count
                if not torch.isfinite(loss):
                    raise NonFinite("the cross-entropy")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                state = state.detach()
                right = ((logits.argmax(-1) == part["label"]).float() * mask).sum() / count
                sums["cross_entropy"] += float(loss.detach())
                sums["accuracy"] += float(right)
                sums["grad_norm"] += float(grad_norm)
                n += 1
        return {k: v / n for k, v in sums.items()}

    # ---------------------------------------------------------------------------------------------
    # Checkpoints: the base state and the aggregate (so that a resumed run continues exactly; a sweep's
    # park leaves the aggregate out, and a run resumed from it starts a new one)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "imitation_buffer": self.buffer.state_dict()}

    def load_state_dict(self, data: dict) -> None:
        super().load_state_dict(data)
        if "imitation_buffer" in data:
            self.buffer.load_state_dict(data["imitation_buffer"])
