"""The authors' trained weights (``Aloriosa/srmt``'s sample-factory checkpoints, ``benchmarks/authors/``) as
srmt checkpoints: ``srmt import-authors CHECKPOINT --out X.pt``. Their weights are data; none of their code
runs here. The network maps onto ours in the authors variant (``ModelConfig.variant``: their GPT-2 block
and recurrence, causal mask, detached memory, no reset), so the converted policy plays srmt's harness
(``srmt eval``, the sweep's tables) like any policy of ours; ``tests/test_authors_import.py`` checks its
action logits against what their own inference computed on their own environment.

What maps where (their sample-factory names -> ours):
- encoder (sample-factory's ResNet: stem, one block with its in-place ReLU, ReLU, a linear layer and ReLU):
  the same names as FollowerLite's (``follower_lite.WEIGHT_NAMES``), ``extra_linear.0`` -> ``proj``;
- core (Hugging Face's ``GPT2Block``, whose ``Conv1D`` weights are stored transposed): ``ln_1`` -> ``ln_self``,
  ``attn.c_attn`` (q, k, v side by side) -> ``self_attn.q`` and ``self_attn.kv``, ``attn.c_proj`` -> ``out``,
  ``ln_cross_attn`` -> ``ln_cross``, ``crossattention.q_attn`` / ``c_attn`` / ``c_proj`` -> ``cross_attn``,
  ``ln_2`` -> ``ln_mlp``, ``mlp.c_fc`` / ``c_proj`` -> ``mlp.0`` / ``mlp.2``; ``wpe`` (first H + 2 rows) ->
  ``pos``, ``ln_f``, ``mem_head`` (no bias) -> ``memory_head``; their unused ``rnn_placeholder`` is dropped;
- heads: ``critic_linear`` -> ``critic``, ``distribution_linear`` -> ``actor``.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from .config import TrainConfig, preset
from .follower_lite import WEIGHT_NAMES
from .models.config import ModelConfig, authors_model

BLOCK = "core.core_transformer."


def read_authors_checkpoint(path: str | Path, config: str | Path | None = None) -> tuple[dict, dict]:
    """Their checkpoint (a dict with ``model``, ``env_steps``, ``train_step``) and their run's ``config.json``
    (by default the run folder's: the checkpoint's grandparent). Loaded without executing pickled code:
    only tensors and numpy's scalar types (their ``best_performance``) are allowed."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint: {path} is not a file")
    config = Path(config) if config else path.parent.parent / "config.json"
    if not config.is_file():
        raise ValueError(f"config: {config} not found (their run folder's config.json; give it with --config)")
    allowed = [np.core.multiarray.scalar, np.dtype, *{type(np.dtype(t)) for t in "fdil?"}]
    try:
        with torch.serialization.safe_globals(allowed):
            data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # any unreadable file: pickle, zip and torch errors alike
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(f"checkpoint: cannot read {path} as a sample-factory checkpoint: {reason}") from None
    if not isinstance(data, dict) or "model" not in data:
        raise ValueError(f"checkpoint: {path} has no 'model' weights (not a sample-factory checkpoint)")
    try:
        settings = json.loads(config.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"config: {config} is not JSON ({err.msg}, line {err.lineno})") from None
    return data, settings


def authors_model_config(settings: dict) -> ModelConfig:
    """Our network for their run's settings: srmt (attention core, memory, shared memory), rmt (no shared
    memory) or empty (no core), at their sizes, in the authors variant, seeing their observation
    (``authors``: the path of Follower's planner without costs, as their preprocessing has it)."""
    encoder, core = settings.get("encoder", {}), settings.get("core", {})
    if encoder.get("activation_func", "ReLU") != "ReLU":
        raise ValueError(f"config: their encoder's activation {encoder['activation_func']} is not mapped (ReLU is)")
    if settings.get("attn_core") and settings.get("core_memory"):
        name = "srmt" if settings.get("use_global_memory", True) else "rmt"
    elif not settings.get("attn_core") and not settings.get("use_rnn"):
        name = "empty"
    else:
        raise ValueError("config: only their srmt, rmt and empty models are mapped (attn_core with core_memory, or "
                         "neither attn_core nor use_rnn)")  # fmt: skip
    radius = settings.get("preprocessing", {}).get("network_input_radius", 2)
    filters = encoder.get("num_filters", 64)
    projected = bool(encoder.get("extra_fc_layers", 0))
    hidden = core.get("core_hidden_size", 512) if name != "empty" else encoder.get("hidden_size", 128)
    model = authors_model(name, obs_radius=radius, encoder_filters=filters,
                       encoder_blocks=encoder.get("num_res_blocks", 1), projection=projected,
                       hidden=hidden if projected else filters * (2 * radius + 1) ** 2)  # fmt: skip
    if name == "empty":
        return model
    return replace(model, heads=core.get("num_attention_heads", 8), history=settings.get("rollout", 8))


