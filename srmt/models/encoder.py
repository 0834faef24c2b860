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
    """ReLU-Conv-ReLU-Conv plus the skip connection."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv2(torch.relu(self.conv1(torch.relu(x))))

    def dense(self, x: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
        return x + dense_conv(self.conv2, torch.relu(dense_conv(self.conv1, torch.relu(x), taps)), taps)


class SpatialEncoder(nn.Module):
    def __init__(self, in_channels: int, filters: int, blocks: int, window: int, out_dim: int):
        super().__init__()
        self.stem = nn.Conv2d(in_channels, filters, 3, padding=1)
        self.blocks = nn.Sequential(*[ResidualBlock(filters) for _ in range(blocks)])
        self.window = window
        self.proj = nn.Linear(filters * window * window, out_dim)
        self.dense = max(in_channels, filters) * window * window <= DENSE_CONV_MAX_FEATURES
        if self.dense:
            self.register_buffer("taps", conv_taps(window), persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., C, S, S) -> (..., out_dim)"""
        lead = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).float()
        if conv_encoder.usable(self, x):
            return conv_encoder.encode(self, x).reshape(*lead, self.proj.out_features)
        if self.dense:
            x = dense_conv(self.stem, x.flatten(1), self.taps)  # (M, filters*S*S)
            for block in self.blocks:
                x = block.dense(x, self.taps)
        else:
            x = self.blocks(self.stem(x)).flatten(1)  # (M, filters*S*S)
        return torch.relu(self.proj(torch.relu(x))).reshape(*lead, self.proj.out_features)
