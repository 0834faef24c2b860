"""The spatial encoder: Conv3x3 -> residual blocks -> ReLU -> flatten -> Linear -> ReLU."""

from __future__ import annotations

import torch
from torch import nn


class ResidualBlock(nn.Module):
    """ReLU-Conv-ReLU-Conv plus the skip connection."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv2(torch.relu(self.conv1(torch.relu(x))))


class SpatialEncoder(nn.Module):
    def __init__(self, in_channels: int, filters: int, blocks: int, window: int, out_dim: int):
        super().__init__()
        self.stem = nn.Conv2d(in_channels, filters, 3, padding=1)
        self.blocks = nn.Sequential(*[ResidualBlock(filters) for _ in range(blocks)])
        self.proj = nn.Linear(filters * window * window, out_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., C, S, S) -> (..., out_dim)"""
        lead = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).float()
        x = torch.relu(self.blocks(self.stem(x)))  # (M, filters, S, S)
        return torch.relu(self.proj(x.flatten(1))).reshape(*lead, -1)
