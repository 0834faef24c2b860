"""PPO: rollout -> GAE -> epochs of minibatches of whole environments -> clipped loss; the learning
rate by a schedule or adapted to the measured KL (once an update, or after every minibatch as
sample-factory's ``kl_adaptive_minibatch``). With ``kickstart`` the expert labels the rollout and its
cross-entropy joins the loss with a weight that falls to 0 (kickstarting). ``PPO.update`` is the whole
algorithm; the run loop (``srmt.loop``) does the rest."""

from __future__ import annotations

import functools

import torch

from .. import distributed
from ..config import TrainConfig
from ..loop import Learner, NonFinite, fused_adam
from ..models.policy import ActorCritic
from ..threads import adapt_threads
from .gae import gae
from .loss import masked_mean, ppo_loss
from .rollout import Rollout, RolloutWorker


class PPO(Learner):
    # the last three with --kickstart alone
    LOSS_KEYS = ("policy", "value", "entropy", "approx_kl", "kl", "clip_frac", "grad_norm", "kickstart_weight",
                 "expert_ce", "expert_agreement")  # fmt: skip
    DISTRIBUTED = True

    def __init__(self, cfg: TrainConfig, env, device: torch.device, ctx: distributed.Context):
        super().__init__(cfg, env, device, ctx)
        self.all_sum = functools.partial(distributed.all_sum, ctx=ctx)
        self.policy = ActorCritic(cfg.model).to(device)
        eps = 1e-6 if cfg.loss == "sample-factory" else 1e-5  # (sample-factory's default adam_eps)
        self.optimizer = fused_adam(self.policy.parameters(), lr=cfg.lr, eps=eps)
        self.lr = cfg.lr
        self.sampler = torch.Generator(device=device).manual_seed(cfg.seed)

    def start(self, env_seed: int, update: int) -> None:
        cfg = self.cfg
        expert = cfg.imitation.expert if cfg.kickstart else ""  # (dropped at the first update without labels)
        self.worker = RolloutWorker(self.env, self.policy, cfg.gamma, env_seed, cfg.seed, update * cfg.rollout,
                                    expert=expert)  # fmt: skip
        self.agents = float(self.all_sum(self.env.exists.sum().float()))  # over all processes, as the loop counts

    def kickstart_weight(self, update: int) -> float:
        """The expert cross-entropy's weight in update ``update``: ``kickstart`` falling linearly to 0 over
        ``kickstart_steps`` agent-steps."""
        cfg = self.cfg
        if not cfg.kickstart:
            return 0.0
        done = update * cfg.rollout * self.agents  # agent-steps before it
        return cfg.kickstart * max(0.0, 1.0 - done / cfg.kickstart_steps)

    def update(self, update: int, total_updates: int) -> dict[str, float]:
        """Collect a rollout, advantages, the optimiser steps, the learning rate."""
        cfg = self.cfg
        adapt_threads()
        kickstart = self.kickstart_weight(update)
        rollout = self.worker.collect(cfg.rollout, label=kickstart > 0)
        adv, ret = gae(rollout.reward, rollout.value, rollout.ends, rollout.next_value, cfg.gamma, cfg.gae_lambda)
        warmup = update < cfg.critic_warmup
        losses = self._optimise(rollout, adv, ret, critic_only=warmup, kickstart=kickstart)
        if rollout.expert is not None:
            same = self.all_sum(((rollout.actions == rollout.expert) & rollout.active).sum().float())
            losses["expert_agreement"] = float(same / self.all_sum(rollout.active.sum().float()).clamp(min=1))
        losses["kl"] = self._kl_after_update(rollout)
        if warmup:
            pass  # the policy did not move: its KL says nothing about the learning rate
        elif cfg.lr_schedule == "kl_adaptive":
            self._adapt_lr(losses["kl"])  # (kl_adaptive_minibatch adapted it in _optimise)
        elif cfg.lr_schedule == "linear":
            self._set_lr(cfg.lr * (1.0 - (update + 1) / total_updates))
        return losses

    def _optimise(
        self, r: Rollout, adv: torch.Tensor, ret: torch.Tensor, critic_only: bool = False, kickstart: float = 0.0
    ) -> dict[str, float]:
        """Epochs of minibatch steps on the clipped loss (plus ``kickstart`` x the cross-entropy to
        ``r.expert``); with ``critic_only``, steps of the value loss on the value head alone (the encoder
        and core features it reads are held fixed)."""
        cfg = self.cfg
        critic = {id(p) for p in self.policy.critic.parameters()}
        B, first = self.env.B, self.env.env_offset
        mask = r.active.float()
        params = list(self.policy.parameters())
        # sample-factory scales every step's learning rate by the rollout's share of active agent-steps
        # (so a rollout mostly of finished agents moves the policy less); the KL rule's rate is unscaled
        sf = cfg.loss == "sample-factory"
        step_scale = float(self.all_sum(mask.sum())) / (mask.shape[0] * self.agents) if sf else 1.0
        sums: dict[str, float] = {}
        n = 0
        for _ in range(cfg.epochs):
            # Minibatches over the global environment indices (the same on every process); each
            # process takes its own environments of each.
            order = torch.randperm(cfg.num_envs, generator=self.sampler, device=self.device)
            for chunk in order.chunk(cfg.minibatches):
                ids = chunk[(chunk >= first) & (chunk < first + B)] - first
                # Whole environments: every agent and every step, the core unrolled from the stored state.
                scored = r.actions[:, ids] if not kickstart else torch.stack([r.actions[:, ids], r.expert[:, ids]], -1)
                logp, ent, value = self.policy.evaluate(r.obs[:, ids], scored, r.state0[ids],
                                                        r.reset[:, ids], r.active[:, ids])  # fmt: skip
                if kickstart:
                    logp, expert_logp = logp.unbind(-1)  # (T, b, N) each
                parts = ppo_loss(
                    logp, ent, value, r.log_prob[:, ids], r.value[:, ids], adv[:, ids], ret[:, ids], mask[:, ids],
                    clip=cfg.clip, value_clip=cfg.value_clip, value_coef=cfg.value_coef,
                    entropy_coef=cfg.entropy_coef, normalize_advantages=cfg.normalize_advantages, form=cfg.loss,
                    all_sum=self.all_sum,
                )  # fmt: skip
                total = parts.total
                if kickstart:
                    expert_ce = masked_mean(-expert_logp, mask[:, ids], self.all_sum)
                    total = total + kickstart * expert_ce
                    sums["expert_ce"] = sums.get("expert_ce", 0.0) + float(self.all_sum(expert_ce.detach()))
                parts = type(parts)(*[self.all_sum(v) if k else v for k, v in enumerate(parts)])  # whole-batch values
                if not torch.isfinite(total):
                    raise NonFinite("the loss")
                self.optimizer.zero_grad(set_to_none=True)
                (cfg.value_coef * parts.value if critic_only else total).backward()
                distributed.all_sum_grads(params, self.ctx)
                if critic_only:
                    for p in params:
                        if id(p) not in critic:
                            p.grad = None  # Adam leaves a parameter without a gradient (and its moments) alone
                grad_norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.max_grad_norm)
                if step_scale != 1.0:
                    for group in self.optimizer.param_groups:
                        group["lr"] = self.lr * step_scale
                self.optimizer.step()
                if cfg.lr_schedule == "kl_adaptive_minibatch" and not critic_only:
                    # sample-factory's rule: this minibatch's KL to the rollout policy, measured before
                    # its step, so it holds the drift of the minibatches before it (zero on the first)
                    self._adapt_lr(float(parts.approx_kl))
                # one op over all parameters: a check per tensor was 2.5% of an update on the Bottleneck
                if not torch.isfinite(torch.cat([p.detach().reshape(-1) for p in params])).all():
                    raise NonFinite("a parameter")
                for key, v in parts._asdict().items():
                    sums[key] = sums.get(key, 0.0) + float(v.detach())
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(grad_norm)
                n += 1
        out = {k: v / n for k, v in sums.items()}
        if kickstart:
            out["kickstart_weight"] = kickstart
        return out

    @torch.no_grad()
    def _kl_after_update(self, r: Rollout, max_agents: int = 128) -> float:
        """KL(rollout policy || updated policy) on the first whole environments (by global index) that
        hold up to ``max_agents`` agent slots: 64 environments of the Bottleneck, 2 of a 64-agent
        lifelong batch, so the estimate rests on the same number of agent-steps everywhere and costs
        one extra forward pass of a few environments, not of the whole rollout. Measured after the
        optimiser steps: during a single epoch's first minibatch the two policies are the same."""
        max_envs = max(1, max_agents // self.env.N)
        first = self.env.env_offset
        ids = torch.arange(max(0, min(max_envs - first, self.env.B)), device=self.device)  # global index < max_envs
        logp, _, _ = self.policy.evaluate(r.obs[:, ids], r.actions[:, ids], r.state0[ids], r.reset[:, ids],
                                          r.active[:, ids])  # fmt: skip
        log_ratio = logp - r.log_prob[:, ids]
        mask = r.active[:, ids].float()
        kl = self.all_sum((((log_ratio.exp() - 1) - log_ratio) * mask).sum())
        return float(kl / self.all_sum(mask.sum()).clamp(min=1.0))

    def _adapt_lr(self, kl: float) -> None:
        cfg = self.cfg
        if kl > 2.0 * cfg.target_kl:
            self._set_lr(max(cfg.lr_min, self.lr / 1.5))
        elif kl < 0.5 * cfg.target_kl:
            self._set_lr(min(cfg.lr_max, self.lr * 1.5))

    def _set_lr(self, lr: float) -> None:
        self.lr = lr
        for group in self.optimizer.param_groups:
            group["lr"] = lr
