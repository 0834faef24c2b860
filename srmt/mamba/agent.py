"""The acting MAMBA agent: world model, actor and critic in one module (what a checkpoint's "model"
holds). Acting filters the observation through the world model's posterior, which attends over all
agents of the environment: MAMBA's agents communicate at execution time.

It acts like ``ActorCritic`` (``initial_state``, ``act``), so evaluation, rendering and the test suites
take it unchanged. The recurrent state per agent is [h, z, last action one-hot, was on the board].
The authors sample the posterior whenever the agent acts, and so does evaluation here: its per-episode
noise (``noise_per_agent`` values per agent and step) draws the action from its first NUM_ACTIONS values
and the posterior's categoricals from the rest, so an episode still depends on its own seed only.
``greedy`` takes the most likely class and action. (Until 2026-12-18 evaluation took the posterior's
most likely class: a policy trained on sampled states then failed where it succeeds, CSR 0.05 against
1.0 on the training maps for one checkpoint.)
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ..models.config import ModelConfig
from ..models.policy import NUM_ACTIONS, ActOutput, choose_actions
from .config import MambaConfig
from .networks import Actor, Critic, WorldModel, sample_categoricals


class MambaAgent(nn.Module):
    def __init__(self, model_cfg: ModelConfig, cfg: MambaConfig):
        super().__init__()
        self.cfg, self.model_cfg = cfg, model_cfg
        self.obs_dim = model_cfg.obs_channels * model_cfg.window**2
        self.model = WorldModel(self.obs_dim, cfg)
        self.actor = Actor(cfg)
        self.critic = Critic(cfg)
        if cfg.weight_init == "authors":
            # every weight matrix of the world model and the critic Xavier-uniform, the actor's orthogonal
            # (gain 1); biases keep PyTorch's defaults
            for module, init in ((self.model, nn.init.xavier_uniform_), (self.critic, nn.init.xavier_uniform_),
                                 (self.actor, nn.init.orthogonal_)):  # fmt: skip
                for p in module.parameters():
                    if p.dim() >= 2:
                        init(p.data)

    @property
    def noise_per_agent(self) -> int:
        """Per-episode sampling noise an evaluation gives per agent and step: the action's, then the
        posterior's (categoricals x classes)."""
        return NUM_ACTIONS + self.cfg.stoch

    @property
    def state_dim(self) -> int:
        return self.cfg.deterministic + self.cfg.stoch + NUM_ACTIONS + 1

    def initial_state(self, B: int, N: int, device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.zeros(B, N, self.state_dim, device=device)

    def unpack(self, state: torch.Tensor):
        """state (B, N, state_dim) -> h, z, last action one-hot, was-alive (bool)"""
        h, z, action, alive = state.split([self.cfg.deterministic, self.cfg.stoch, NUM_ACTIONS, 1], -1)
        return h, z, action, alive[..., 0] > 0.5

    @staticmethod
    def pack(h: torch.Tensor, z: torch.Tensor, action: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
        return torch.cat([h, z, F.one_hot(action, NUM_ACTIONS).to(h.dtype), alive.to(h.dtype)[..., None]], -1)

    def observe(self, obs: torch.Tensor, state: torch.Tensor, reset: torch.Tensor, active: torch.Tensor,
                generator: torch.Generator | None = None, mode: bool = False,
                gumbel: torch.Tensor | None = None):  # fmt: skip
        """One filtering step: obs (B, N, C, S, S), the state before it, reset (B, N) (a new episode:
        zero state), who is on the board now (B, N) -> feature [z, h] (B, N, F), h, z. The posterior
        is sampled (``generator``, or ``gumbel`` (B, N, stoch) noise) or its mode taken (``mode``)."""
        h, z, action, alive = self.unpack(state * (~reset)[..., None])
        alive = torch.where(reset, active, alive)  # at an episode's start the zero state stands for everyone
        h = self.model.transition(h, z, action, alive)
        embed = self.model.encoder(obs.flatten(2).float())
        logits = self.model.posterior(h, embed)  # (B, N, K, C)
        if gumbel is not None:
            gumbel = gumbel.reshape(logits.shape)
        z = sample_categoricals(logits, generator, mode, gumbel)
        return torch.cat([z, h], -1), h, z

    @torch.no_grad()
    def act(self, obs, state, reset, active, greedy: bool = False, generator=None, gumbel=None) -> ActOutput:
        """As ``ActorCritic.act``; ``gumbel`` (B, N, noise_per_agent) is the action's noise followed by
        the posterior's."""
        action_noise = posterior_noise = None
        if gumbel is not None:
            action_noise, posterior_noise = gumbel.split([NUM_ACTIONS, self.cfg.stoch], -1)
        feature, h, z = self.observe(obs, state, reset, active, generator, mode=greedy, gumbel=posterior_noise)
        action, log_prob = choose_actions(self.actor(feature), greedy, generator, action_noise)
        return ActOutput(action, log_prob, self.critic(feature, active), self.pack(h, z, action, active))
