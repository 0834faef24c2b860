"""The QPLEX learner (the run loop, ``srmt.loop``, does the run folder, logs, checkpoints, training-map
evaluations, signals and early stopping).

One ``update`` here: every environment steps ``rollout`` times with epsilon-greedy actions, the episodes
that finished go to the replay, then one gradient step per ``episodes_per_update`` finished episodes
(PyMARL: one per episode), each on ``batch_episodes`` whole episodes:

    y_t = r_t + gamma (1 - terminal_t) Q_tot^target(s_{t+1}, argmax_a Q_online(o_{t+1}))   (double Q)
    loss = mean over the steps that happened of (Q_tot(s_t, a_t) - y_t)^2

RMSprop (alpha 0.99, eps 1e-5), gradients clipped, and a hard copy into the target networks whenever
``target_update_episodes`` more episodes were collected. Differences from PyMARL's single-environment
loop: many environments are collected at once (the budget counts agent-steps, as for PPO); a time
limit bootstraps (PyMARL's POGEMA wrapper made it terminal); "stay" is a legal action (that wrapper's
action mask made it unavailable). A resumed run starts with an empty replay (the buffer is not
checkpointed: 5000 episodes are several hundred MB).
"""

from __future__ import annotations

import copy

import torch

from .. import distributed
from ..config import TrainConfig
from ..loop import Learner, NonFinite
from ..threads import adapt_threads
from .agent import QAgent
from .mixer import DuplexMixer
from .replay import EpisodeCollector, EpisodeReplay, global_state, state_dim


