"""The spatial encoder's dense path (small windows) as one C call forward and one backward
(``conv_encoder.c``). ``SpatialEncoder.forward``'s PyTorch code is the reference and runs wherever
this cannot: other devices, float64, filters or output widths that are not multiples of 8, windows
large enough for the convolution kernels, or no C compiler (``clib``)."""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch

from ..native import clib

ENTRIES = ("encoder_forward_parts", "encoder_backward_parts")
MAX_BLOCKS = 16  # conv_encoder.c's stack scratch for a forward without gradients


class _Encoder(ctypes.Structure):
    _fields_ = [("M", ctypes.c_int), ("blocks", ctypes.c_int)] + [
        (name, ctypes.c_void_p)
        for name in ("obs", "stem_w", "stem_b", "block_w", "block_wt", "block_b", "proj_w", "proj_wc", "proj_b")
    ]


def _sizes(encoder) -> dict[str, int]:
    return {"channels": encoder.stem.in_channels, "window": encoder.window, "filters": encoder.stem.out_channels,
            "out": encoder.proj.out_features}  # fmt: skip


def _library(sizes: dict[str, int]) -> ctypes.CDLL | None:
    return clib.build(Path(__file__).with_name("conv_encoder.c"), ENTRIES, **sizes)


def library(encoder) -> ctypes.CDLL | None:
    return _library(_sizes(encoder))


def usable(encoder, x: torch.Tensor) -> bool:
    """Whether ``encoder`` can run in C on float observations like ``x``."""
    if clib.pytorch_only():
        return False
    if encoder.proj is None or encoder.relu_skip:  # conv_encoder.c has the projection and plain skips only
        return False
    sizes = _sizes(encoder)
    if not encoder.dense or x.device.type != "cpu" or x.dtype != torch.float32 or len(encoder.blocks) > MAX_BLOCKS:
        return False
    return sizes["filters"] % 8 == 0 and sizes["out"] % 8 == 0 and library(encoder) is not None


def _taps_in_out(conv: torch.nn.Conv2d) -> torch.Tensor:
    return conv.weight.flatten(2).permute(2, 1, 0)  # (O, C, 3, 3) -> (9 taps, C, O)


class _Encode(torch.autograd.Function):
    @staticmethod
    def forward(ctx, sizes, blocks, keep, obs, *weights):
        M = obs.shape[0]
        enc = _Encoder(M, blocks, obs.data_ptr(), *[w.data_ptr() for w in weights])
        # keep: the activations, for a backward (ctx.needs_input_grad is True under no_grad too)
        cells, filters = sizes["window"] ** 2, sizes["filters"]
        y = torch.empty(M, sizes["out"])
        saved = torch.empty(M, cells * filters * (1 + 2 * blocks)) if keep else None
        lib = _library(sizes)
        clib.run(lib.encoder_forward_parts, enc, clib.split(M), [clib.ptr(y), clib.ptr(saved)])
        if keep:
            ctx.sizes, ctx.blocks = sizes, blocks
            ctx.save_for_backward(obs, y, saved, *weights)
        return y

    @staticmethod
    def backward(ctx, dy):
        obs, y, saved, *weights = ctx.saved_tensors
        M = obs.shape[0]
        enc = _Encoder(M, ctx.blocks, obs.data_ptr(), *[w.data_ptr() for w in weights])
        stem_w, stem_b, block_w, _, block_b, proj_w, _, proj_b = weights
        trained = (stem_w, stem_b, block_w, block_b, proj_w, proj_b)  # the other two are copies' layouts
        parts = clib.split(M)
        flat, sizes, grads = clib.per_worker_grads(trained, len(parts))
        lib = _library(ctx.sizes)
        dy = dy.contiguous()  # a name for the copy: a temporary's memory would be freed before the call
        ins = [clib.ptr(t) for t in (y, dy, saved)]
        clib.run(lib.encoder_backward_parts, enc, parts, ins + grads)
        d_stem_w, d_stem_b, d_block_w, d_block_b, d_proj_w, d_proj_b = clib.summed(flat, sizes, trained)
        return None, None, None, None, d_stem_w, d_stem_b, d_block_w, None, d_block_b, d_proj_w, None, d_proj_b


def encode(encoder, x: torch.Tensor) -> torch.Tensor:
    """``encoder`` on float observations x (M, C, S, S) -> (M, out). The weights are rearranged into
    the C layouts with differentiable views, so their gradients flow back to the parameters."""
    M, C, S, _ = x.shape
    F, out = encoder.stem.out_channels, encoder.proj.out_features
    convs = [conv for block in encoder.blocks for conv in (block.conv1, block.conv2)]
    if convs:
        block_w = torch.stack([_taps_in_out(c) for c in convs]).reshape(len(encoder.blocks), 2, 9, F, F)
        block_wt = block_w.detach().flip(2).transpose(-1, -2)  # [8 - tap][out][in]: the input gradients
        block_b = torch.stack([c.bias for c in convs]).reshape(len(encoder.blocks), 2, F)
    else:
        block_w = block_wt = block_b = torch.zeros(1)
    proj = encoder.proj.weight  # (out, F * S*S), channel-major
    weights = [
        _taps_in_out(encoder.stem), encoder.stem.bias, block_w, block_wt, block_b,
        proj.view(out, F, S * S).permute(2, 1, 0), proj.detach(), encoder.proj.bias,
    ]  # fmt: skip
    obs = x.permute(0, 2, 3, 1).reshape(M, S * S, C)  # cell-major
    sizes = _sizes(encoder)
    weights = [w.contiguous() for w in weights]
    keep = torch.is_grad_enabled() and any(w.requires_grad for w in weights)
    return _Encode.apply(sizes, len(encoder.blocks), keep, obs.contiguous(), *weights)
