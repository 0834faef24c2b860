"""The encoder, the five cores and the actor-critic policy."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from srmt.models import CORES, ActorCritic, ModelConfig, make_core

ALL_CORES = tuple(CORES)
B, N, T, D = 3, 4, 6, 16


def core_of(name: str, **kw):
    torch.manual_seed(0)
    return make_core(ModelConfig(core=name, **kw)).eval()


def random_inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(T, B, N, D, generator=g)
    reset = torch.rand(T, B, N, generator=g) < 0.2
    reset[0] = True
    active = torch.rand(T, B, N, generator=g) < 0.85
    return x, reset, active


@pytest.mark.parametrize("name", ALL_CORES)
def test_stepping_equals_unroll(name):
    core = core_of(name)
    x, reset, active = random_inputs()
    state = core.initial_state(B, N)
    ys, s = [], state
    for t in range(T):
        y, s = core(x[t], s, reset[t], active[t])
        ys.append(y)
    y_unroll, s_unroll = core.unroll(x, state, reset, active)
    torch.testing.assert_close(torch.stack(ys), y_unroll, atol=1e-5, rtol=0)
    torch.testing.assert_close(s, s_unroll, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ALL_CORES)
def test_policy_evaluate_equals_stepwise_act(name):
    torch.manual_seed(0)
    policy = ActorCritic(ModelConfig(core=name)).eval()
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(T, B, N, 3, 5, 5, generator=g)
    _, reset, active = random_inputs(2)
    state0 = policy.initial_state(B, N)
    s, logps, values, actions = state0, [], [], []
    for t in range(T):
        out = policy.act(obs[t], s, reset[t], active[t], generator=g)
        s = out.state
        logps.append(out.log_prob), values.append(out.value), actions.append(out.action)
    logp, entropy, value = policy.evaluate(obs, torch.stack(actions), state0, reset, active)
    torch.testing.assert_close(logp, torch.stack(logps), atol=1e-5, rtol=0)
    torch.testing.assert_close(value, torch.stack(values), atol=1e-5, rtol=0)
    assert bool((entropy > 0).all())


@pytest.mark.parametrize("name", ["srmt", "rmt", "attention", "gru"])
def test_reset_gives_the_fresh_state_output(name):
    core = core_of(name)
    x, _, _ = random_inputs()
    on = torch.ones(B, N, dtype=torch.bool)
    s = core.initial_state(B, N)
    for t in range(3):  # build up some state
        _, s = core(x[t], s, on if t == 0 else ~on, on)
    y_reset, _ = core(x[3], s, on, on)
    y_fresh, _ = core(x[3], core.initial_state(B, N), ~on, on)
    torch.testing.assert_close(y_reset, y_fresh, atol=1e-6, rtol=0)
    y_carry, _ = core(x[3], s, ~on, on)
    assert not torch.allclose(y_carry, y_fresh, atol=1e-4)


def run_steps(core, x, perm=None):
    on = torch.ones(B, N, dtype=torch.bool)
    s = core.initial_state(B, N)
    ys = []
    for t in range(4):
        xt = x[t] if perm is None else x[t][:, perm]
        y, s = core(xt, s, on if t == 0 else ~on, on)
        ys.append(y)
    return torch.stack(ys), s


def test_srmt_is_equivariant_to_permuting_agents():
    core = core_of("srmt")
    x, _, _ = random_inputs()
    perm = torch.tensor([2, 0, 3, 1])
    y, s = run_steps(core, x)
    y_p, s_p = run_steps(core, x, perm)
    torch.testing.assert_close(y_p, y[:, :, perm], atol=1e-5, rtol=0)
    torch.testing.assert_close(s_p, s[:, perm], atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ALL_CORES)
def test_inactive_agents_do_not_change_active_outputs(name):
    core = core_of(name)
    x, _, _ = random_inputs()
    g = torch.Generator().manual_seed(5)
    state = core.initial_state(B, N) + 0.1 * torch.randn(B, N, core.state_dim, generator=g)
    active = torch.tensor([[True, False, True, True]] * B)
    no_reset = torch.zeros(B, N, dtype=torch.bool)
    y, s = core(x[0], state, no_reset, active)
    x2, state2 = x[0].clone(), state.clone()
    x2[:, 1] += 3.0
    state2[:, 1] += 3.0
    y2, s2 = core(x2, state2, no_reset, active)
    torch.testing.assert_close(y2[active], y[active], atol=1e-6, rtol=0)
    torch.testing.assert_close(s2[:, 1], state2[:, 1])  # an inactive agent's state stays as it was


@pytest.mark.parametrize("name,depends", [("srmt", True), ("rmt", False)])
def test_action_depends_on_another_agents_memory_only_with_sharing(name, depends):
    core = core_of(name)
    x, _, _ = random_inputs()
    on = torch.ones(B, N, dtype=torch.bool)
    no_reset = ~on
    state = core.initial_state(B, N)
    _, state = core(x[0], state, on, on)
    y, _ = core(x[1], state, no_reset, on)
    other = state.clone()
    other[:, 1, :D] += torch.randn(B, D)  # agent 1's memory vector
    y2, _ = core(x[1], other, no_reset, on)
    changed = not torch.allclose(y2[:, 0], y[:, 0], atol=1e-6)
    assert changed == depends


@pytest.mark.parametrize("mask,depends", [("full", True), ("causal", False)])
def test_next_memory_sees_current_observation_only_with_full_mask(mask, depends):
    core = core_of("srmt", attn_mask=mask)
    x, _, _ = random_inputs()
    on = torch.ones(B, N, dtype=torch.bool)
    _, state = core(x[0], core.initial_state(B, N), on, on)
    _, s1 = core(x[1], state, ~on, on)
    _, s2 = core(x[1] + torch.randn(B, N, D), state, ~on, on)  # (a constant shift would vanish in LayerNorm)
    changed = not torch.allclose(s1[..., :D], s2[..., :D], atol=1e-6)
    assert changed == depends


@pytest.mark.parametrize("grad,flows", [("through", True), ("detach", False)])
def test_gradient_reaches_memory_head_and_first_inputs_through_the_unroll(grad, flows):
    core = core_of("srmt", memory_grad=grad).train()
    x, _, _ = random_inputs()
    x = x[:, :, :, :].clone().requires_grad_(True)
    on = torch.ones(T, B, N, dtype=torch.bool)
    reset = torch.zeros(T, B, N, dtype=torch.bool)
    reset[0] = True
    y, _ = core.unroll(x, core.initial_state(B, N), reset, on)
    y[-1].sum().backward()  # only the last step's output
    head = core.memory_head.weight.grad
    assert (head is not None and float(head.abs().sum()) > 0) == flows
    assert (float(x.grad[0].abs().sum()) > 0) == flows


def test_history_windows_of_an_unroll_are_the_queue_step_by_step():
    """The unroll's history windows (index arithmetic over all steps at once) hold, and pass gradients
    to, what the one-step queue gives step after step, through resets, inactive agents and a partly
    filled initial history."""
    core = core_of("srmt")
    H = core.H
    x, reset, active = random_inputs(3)
    reset[0] = False  # the initial history must matter
    g = torch.Generator().manual_seed(4)
    history0 = torch.randn(B, N, H, D, generator=g)
    filled0 = torch.rand(B, N, H, generator=g) > 0.3

    def leaves():
        return x.clone().requires_grad_(True), history0.clone().requires_grad_(True)

    xa, ha = leaves()
    windows, filled = core._histories(xa, ha, filled0, reset, active)  # (T+1, B, N, H, D), (T+1, B, N, H)
    xb, hb = leaves()
    steps, flags, h, f = [], [], hb, filled0
    for t in range(T):
        pair, pair_filled = core._histories(xb[t : t + 1], h, f, reset[t : t + 1], active[t : t + 1])
        steps.append(pair[0]), flags.append(pair_filled[0])
        h, f = pair[1], pair_filled[1]
    steps, flags = torch.stack(steps + [h]), torch.stack(flags + [f])
    torch.testing.assert_close(windows, steps, rtol=0, atol=0)
    assert torch.equal(filled, flags)
    cotangent = torch.randn(windows.shape, generator=g)
    (windows * cotangent).sum().backward()
    (steps * cotangent).sum().backward()
    torch.testing.assert_close(xa.grad, xb.grad)
    torch.testing.assert_close(ha.grad, hb.grad)


@pytest.mark.parametrize("name", ALL_CORES)
@pytest.mark.parametrize(
    "device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA"))]
)
def test_forward_backward(name, device):
    torch.manual_seed(0)
    policy = ActorCritic(ModelConfig(core=name)).to(device)
    obs = torch.randn(T, B, N, 3, 5, 5, device=device)
    actions = torch.randint(0, 5, (T, B, N), device=device)
    reset = torch.zeros(T, B, N, dtype=torch.bool, device=device)
    active = torch.ones(T, B, N, dtype=torch.bool, device=device)
    logp, ent, value = policy.evaluate(obs, actions, policy.initial_state(B, N, device), reset, active)
    (logp.mean() + ent.mean() + value.pow(2).mean()).backward()
    grads = [p.grad for p in policy.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads if g is not None)
    assert policy.actor.weight.grad.abs().sum() > 0


def test_unknown_core_and_options():
    with pytest.raises(ValueError, match="core: unknown name 'lstm'; valid: srmt, rmt, attention, gru, empty"):
        make_core(ModelConfig(core="lstm"))
    with pytest.raises(ValueError, match="attn_mask"):
        make_core(ModelConfig(attn_mask="sliding"))
    with pytest.raises(ValueError, match="memory_grad"):
        make_core(ModelConfig(memory_grad="sometimes"))
    with pytest.raises(ValueError, match="heads"):
        make_core(replace(ModelConfig(), heads=5))


@pytest.mark.parametrize("name", ALL_CORES)
def test_evaluate_on_no_environments(name):
    # A process of a distributed run may hold none of a minibatch's environments.
    policy = ActorCritic(ModelConfig(core=name))
    none = torch.zeros(T, 0, N, dtype=torch.bool)
    logp, ent, value = policy.evaluate(torch.zeros(T, 0, N, 3, 5, 5), torch.zeros(T, 0, N, dtype=torch.long),
                                       policy.initial_state(0, N), none, ~none)  # fmt: skip
    (logp.sum() + ent.sum() + value.sum()).backward()
    assert logp.shape == ent.shape == value.shape == (T, 0, N)


@pytest.mark.parametrize("queries, keys", [(2, 16), (128, 64), (1, 40)])
def test_attention_over_many_keys_equals_the_elementwise_form(queries, keys, monkeypatch):
    """``attend`` splits the heads off from ``blocks.LONG_KEYS`` keys on (a pool of many agents); both
    forms give the same outputs and gradients, masks included."""
    from srmt.models import blocks

    g = torch.Generator().manual_seed(3)
    sums, spread = blocks.head_matrices(32, 4)
    q = torch.randn(3, queries, 32, generator=g)
    kv = torch.randn(3, keys, 64, generator=g)
    blocked = torch.rand(3, 1, keys, 1, generator=g) < 0.3
    blocked[:, :, 0] = False  # every row keeps a key
    results = []
    for long_keys in (keys, keys + 1):  # per head, then elementwise
        monkeypatch.setattr(blocks, "LONG_KEYS", long_keys)
        qi, kvi = q.clone().requires_grad_(True), kv.clone().requires_grad_(True)
        y = blocks.attend(qi, kvi, blocked, sums, spread, 0.0)
        (y * torch.randn(y.shape, generator=torch.Generator().manual_seed(4))).sum().backward()
        results.append((y.detach(), qi.grad, kvi.grad))
    for a, b in zip(*results):
        assert (a - b).abs().max() < 1e-5
