"""The algorithms behind ``srmt train``: PPO (the default, with any core), QPLEX and MAMBA, chosen by
``TrainConfig.algo``. One place builds a trainer or a checkpoint's acting network for either, so that
``srmt eval/report/plot/render`` and the sweep take every checkpoint alike."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from .checkpoint import CheckpointError
from .config import TrainConfig


def method_name(cfg: TrainConfig) -> str:
    """The method's name in records and tables: QPLEX, or the PPO policy's core (SRMT, RMT, ...)."""
    return cfg.algo.upper() if cfg.algo != "ppo" else cfg.model.core.upper()


def build_policy(cfg: TrainConfig) -> nn.Module:
    """The network that acts (``initial_state``, ``act``): PPO's actor-critic or QPLEX's agent network."""
    if cfg.algo == "qplex":
        from .qplex.agent import QAgent

        return QAgent(cfg.model, cfg.qplex.rnn_hidden)
    if cfg.algo == "mamba":
        from .mamba.agent import MambaAgent

        return MambaAgent(cfg.model, cfg.mamba)
    from .models.policy import ActorCritic

    return ActorCritic(cfg.model)


def policy_from_checkpoint(data: dict, device: torch.device | str = "cpu") -> tuple[nn.Module, TrainConfig]:
    cfg = TrainConfig.from_dict(json.loads(data["config"]))
    policy = build_policy(cfg).to(device)
    try:
        policy.load_state_dict(data["model"])
    except RuntimeError as err:
        reason = str(err).splitlines()[0]
        raise CheckpointError(f"checkpoint: weights do not fit the model of its config: {reason}") from None
    return policy, cfg


def make_trainer(cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True, force: bool = False):
    if cfg.algo == "qplex":
        from .qplex.trainer import QplexTrainer as Trainer
    elif cfg.algo == "mamba":
        from .mamba.trainer import MambaTrainer as Trainer
    else:
        from .ppo.trainer import Trainer
    return Trainer(cfg, out, resume=resume, progress=progress, force=force)


def train(
    cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True, force: bool = False
) -> dict[str, float]:
    return make_trainer(cfg, out, resume=resume, progress=progress, force=force).run()
