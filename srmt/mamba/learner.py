"""The MAMBA learner (the run loop, ``srmt.loop``, does the run folder, logs, checkpoints, training-map
evaluations, signals and early stopping).

One ``update``: every environment steps ``rollout`` times, sampling the posterior and the actor; the
steps go to the replay. Then, once ``min_buffer`` environment steps are stored, one training round per
``episodes_per_round`` finished episodes (the authors: a round after every episode), each round
``model_epochs`` world-model updates and ``agent_epochs`` actor-critic updates, every update on
``batch_seqs`` sequences of ``seq_length`` steps:

- world model: KL (balanced) + observation (summed over its features) + reward + discount + action
  ("info") losses, weights 1;
- actor-critic: from every posterior state of the batch, ``horizon`` imagined steps of all agents
  jointly; the team reward and discount are the agents' means; lambda-returns bootstrapped from the
  critic as the last update left it; PPO on the imagined data (``ppo_epochs`` over minibatches of
  ``ppo_minibatch`` agent-steps, normalised advantages, decaying entropy bonus); the critic regresses
  the returns. (The authors' learner keeps an "old critic" for this, refreshed after every minibatch,
  so that when returns are computed it is the critic itself, which SMAC runs use directly; one
  critic pass serves returns and advantages.) Adam everywhere, gradients clipped at 100. The
  world model's dropout acts only in its own updates (eval mode while collecting and imagining).

Differences from the authors' loop: many environments are collected at once (the budget counts
agent-steps, as for PPO); a time limit is not a terminal state (the discount target is 0 only where an
agent reached its goal); sequences start from the zero state. A resumed run starts with an empty replay.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from .. import distributed
from ..config import TrainConfig
from ..envs.grid import GridEnv
from ..episodes import EpisodeTracker
from ..loop import Learner, NonFinite
from ..models.policy import NUM_ACTIONS
from ..threads import adapt_threads
from .agent import MambaAgent
from .networks import balanced_kl, sample_categoricals
from .replay import SequenceReplay

GRAD_CLIP = 100.0


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mask = mask.to(x.dtype)
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def lambda_returns(reward: torch.Tensor, discount: torch.Tensor, value: torch.Tensor, gamma: float, lam: float):
    """reward, discount (H, ...), value (H+1, ...) -> returns (H, ...):
    R_k = r_k + gamma d_k ((1 - lam) V_{k+1} + lam R_{k+1}), R_H = V_H."""
    out, last = [], value[-1]
    for k in reversed(range(reward.shape[0])):
        last = reward[k] + gamma * discount[k] * ((1.0 - lam) * value[k + 1] + lam * last)
        out.append(last)
    return torch.stack(out[::-1])


class MambaCollector:
    """Steps the environments with the agent (posterior and actor sampled) and stores every step."""

    def __init__(self, env: GridEnv, agent: MambaAgent, replay: SequenceReplay, seed: int, sample_seed: int):
        self.env, self.agent, self.replay = env, agent, replay
        self.generator = torch.Generator(device=env.device).manual_seed(sample_seed)
        self.obs, info = env.reset(seed=seed)
        self.state = agent.initial_state(env.B, env.N, env.device)
        self.episodes = EpisodeTracker(env, info)
        self.stats = self.episodes.stats

    @torch.inference_mode()
    def collect(self, steps: int) -> int:
        env, agent, episodes, finished = self.env, self.agent, self.episodes, 0
        for _ in range(steps):
            was_active, first = episodes.active, episodes.first
            feature, h, z = agent.observe(self.obs, self.state, episodes.reset, was_active, self.generator)
            probs = torch.softmax(agent.actor(feature), -1)
            action = torch.multinomial(probs.reshape(-1, NUM_ACTIONS), 1, generator=self.generator).reshape(
                env.B, env.N
            )
            next_obs, r, terminated, _, info = env.step(action)
            r = r * was_active
            self.replay.add(self.obs.flatten(2), action, r, terminated & was_active, was_active, first)
            finished += episodes.after_step(r, info)
            self.state = agent.pack(h, z, action, was_active)
            self.obs = next_obs
        return finished


class MAMBA(Learner):
    LOSS_KEYS = ("model_kl", "model_recon", "model_info", "model_reward", "model_discount", "actor_loss",
                 "critic_loss", "actor_entropy", "imagined_return", "rounds", "entropy_coef")  # fmt: skip

    def __init__(self, cfg: TrainConfig, env, device: torch.device, ctx: distributed.Context):
        super().__init__(cfg, env, device, ctx)
        m = cfg.mamba
        self.policy = MambaAgent(cfg.model, m).to(self.device)
        self.optimizer = torch.optim.Adam(self.policy.model.parameters(), lr=m.model_lr)  # the world model's
        self.actor_optimizer = torch.optim.Adam(self.policy.actor.parameters(), lr=m.actor_lr, weight_decay=1e-5)
        self.critic_optimizer = torch.optim.Adam(self.policy.critic.parameters(), lr=m.critic_lr)
        self.lr = m.model_lr
        self.sampler = torch.Generator(device=device).manual_seed(cfg.seed)
        self.replay = SequenceReplay(m.capacity, env.B, env.N, self.policy.obs_dim, self.device)
        self.episodes, self.rounds, self.credited, self.entropy = 0, 0, 0, m.entropy

    def start(self, env_seed: int, update: int) -> None:
        self.worker = MambaCollector(self.env, self.policy, self.replay, env_seed, self.cfg.seed * 7919 + update)

    def update(self, update: int, total_updates: int) -> dict[str, float]:
        cfg, m = self.cfg, self.cfg.mamba
        adapt_threads()
        # the authors' world model is in eval mode (no dropout) while it acts and imagines, in train mode
        # only for its own updates (_model_step); evaluations in between leave the policy in train mode
        self.policy.model.eval()
        self.episodes += self.worker.collect(cfg.rollout)
        due = int(self.episodes / m.episodes_per_round) - self.credited
        self.credited += due
        ready = self.replay.env_steps >= m.min_buffer and self.replay.size >= m.seq_length
        sums: dict[str, float] = {}
        counts: dict[str, int] = {}

        def add(values: dict[str, float]) -> None:
            for k, v in values.items():
                sums[k], counts[k] = sums.get(k, 0.0) + v, counts.get(k, 0) + 1

        for _ in range(due if ready else 0):
            for _ in range(m.model_epochs):
                add(self._model_step())
            for _ in range(m.agent_epochs):
                add(self._agent_step())
            self.rounds += 1
        if sums:  # an update without training logs the latest round's values
            self.last_losses = {k: v / counts[k] for k, v in sums.items()}
        losses = dict(getattr(self, "last_losses", {}))
        losses.update(
            rounds=float(self.rounds), replay_env_steps=float(self.replay.env_steps), entropy_coef=self.entropy
        )
        return losses

    # ---------------------------------------------------------------------------------------------
    # World model

    def filter(self, seq: dict[str, torch.Tensor], sample: bool = True):
        """The posterior states of replayed sequences: h, z, prior and posterior logits, each (L, B, N, ...),
        and ``after`` (L, B, N, D): h after each step's action, without an episode reset (what reward and
        discount are predicted from: MAMBA predicts them after the next transition)."""
        model, cfg = self.policy.model, self.cfg.mamba
        obs, action, alive, first = seq["obs"], seq["action"], seq["alive"], seq["first"]
        L, B, N = alive.shape
        zeros_h = torch.zeros(B, N, cfg.deterministic, device=obs.device)
        zeros_z = torch.zeros(B, N, cfg.stoch, device=obs.device)
        zeros_a = torch.zeros(B, N, NUM_ACTIONS, device=obs.device)
        embed = model.encoder(obs)  # (L, B, N, H)
        hs, zs, posts, after = [], [], [], []
        h = model.transition(zeros_h, zeros_z, zeros_a, alive[0])  # every sequence starts from the zero state
        z = zeros_z
        for t in range(L):
            if t > 0:
                h = model.transition(h, z, F.one_hot(action[t - 1], NUM_ACTIONS).float(), alive[t - 1])
                after.append(h)
                ids = first[t].nonzero().squeeze(1)
                if len(ids):  # a new episode begins in these sequences: its own zero state
                    h = h.clone()
                    h[ids] = model.transition(zeros_h[ids], zeros_z[ids], zeros_a[ids], alive[t][ids])
            post = model.posterior(h, embed[t])
            z = sample_categoricals(post, self.sampler if sample else None, mode=not sample)
            hs.append(h), zs.append(z), posts.append(post)
        after.append(model.transition(h, z, F.one_hot(action[L - 1], NUM_ACTIONS).float(), alive[L - 1]))
        h = torch.stack(hs)
        # the prior feeds nothing back into the filter: one call for all steps, not one per step
        return h, torch.stack(zs), model.prior(h), torch.stack(posts), torch.stack(after)

    def model_loss(self, seq: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        model, m = self.policy.model, self.cfg.mamba
        h, z, prior, post, after = self.filter(seq)
        alive, first = seq["alive"], seq["first"]
        feature = torch.cat([z, h], -1)
        hidden = model.decoder_hidden(feature)
        # summed over the observation's features, as the authors' rec_loss does: a mean over them would
        # weigh reconstruction 1/75 as much against the KL and let the posterior collapse onto the prior
        recon = masked_mean(F.smooth_l1_loss(model.decoder_out(hidden), seq["obs"], reduction="none").sum(-1), alive)
        # the action that led to each state (none at a sequence's or an episode's first step)
        led = alive[:-1] & ~first[1:, :, None]
        info = masked_mean(F.cross_entropy(model.action_head(hidden[1:]).flatten(0, 2), seq["action"][:-1].flatten(),
                                           reduction="none").reshape(led.shape), led)  # fmt: skip
        kl = masked_mean(balanced_kl(post, prior, m.kl_balance), alive)
        next_feature = torch.cat([z, after], -1)
        predicted_reward = model.reward_head(next_feature).squeeze(-1)
        reward = masked_mean(F.smooth_l1_loss(predicted_reward, seq["reward"], reduction="none"), alive)
        continues = model.discount_head(next_feature).squeeze(-1)  # logits of "the agent's episode goes on"
        bce = F.binary_cross_entropy_with_logits(continues, (~seq["done"]).float(), reduction="none")
        discount = masked_mean(bce, alive)
        total = kl + recon + info + reward + discount
        parts = {"model_kl": kl, "model_recon": recon, "model_info": info, "model_reward": reward,
                 "model_discount": discount}  # fmt: skip
        return total, {k: float(v.detach()) for k, v in parts.items()}

    def _model_step(self) -> dict[str, float]:
        m = self.cfg.mamba
        self.policy.model.train()
        loss, logged = self.model_loss(self.replay.sample(m.batch_seqs, m.seq_length, self.sampler))
        self._step(self.optimizer, self.policy.model.parameters(), loss, "the world-model loss")
        self.policy.model.eval()
        return logged

    def _step(self, optimizer, params, loss: torch.Tensor, what: str) -> None:
        if not torch.isfinite(loss):
            raise NonFinite(what)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(list(params), GRAD_CLIP)
        optimizer.step()

    # ---------------------------------------------------------------------------------------------
    # Behaviour, learned in imagination

    @torch.no_grad()
    def imagine(self, seq: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``horizon`` joint imagined steps from every posterior state of ``seq``: features (H+1, M, N, F),
        actions and their log-probabilities (H, M, N), team reward and discount (H, M), alive (M, N)."""
        model, actor, m = self.policy.model, self.policy.actor, self.cfg.mamba
        h, z, _, _, _ = self.filter(seq)
        alive = seq["alive"].flatten(0, 1)  # (M, N), M = L * B imagined worlds
        keep = alive.any(1)
        h, z, alive = h.flatten(0, 1)[keep], z.flatten(0, 1)[keep], alive[keep]
        features, actions, log_probs, afters = [torch.cat([z, h], -1)], [], [], []
        for _ in range(m.horizon):
            logits = actor(features[-1])
            probs = torch.softmax(logits, -1)
            action = torch.multinomial(probs.reshape(-1, NUM_ACTIONS), 1, generator=self.sampler).reshape(alive.shape)
            log_probs.append(torch.log_softmax(logits, -1).gather(-1, action[..., None]).squeeze(-1))
            h = model.transition(h, z, F.one_hot(action, NUM_ACTIONS).float(), alive)
            afters.append(torch.cat([z, h], -1))  # what reward and discount are predicted from
            z = sample_categoricals(model.prior(h), self.sampler)
            actions.append(action)
            features.append(torch.cat([z, h], -1))
        # The heads feed nothing back: one call for all imagined steps. The team's reward and discount
        # are the means over the agents on the board.
        after = torch.stack(afters)  # (H, M, N, F)
        weight = alive.float() / alive.sum(1, keepdim=True)  # (M, N)
        rewards = (model.reward_head(after).squeeze(-1) * weight).sum(-1)  # (H, M)
        discounts = (torch.sigmoid(model.discount_head(after).squeeze(-1)) * weight).sum(-1)
        return {"feature": torch.stack(features), "action": torch.stack(actions), "log_prob": torch.stack(log_probs),
                "reward": rewards, "discount": discounts, "alive": alive}  # fmt: skip

    def _agent_step(self) -> dict[str, float]:
        m, gamma = self.cfg.mamba, self.cfg.gamma
        actor, critic = self.policy.actor, self.policy.critic
        im = self.imagine(self.replay.sample(m.batch_seqs, m.seq_length, self.sampler))
        H1, M, N, Fe = im["feature"].shape
        alive = im["alive"]
        with torch.no_grad():
            value = critic(im["feature"].flatten(0, 1), alive.repeat(H1, 1)).reshape(H1, M, N)
            returns = lambda_returns(im["reward"][..., None], im["discount"][..., None], value, gamma, m.lam)
            advantage = returns - value[:-1]
            mask = alive.expand(H1 - 1, M, N)
            mean = masked_mean(advantage, mask)
            std = masked_mean((advantage - mean) ** 2, mask).sqrt()
            advantage = (advantage - mean) / (std + 1e-8)
        # samples: (imagined step, world) pairs, each with all its agents (the critic attends over them)
        feature, action = im["feature"][:-1].flatten(0, 1), im["action"].flatten(0, 1)
        old_log_prob, adv, ret = im["log_prob"].flatten(0, 1), advantage.flatten(0, 1), returns.flatten(0, 1)
        sample_alive = alive.repeat(H1 - 1, 1)
        per_batch = max(1, m.ppo_minibatch // N)
        sums = {"actor_loss": 0.0, "critic_loss": 0.0, "actor_entropy": 0.0}
        n = 0
        for _ in range(m.ppo_epochs):
            order = torch.randperm(feature.shape[0], generator=self.sampler)
            for ids in order.split(per_batch):
                ids = ids.to(feature.device)
                a_mask = sample_alive[ids]
                log_probs = torch.log_softmax(actor(feature[ids]), -1)
                new = log_probs.gather(-1, action[ids][..., None]).squeeze(-1)
                ratio = torch.exp(new - old_log_prob[ids])
                surrogate = torch.min(ratio * adv[ids], ratio.clamp(1 - 0.2, 1 + 0.2) * adv[ids])
                entropy = -(log_probs.exp() * log_probs).sum(-1)
                actor_loss = -masked_mean(surrogate + self.entropy * entropy, a_mask)
                self._step(self.actor_optimizer, actor.parameters(), actor_loss, "the actor loss")
                critic_loss = 0.5 * masked_mean((critic(feature[ids], a_mask) - ret[ids]) ** 2, a_mask)
                self._step(self.critic_optimizer, critic.parameters(), critic_loss, "the critic loss")
                self.entropy *= m.entropy_decay
                sums["actor_loss"] += float(actor_loss.detach())
                sums["critic_loss"] += float(critic_loss.detach())
                sums["actor_entropy"] += float(masked_mean(entropy.detach(), a_mask))
                n += 1
        sums = {k: v / n for k, v in sums.items()}
        sums["imagined_return"] = float(masked_mean(returns, alive.expand_as(returns)))
        return sums

    # ---------------------------------------------------------------------------------------------
    # Checkpoints: the base state (agent as "model", world-model optimiser, sampler) and the rest

    def state_dict(self) -> dict:
        payload = super().state_dict()
        payload.update(
            actor_optimizer=self.actor_optimizer.state_dict(),
            critic_optimizer=self.critic_optimizer.state_dict(),
            mamba_counters=torch.tensor([self.episodes, self.rounds, self.credited]),
            mamba_entropy=self.entropy,
        )
        return payload

    def load_state_dict(self, data: dict) -> None:
        super().load_state_dict(data)
        # (older checkpoints also hold a "target_critic": a copy of the critic, not needed)
        self.actor_optimizer.load_state_dict(data["actor_optimizer"])
        self.critic_optimizer.load_state_dict(data["critic_optimizer"])
        self.episodes, self.rounds, self.credited = (int(v) for v in data["mamba_counters"])
        self.entropy = float(data["mamba_entropy"])
