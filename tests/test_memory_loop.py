"""The memory cores' C loop (srmt/models/memory_loop.py) against the eager loop it replaces."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from srmt.models import ModelConfig, make_core
from srmt.models import memory_loop as fused
from srmt.native import clib

T, B, N, D = 7, 5, 3, 16


def unroll(core, x, state, reset, active, use_fused: bool, monkeypatch):
    """Outputs, final state and every gradient of a random linear function of both."""
    with monkeypatch.context() as m:
        if not use_fused:
            m.setattr(fused, "usable", lambda *_: False)
        else:
            assert fused.usable(core, x), "the fused loop should run here"
        core.zero_grad()
        x, state = x.clone().requires_grad_(True), state.clone().requires_grad_(True)
        y, s = core.unroll(x, state, reset, active)
    g = torch.Generator().manual_seed(5)
    ((y * torch.randn(y.shape, generator=g)).sum() + (s * torch.randn(s.shape, generator=g)).sum()).backward()
    grads = {n: p.grad for n, p in core.named_parameters()}
    return {"y": y.detach(), "state": s.detach(), "dx": x.grad, "dstate": state.grad, **grads}


@pytest.mark.parametrize("name", ["srmt", "rmt"])
@pytest.mark.parametrize("memory_grad", ["through", "detach"])
@pytest.mark.parametrize("attn_mask", ["full", "causal"])
@pytest.mark.parametrize("reset_memory", [True, False])
def test_fused_loop_gives_the_eager_outputs_and_gradients(name, memory_grad, attn_mask, reset_memory, monkeypatch):
    torch.manual_seed(0)
    cfg = ModelConfig(core=name, memory_grad=memory_grad, attn_mask=attn_mask, reset_memory=reset_memory)
    core = make_core(cfg)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(T, B, N, D, generator=g)
    state = (core.initial_state(B, N) + 0.3 * torch.randn(B, N, core.state_dim, generator=g)).detach()
    state[..., -core.H :] = (torch.rand(B, N, core.H, generator=g) > 0.4).float()  # some history slots empty
    reset = torch.rand(T, B, N, generator=g) < 0.2
    active = torch.rand(T, B, N, generator=g) < 0.8
    active[:, 0] = False  # an environment with nobody active: its pool masks every agent
    eager = unroll(core, x, state, reset, active, False, monkeypatch)
    ours = unroll(core, x, state, reset, active, True, monkeypatch)
    assert eager.keys() == ours.keys()
    for key, want in eager.items():
        got = ours[key]
        if want is None:  # no gradient reaches it eagerly (e.g. RMT's memory head under detach): ours is 0
            assert got is None or got.abs().max() == 0, key
            continue
        scale = max(1.0, want.abs().max().item())
        assert (got - want).abs().max().item() <= 2e-5 * scale, key


def test_the_eager_loop_runs_where_the_fused_one_cannot(monkeypatch):
    core = make_core(ModelConfig(core="srmt"))
    x = torch.randn(1, 2, 2, D)
    assert fused.usable(core, x)
    assert not fused.usable(core, x.double())
    assert not fused.usable(make_core(ModelConfig(core="srmt", dropout=0.1)).train(), x)  # dropout needs the mask
    assert fused.usable(make_core(ModelConfig(core="srmt", dropout=0.1)).eval(), x)
    assert not fused.usable(make_core(replace(ModelConfig(core="srmt"), hidden=12, heads=4)), torch.randn(1, 2, 2, 12))
    # the lifelong width: the eager loop is faster there (memory_loop.MAX_WIDTH)
    assert not fused.usable(make_core(ModelConfig(core="srmt", hidden=64)), torch.randn(1, 2, 2, 64))
    monkeypatch.setattr(clib, "_built", {})
    monkeypatch.setenv("SRMT_FUSED", "0")
    assert not fused.usable(core, x)


@pytest.mark.parametrize("name", ["srmt", "rmt"])
@pytest.mark.parametrize("width, heads", [(8, 2), (16, 4), (24, 4)])  # the widths it runs (the Bottleneck's: 16)
def test_fused_loop_at_every_width_it_runs(name, width, heads, monkeypatch):
    torch.manual_seed(0)
    core = make_core(ModelConfig(core=name, hidden=width, heads=heads))
    g = torch.Generator().manual_seed(2)
    x = torch.randn(3, 2, 3, width, generator=g)
    state = (core.initial_state(2, 3) + 0.3 * torch.randn(2, 3, core.state_dim, generator=g)).detach()
    reset = torch.rand(3, 2, 3, generator=g) < 0.2
    active = torch.rand(3, 2, 3, generator=g) < 0.8
    eager = unroll(core, x, state, reset, active, False, monkeypatch)
    ours = unroll(core, x, state, reset, active, True, monkeypatch)
    for key, want in eager.items():
        if want is None:
            continue
        scale = max(1.0, want.abs().max().item())
        assert (ours[key] - want).abs().max().item() <= 5e-5 * scale, (key, width)


def test_the_stack_guard_refuses_widths_whose_arrays_would_not_fit(monkeypatch):
    monkeypatch.setattr(fused, "MAX_WIDTH", 1 << 20)  # were the C loop allowed at any width
    core = make_core(ModelConfig(core="srmt", hidden=4096, heads=8))
    assert not fused.usable(core, torch.randn(1, 1, 2, 4096))  # the eager loop runs instead
