"""``srmt export``: a checkpoint's policy as one ONNX step, for any core, checked against PyTorch.

The graph is ``ActorCritic.forward`` for one step of B environments x N agents (both dynamic):

    inputs   obs (B, N, C, S, S) float32, state (B, N, D) float32, reset (B, N) bool, active (B, N) bool
    outputs  logits (B, N, 5), value (B, N), new_state (B, N, D)

``state`` starts as the ``initial_state`` the export writes into the model's metadata (``initial_state``,
one agent's D floats as a JSON list) and is fed back each step; ``reset`` is True on an episode's first
step, ``active`` False for agents that no longer act. A memory-less core (Empty) has D = 1, a constant
ignored by the network, because ONNX Runtime does not take zero-sized inputs everywhere.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

INPUTS = ("obs", "state", "reset", "active")
OUTPUTS = ("logits", "value", "new_state")


class OneStep(torch.nn.Module):
    """The policy's forward as the exported graph sees it (a 1-wide dummy state for stateless cores)."""

    def __init__(self, policy):
        super().__init__()
        self.policy = policy
        self.width = policy.initial_state(1, 1).shape[-1]

    def forward(self, obs, state, reset, active):
        inner = state[..., : self.width]
        logits, value, new_state = self.policy(obs, inner, reset, active)
        if self.width == 0:  # the dummy, written from reset and active so that the graph keeps both inputs
            new_state = state * (active & ~reset)[..., None].float()
        return logits, value, new_state


def initial_state(policy) -> np.ndarray:
    """One agent's initial state as the exported graph takes it: (D,) float32, D >= 1."""
    with torch.no_grad():
        state = policy.initial_state(1, 1)[0, 0].detach().float()
    return state.numpy() if state.numel() else np.zeros(1, dtype=np.float32)


def export_policy(policy, cfg, path: str | Path, opset: int = 17) -> Path:
    """Writes ``policy`` (an ``ActorCritic`` built from ``cfg``, a TrainConfig) as ONNX to ``path``."""
    try:
        import onnx
    except ImportError:
        raise ValueError("onnx: exporting needs the onnx package (pip install 'srmt[onnx]')") from None
    import warnings

    policy = policy.eval()
    step = OneStep(policy)
    m = cfg.model
    B, N = 1, 2
    init = torch.from_numpy(initial_state(policy))
    args = (torch.zeros(B, N, *m.obs_shape), init.expand(B, N, -1).contiguous(),
            torch.ones(B, N, dtype=torch.bool), torch.ones(B, N, dtype=torch.bool))  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with warnings.catch_warnings():  # the legacy exporter's deprecation and tracer notes; the check below decides
        warnings.simplefilter("ignore")
        with torch.no_grad():
            axes = {k: {0: "B", 1: "N"} for k in INPUTS + OUTPUTS}
            torch.onnx.export(step, args, str(tmp), dynamo=False, opset_version=opset, input_names=list(INPUTS),
                              output_names=list(OUTPUTS), dynamic_axes=axes)  # fmt: skip
    model = onnx.load(str(tmp))
    meta = {"srmt_config": cfg.to_json(), "initial_state": json.dumps(initial_state(policy).tolist()),
            "observation": m.observation, "obs_radius": str(m.obs_radius)}  # fmt: skip
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(tmp))
    tmp.replace(path)
    return path


@torch.no_grad()
def check_export(policy, path: str | Path, cases, steps: int | None = None) -> tuple[float, float]:
    """Plays ``cases`` (srmt test cases, one batch) greedily with ``policy`` on our engine and feeds the ONNX
    graph PyTorch's inputs at every step (observation, recurrent state, masks); returns the largest
    absolute difference of any output over the episodes, and the largest relative to the output's size,
    ``|a - b| / (1 + |a|)``. (Each side carrying its own state instead, the float rounding of the two
    runtimes compounds through the memory: a freshly initialised SRMT drifted to 4e-5 in 60 steps.)"""
    import onnxruntime as ort

    from ..models.config import policy_observation
    from ..tasks import eval_env

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    env = eval_env(cases, observation=policy_observation(policy))
    obs, info = env.reset()
    width = OneStep(policy).width
    state = policy.initial_state(env.B, env.N)
    dummy = np.zeros((env.B, env.N, 1), dtype=np.float32)
    reset = torch.ones(env.B, env.N, dtype=torch.bool)
    worst, relative = 0.0, 0.0
    for _ in range(steps or int(env.max_steps.max())):
        active = env.active.clone()
        fed = state.numpy() if width else dummy
        logits, value, state = policy(obs, state, reset, active)
        out = sess.run(None, {"obs": obs.numpy(), "state": fed, "reset": reset.numpy(), "active": active.numpy()})
        ours = (logits, value) + ((state,) if width else ())
        for a, b in zip(ours, out):
            gap = np.abs(a.numpy() - b)
            worst = max(worst, float(gap.max()))
            relative = max(relative, float((gap / (1 + np.abs(a.numpy()))).max()))
        obs, _, _, _, info = env.step(logits.argmax(-1))
        reset = torch.zeros_like(reset)
        if bool(info["done"].all()):
            break
    return worst, relative
