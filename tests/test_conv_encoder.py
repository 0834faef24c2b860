"""The spatial encoder's C kernel (srmt/models/conv_encoder.py) against its PyTorch code."""

from __future__ import annotations

import pytest
import torch

from srmt.models import conv_encoder
from srmt.models.encoder import SpatialEncoder


def encode(encoder, x, use_c: bool, monkeypatch):
    with monkeypatch.context() as m:
        if use_c:
            assert conv_encoder.usable(encoder, x), "the C kernel should run here"
        else:
            m.setattr(conv_encoder, "usable", lambda *_: False)
        encoder.zero_grad()
        y = encoder(x)
    g = torch.Generator().manual_seed(1)
    # through a concatenation, as QPLEX's agent uses it: the output's gradient arrives as a strided view
    both = torch.cat([y, torch.ones(len(y), 5)], -1)
    (both * torch.randn(both.shape, generator=g)).sum().backward()
    return {"y": y.detach(), **{name: p.grad for name, p in encoder.named_parameters()}}


@pytest.mark.parametrize("blocks", [0, 1, 2])
@pytest.mark.parametrize("channels,window,filters,out", [(3, 5, 8, 16), (2, 3, 16, 8)])
def test_c_encoder_gives_the_pytorch_outputs_and_gradients(blocks, channels, window, filters, out, monkeypatch):
    torch.manual_seed(0)
    encoder = SpatialEncoder(channels, filters, blocks, window, out)
    x = (torch.rand(37, channels, window, window, generator=torch.Generator().manual_seed(2)) > 0.6).float()
    want = encode(encoder, x, False, monkeypatch)
    got = encode(encoder, x, True, monkeypatch)
    assert want.keys() == got.keys()
    for key, w in want.items():
        scale = max(1.0, w.abs().max().item())
        assert (got[key] - w).abs().max().item() <= 1e-5 * scale, key


def test_without_gradients_the_c_encoder_gives_the_same_outputs(monkeypatch):
    encoder = SpatialEncoder(3, 8, 1, 5, 16)
    x = (torch.rand(64, 3, 5, 5) > 0.5).float()
    with torch.no_grad():
        fast = encoder(x)
        monkeypatch.setattr(conv_encoder, "usable", lambda *_: False)
        torch.testing.assert_close(fast, encoder(x), atol=1e-6, rtol=0)


def test_the_pytorch_encoder_runs_where_the_c_one_cannot():
    x = torch.zeros(4, 3, 5, 5)
    assert conv_encoder.usable(SpatialEncoder(3, 8, 1, 5, 16), x)
    assert not conv_encoder.usable(SpatialEncoder(3, 8, 1, 5, 16), x.double())
    assert not conv_encoder.usable(SpatialEncoder(3, 12, 1, 5, 16), x)  # filters not a multiple of 8
    assert not conv_encoder.usable(SpatialEncoder(3, 64, 1, 11, 16), torch.zeros(4, 3, 11, 11))  # the conv kernels
