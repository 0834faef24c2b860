"""The spatial encoder: Conv3x3 -> residual blocks -> ReLU -> flatten -> Linear -> ReLU."""

from __future__ import annotations

import torch
from torch import nn

from . import conv_encoder

# Windows up to this many input features per layer (channels x cells) run their convolutions as one
# dense matrix product: on the Bottleneck's 8 x 5 x 5 windows that is 1.5x faster forward and
# backward than the mkldnn kernels (measured, 2 threads), and on large windows far slower.
DENSE_CONV_MAX_FEATURES = 512


def conv_taps(size: int) -> torch.Tensor:
    """(S*S out cells, S*S in cells, 9) 0/1: in cell q is kernel tap k of out cell p (3x3, zero padding)."""
    taps = torch.zeros(size * size, size * size, 9)
    for r in range(size):
        for c in range(size):
            for k in range(9):
                rr, cc = r + k // 3 - 1, c + k % 3 - 1
                if 0 <= rr < size and 0 <= cc < size:
                    taps[r * size + c, rr * size + cc, k] = 1.0
    return taps


def dense_conv(conv: nn.Conv2d, x: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """``conv`` (3x3, padding 1) on flattened windows x (M, C*S*S) -> (M, O*S*S), channel-major like
    ``Tensor.flatten``: the same map as the convolution, written as one matrix."""
    cells = taps.shape[0]
    w = conv.weight.flatten(2)  # (O, C, 9)
    matrix = torch.einsum("ock,pqk->cqop", w, taps).reshape(w.shape[1] * cells, w.shape[0] * cells)
    return torch.addmm(conv.bias.repeat_interleave(cells), x, matrix)


class ResidualBlock(nn.Module):
    """ReLU-Conv-ReLU-Conv plus the skip connection: of x, or with ``relu_skip`` of ReLU(x) (Sample
    Factory's block, whose in-place first ReLU also rewrites the skip: FollowerLite's weights)."""

    def __init__(self, channels: int, relu_skip: bool = False):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.relu_skip = relu_skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = torch.relu(x)
        return (a if self.relu_skip else x) + self.conv2(torch.relu(self.conv1(a)))

    def dense(self, x: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
        a = torch.relu(x)
        return (a if self.relu_skip else x) + dense_conv(self.conv2, torch.relu(dense_conv(self.conv1, a, taps)), taps)


class SpatialEncoder(nn.Module):
    """``projection`` False: the flattened ReLU'd features are the output (``out_dim`` must then be
    filters x window cells), as FollowerLite's heads read them."""

    def __init__(self, in_channels: int, filters: int, blocks: int, window: int, out_dim: int,
                 projection: bool = True, relu_skip: bool = False):  # fmt: skip
        super().__init__()
        self.stem = nn.Conv2d(in_channels, filters, 3, padding=1)
        self.blocks = nn.Sequential(*[ResidualBlock(filters, relu_skip) for _ in range(blocks)])
        self.window = window
        self.relu_skip = relu_skip
        features = filters * window * window
        if not projection and out_dim != features:
            raise ValueError(f"hidden: without a projection the encoder gives {features} features, got {out_dim}")
        self.proj = nn.Linear(features, out_dim) if projection else None
        self.out_dim = out_dim
        self.dense = max(in_channels, filters) * window * window <= DENSE_CONV_MAX_FEATURES
        if self.dense:
            self.register_buffer("taps", conv_taps(window), persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., C, S, S) -> (..., out_dim)"""
        lead = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).float()
        if conv_encoder.usable(self, x):
            return conv_encoder.encode(self, x).reshape(*lead, self.out_dim)
        if self.dense:
            x = dense_conv(self.stem, x.flatten(1), self.taps)  # (M, filters*S*S)
            for block in self.blocks:
                x = block.dense(x, self.taps)
        else:
            # channels-last: oneDNN's CPU convolutions on these small windows run 1.2-1.6x faster forward and
            # 1.25-1.5x forward and backward (16 filters, 11 x 11, 2,048 windows, one thread; measured)
            x = x.contiguous(memory_format=torch.channels_last)
            x = self.blocks(self.stem(x)).flatten(1)  # (M, filters*S*S)
        x = torch.relu(x)
        if self.proj is not None:
            x = torch.relu(self.proj(x))
        return x.reshape(*lead, self.out_dim)
