"""The algorithms behind ``srmt train``: PPO (the default, with any core), QPLEX and MAMBA, chosen by
``TrainConfig.algo``. One place builds a training run or a checkpoint's acting network for each, so that
``srmt eval/report/plot/render`` and the sweep take every checkpoint alike."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from .checkpoint import CheckpointError
from .config import TrainConfig


def method_name(cfg: TrainConfig) -> str:
    """The method's name in records and tables: QPLEX, MAMBA, or the actor-critic's core (SRMT, RMT, ...) for
    PPO and imitation (records name the algorithm beside it)."""
    return cfg.model.core.upper() if cfg.algo in ("ppo", "imitation") else cfg.algo.upper()


def algo_label(cfg: TrainConfig) -> str:
    """The algorithm in records: ``ppo``, ``imitation``, ``ppo-kickstart`` (PPO with the expert's
    cross-entropy), or a chain such as ``imitation+ppo`` for a run that started from another's weights."""
    algo = f"{cfg.algo}-kickstart" if cfg.kickstart else cfg.algo
    return f"{cfg.init_algo}+{algo}" if cfg.init_algo else algo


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


def learner_class(algo: str):
    """The learner of ``TrainConfig.algo`` (imported on demand: each brings its own modules)."""
    if algo == "qplex":
        from .qplex.learner import QPLEX

        return QPLEX
    if algo == "mamba":
        from .mamba.learner import MAMBA

        return MAMBA
    if algo == "imitation":
        from .imitation.learner import Imitation

        return Imitation
    from .ppo.learner import PPO

    return PPO


def make_run(cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True, force: bool = False):
    """The training run of ``cfg`` in the folder ``out`` (``.run()`` trains it)."""
    from .loop import TrainingRun

    return TrainingRun(cfg, learner_class(cfg.algo), out, resume=resume, progress=progress, force=force)


def train(
    cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True, force: bool = False
) -> dict[str, float]:
    return make_run(cfg, out, resume=resume, progress=progress, force=force).run()
