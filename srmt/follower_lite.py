"""Follower's published FollowerLite weights (AIRI-Institute/learn-to-follow, ``model/follower-lite``) as an
srmt checkpoint: the ONNX file's ten initializers mapped onto ``ActorCritic`` of model size
``follower-lite`` (weights are data; none of the authors' code runs). The network then plays through
srmt's harness with Follower's observation (``--observation follower``) like any policy of ours.

Their training setting, kept in the checkpoint's config so that records and tables name it: mazes,
restart, 512-step episodes, gamma 0.9716, lr 1.3347e-4 adaptive on KL 0.008, entropy 0.01566, batch
16384, rollout 8, 2.04e7 agent-steps (``checkpoint_000001248_20447232``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .config import TrainConfig
from .models.config import model_size

# ONNX initializer -> our parameter
WEIGHT_NAMES = {
    "encoder.conv_head.0.weight": "encoder.stem.weight",
    "encoder.conv_head.0.bias": "encoder.stem.bias",
    "encoder.conv_head.1.res_block_core.1.weight": "encoder.blocks.0.conv1.weight",
    "encoder.conv_head.1.res_block_core.1.bias": "encoder.blocks.0.conv1.bias",
    "encoder.conv_head.1.res_block_core.3.weight": "encoder.blocks.0.conv2.weight",
    "encoder.conv_head.1.res_block_core.3.bias": "encoder.blocks.0.conv2.bias",
    "critic_linear.weight": "critic.weight",
    "critic_linear.bias": "critic.bias",
    "action_parameterization.distribution_linear.weight": "actor.weight",
    "action_parameterization.distribution_linear.bias": "actor.bias",
}
PUBLISHED_AGENT_STEPS = 20_447_232


def follower_lite_config() -> TrainConfig:
    """FollowerLite's setting as a ``TrainConfig`` of ours: the ``follower-lite`` preset."""
    from .config import preset

    return preset("follower-lite")


def read_onnx_weights(path: str | Path) -> dict[str, np.ndarray]:
    """The initializers of an ONNX file, by name (needs the ``onnx`` package: ``pip install srmt[onnx]``)."""
    try:
        import onnx
        from onnx import numpy_helper
    except ImportError:
        raise ValueError("onnx: reading an ONNX file needs the onnx package (pip install 'srmt[onnx]')") from None
    try:
        model = onnx.load(str(path))
    except Exception as err:  # any unreadable file: onnx raises DecodeError, OSError, ...
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(f"onnx: cannot read {path}: {reason}") from None
    return {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}


def follower_lite_state_dict(weights: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Our ``follower-lite`` state dict from the published initializers; a one-line error naming what is
    missing or misshapen."""
    from .models.policy import ActorCritic

    ours = ActorCritic(model_size("follower-lite")).state_dict()
    missing = sorted(set(WEIGHT_NAMES) - set(weights))
    if missing:
        raise ValueError(f"onnx: not FollowerLite's weights, missing {', '.join(missing)}")
    out = {}
    for theirs, mine in WEIGHT_NAMES.items():
        value = torch.from_numpy(np.array(weights[theirs], dtype=np.float32))  # a copy: onnx arrays are read-only
        if value.shape != ours[mine].shape:
            want = tuple(ours[mine].shape)
            raise ValueError(f"onnx: {theirs} has shape {tuple(value.shape)}, FollowerLite's is {want}")
        out[mine] = value
    return out


def import_follower_lite(onnx_path: str | Path, out: str | Path) -> Path:
    """Writes an srmt checkpoint with the published weights of ``onnx_path``."""
    from .checkpoint import save_policy

    state = follower_lite_state_dict(read_onnx_weights(onnx_path))
    cfg = follower_lite_config()
    payload = {"config": cfg.to_json(), "model": state, "update": 1248, "agent_steps": PUBLISHED_AGENT_STEPS}
    return save_policy(payload, Path(out))