class QPLEX(Learner):
    LOSS_KEYS = ("td_loss", "grad_norm", "q_taken", "target", "target_dueling", "epsilon", "gradient_steps")

    def __init__(self, cfg: TrainConfig, env, device: torch.device, ctx: distributed.Context):
        super().__init__(cfg, env, device, ctx)
        q = cfg.qplex
        self.policy = QAgent(cfg.model, q.rnn_hidden).to(self.device)
        self.map_shape = env.map_shape
        cells = self.map_shape[0] * self.map_shape[1]
        self.mixer = DuplexMixer(state_dim(cells, env.N), env.N, q.mixer_embed, q.num_kernel,
                                 q.adv_hypernet_layers).to(self.device)  # fmt: skip
        self.target_policy, self.target_mixer = copy.deepcopy(self.policy), copy.deepcopy(self.mixer)
        for p in (*self.target_policy.parameters(), *self.target_mixer.parameters()):
            p.requires_grad_(False)
        self.params = [*self.policy.parameters(), *self.mixer.parameters()]
        self.optimizer = torch.optim.RMSprop(self.params, lr=cfg.lr, alpha=0.99, eps=1e-5)
        self.lr = cfg.lr
        self.sampler = torch.Generator(device=device).manual_seed(cfg.seed)
        max_steps = cfg.episode_steps  # every training task cuts its episodes there
        self.replay = EpisodeReplay(q.buffer_episodes, max_steps, env.N, cfg.model.obs_shape,
                                    cells, self.device)  # fmt: skip
        self.episodes = 0  # collected
        self.gradient_steps = 0
        self.credited = 0  # gradient steps the collected episodes have paid for (taken or skipped)
        self.last_target_update = 0  # episodes collected at the last copy into the target networks
        self.env_steps = 0

    def start(self, env_seed: int, update: int) -> None:
        self.worker = EpisodeCollector(self.env, self.policy, self.replay, self.cfg.qplex, env_seed, self.env_steps)

    def update(self, update: int, total_updates: int) -> dict[str, float]:
        cfg, q = self.cfg, self.cfg.qplex
        adapt_threads()
        self.episodes += self.worker.collect(cfg.rollout)
        self.env_steps = self.worker.env_steps
        due = int(self.episodes / q.episodes_per_update) - self.credited
        self.credited += due
        sums: dict[str, float] = {}
        steps = due if self.replay.size >= q.batch_episodes else 0  # before that, nothing to learn from
        for _ in range(steps):
            for key, value in self._gradient_step().items():
                sums[key] = sums.get(key, 0.0) + value
            if self.episodes - self.last_target_update >= q.target_update_episodes:
                self.update_targets()
        if steps:  # an update without a gradient step logs the latest one's values
            self.last_losses = {k: v / steps for k, v in sums.items()}
        losses = dict(getattr(self, "last_losses", {}))
        losses.update(epsilon=q.epsilon(self.env_steps), gradient_steps=float(self.gradient_steps),
                      replay_episodes=float(self.replay.size))  # fmt: skip
        return losses

    def update_targets(self) -> None:
        self.target_policy.load_state_dict(self.policy.state_dict())
        self.target_mixer.load_state_dict(self.mixer.state_dict())
        self.last_target_update = self.episodes

    def td_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """The masked mean squared TD error of a replay batch, and what to log about it."""
        cfg = self.cfg
        actions, alive = batch["actions"], batch["alive"]  # (T, B, N), (T+1, B, N)
        T1, B, N = alive.shape
        obs = batch["obs"].float()  # (T+1, B, N, C, S, S)
        states = global_state(batch["obstacles"].expand(T1, -1, -1), batch["pos"],
                              batch["goal"].expand(T1, -1, -1, -1), alive, self.map_shape)  # (T+1, B, D)  # fmt: skip
        q_all = self.policy.unroll(obs, actions)  # (T+1, B, N, 5)
        taken = q_all[:-1].gather(-1, actions[..., None]).squeeze(-1)  # (T, B, N)
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731  (T, B, ...) -> (T*B, ...)
        q_tot = self.mixer(flat(taken), flat(q_all[:-1].max(-1).values.detach()), flat(states[:-1]), flat(actions),
                           flat(alive[:-1])).reshape(T1 - 1, B)  # fmt: skip
        with torch.no_grad():
            q_next = self.target_policy.unroll(obs, actions)[1:]  # (T, B, N, 5)
            chooser = q_all[1:] if cfg.qplex.double_q else q_next
            best = chooser.argmax(-1)  # (T, B, N)
            best_q = q_next.gather(-1, best[..., None]).squeeze(-1)
            next_max = flat(q_next.max(-1).values)
            target = self.target_mixer(flat(best_q), next_max, flat(states[1:]), flat(best),
                                       flat(alive[1:])).reshape(T1 - 1, B)  # fmt: skip
            y = batch["reward"] + cfg.gamma * (~batch["terminal"]).float() * target
            # The dueling part of the target, sum_i lambda_i A_i <= 0: non-zero wherever the online
            # network's argmax (double Q) is not the target network's. Logged to watch its bias.
            values = (self.target_mixer.transform(next_max, flat(states[1:])) * flat(alive[1:])).sum(-1)
            dueling = target - values.reshape(T1 - 1, B)
        mask = batch["mask"].float()
        loss = (((q_tot - y) * mask) ** 2).sum() / mask.sum()
        n = float(mask.sum())
        mean = lambda x: float((x * mask).sum()) / n  # noqa: E731
        return loss, {"q_taken": mean(q_tot.detach()), "target": mean(y), "target_dueling": mean(dueling)}

    def _gradient_step(self) -> dict[str, float]:
        loss, logged = self.td_loss(self.replay.sample(self.cfg.qplex.batch_episodes, self.sampler))
        if not torch.isfinite(loss):
            raise NonFinite("the TD loss")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, self.cfg.max_grad_norm)
        self.optimizer.step()
        self.gradient_steps += 1
        return {"td_loss": float(loss.detach()), "grad_norm": float(grad_norm), **logged}

    # ---------------------------------------------------------------------------------------------
    # Checkpoints: the base state (agent network as "model", optimiser, sampler) and the rest

    def state_dict(self) -> dict:
        payload = super().state_dict()
        payload.update(
            target_model=self.target_policy.state_dict(),
            mixer=self.mixer.state_dict(),
            target_mixer=self.target_mixer.state_dict(),
            qplex_counters=torch.tensor(
                [self.episodes, self.gradient_steps, self.credited, self.last_target_update, self.env_steps]
            ),  # fmt: skip
        )
        return payload

    def load_state_dict(self, data: dict) -> None:
        super().load_state_dict(data)
        self.target_policy.load_state_dict(data["target_model"])
        self.mixer.load_state_dict(data["mixer"])
        self.target_mixer.load_state_dict(data["target_mixer"])
        self.episodes, self.gradient_steps, self.credited, self.last_target_update, self.env_steps = (
            int(v) for v in data["qplex_counters"]
        )