def authors_state_dict(theirs: dict[str, torch.Tensor], model: ModelConfig) -> dict[str, torch.Tensor]:
    """Our state dict for ``model`` from their weights; a one-line error naming what is missing or misshapen."""
    from .models.policy import ActorCritic

    ours = ActorCritic(model).state_dict()
    names = dict(WEIGHT_NAMES)
    if model.projection:
        names.update({"encoder.extra_linear.0.weight": "encoder.proj.weight",
                      "encoder.extra_linear.0.bias": "encoder.proj.bias"})  # fmt: skip
    out = {mine: _take(theirs, name) for name, mine in names.items()}
    if model.core != "empty":
        D, L = model.hidden, model.history + 2
        conv = {  # GPT-2's Conv1D keeps (in, out): ours are (out, in)
            "attn.c_proj": "self_attn.out", "mlp.c_fc": "mlp.0", "mlp.c_proj": "mlp.2",
            "crossattention.q_attn": "cross_attn.q", "crossattention.c_attn": "cross_attn.kv",
            "crossattention.c_proj": "cross_attn.out",
        }  # fmt: skip
        if model.core == "rmt":  # their block carries cross-attention weights that RMT never uses
            conv = {k: v for k, v in conv.items() if not k.startswith("crossattention")}
        for name, mine in conv.items():
            out[f"core.block.{mine}.weight"] = _take(theirs, BLOCK + name + ".weight").T.contiguous()
            out[f"core.block.{mine}.bias"] = _take(theirs, BLOCK + name + ".bias")
        qkv, qkv_bias = _take(theirs, BLOCK + "attn.c_attn.weight"), _take(theirs, BLOCK + "attn.c_attn.bias")
        out["core.block.self_attn.q.weight"] = qkv[:, :D].T.contiguous()
        out["core.block.self_attn.kv.weight"] = qkv[:, D:].T.contiguous()
        out["core.block.self_attn.q.bias"], out["core.block.self_attn.kv.bias"] = qkv_bias[:D], qkv_bias[D:]
        norms = {"ln_1": "ln_self", "ln_2": "ln_mlp"} | ({"ln_cross_attn": "ln_cross"} if model.core == "srmt" else {})
        for name, mine in norms.items():
            for part in ("weight", "bias"):
                out[f"core.block.{mine}.{part}"] = _take(theirs, f"{BLOCK}{name}.{part}")
        positions = _take(theirs, "core.wpe.weight")
        if positions.shape[0] < L:
            raise ValueError(f"checkpoint: core.wpe.weight has {positions.shape[0]} positions, the model reads {L}")
        out["core.pos"] = positions[:L].clone()
        for part in ("weight", "bias"):
            out[f"core.ln_f.{part}"] = _take(theirs, f"core.ln_f.{part}")
        out["core.memory_head.weight"] = _take(theirs, "core.mem_head.weight")
        out["core.memory_head.bias"] = torch.zeros(D)  # theirs has none
        out["core.memory_init"] = torch.zeros(D)  # their inference starts every memory at zero
    for key, value in out.items():
        if key not in ours:
            raise ValueError(f"checkpoint: their weights give {key}, which our {model.core} network lacks")
        if value.shape != ours[key].shape:
            want = tuple(ours[key].shape)
            raise ValueError(f"checkpoint: {key} would get shape {tuple(value.shape)}, ours is {want}")
    missing = sorted(set(ours) - set(out))
    if missing:
        raise ValueError(f"checkpoint: nothing of theirs maps to {', '.join(missing)}")
    return {k: v.float() for k, v in out.items()}


def _take(weights: dict[str, torch.Tensor], name: str) -> torch.Tensor:
    if name not in weights:
        raise ValueError(f"checkpoint: no {name} among their weights (not their srmt/rmt/empty model?)")
    return weights[name]


def authors_train_config(settings: dict, model: ModelConfig) -> TrainConfig:
    """Their run as a ``TrainConfig`` of ours, for the records: the Bottleneck, the sparse reward (their
    README's ``--const_reward=true --intrinsic_target_reward=0``), their seed and budget."""
    reward = settings.get("preprocessing", {})
    if not (reward.get("const_reward") and reward.get("intrinsic_target_reward", 0.01) == 0):
        raise ValueError("config: only their sparse-reward runs are mapped (const_reward true, "
                         "intrinsic_target_reward 0)")  # fmt: skip
    cfg = preset("bottleneck-sparse-paper")
    return replace(cfg, seed=int(settings.get("seed") or 0), total_steps=int(settings.get("train_for_env_steps", 0))
                   or cfg.total_steps, model=model)  # fmt: skip


def import_authors(checkpoint: str | Path, out: str | Path, config: str | Path | None = None) -> Path:
    """Writes an srmt checkpoint with the weights of their ``checkpoint``."""
    from .checkpoint import save_policy

    data, settings = read_authors_checkpoint(checkpoint, config)
    model = authors_model_config(settings)
    state = authors_state_dict(data["model"], model)
    cfg = authors_train_config(settings, model)
    payload = {"config": cfg.to_json(), "model": state, "update": int(data.get("train_step", 0)),
               "agent_steps": int(data.get("env_steps", 0))}  # fmt: skip
    return save_policy(payload, Path(out))
