"""The aggregate of labelled rounds: every (step, environment, agent) of the last ``capacity`` rounds
with its observation, the expert's action, and the flags the core needs (reset, active).

Observations take the values -1, 0 and 1 (srmt's obstacle channel marks the outside with -1), stored
as two bit planes (x > 0, x < 0) eight features to a byte: a lifelong round of 16 environments x 64
agents x 128 steps at radius 5 holds 12 MB instead of 190 MB as float32, so 16 rounds fit in memory and
in a checkpoint (which keeps the aggregate, so that a resumed run continues exactly)."""

from __future__ import annotations

import torch

_BITS = 2 ** torch.arange(8, dtype=torch.uint8)  # bit k of a byte holds feature 8j + k


def _bits(x: torch.Tensor) -> torch.Tensor:
    """(..., F) bool -> (..., ceil(F / 8)) uint8."""
    F = x.shape[-1]
    padded = torch.nn.functional.pad(x.to(torch.uint8), (0, -F % 8)).reshape(*x.shape[:-1], -1, 8)
    return (padded * _BITS.to(x.device)).sum(-1, dtype=torch.uint8)


def _unbits(packed: torch.Tensor, F: int) -> torch.Tensor:
    return ((packed[..., None] & _BITS.to(packed.device)) != 0).flatten(-2)[..., :F]


def pack_ternary(x: torch.Tensor) -> torch.Tensor:
    """(..., F) floats in {-1, 0, 1} -> (..., 2 * ceil(F / 8)) uint8: the bits of x > 0, then of x < 0."""
    if not bool(((x == 0) | (x == 1) | (x == -1)).all()):
        raise ValueError("imitation: the observation has values other than -1, 0 and 1; it cannot be stored as bits")
    return torch.cat([_bits(x > 0), _bits(x < 0)], -1)


def unpack_ternary(packed: torch.Tensor, F: int) -> torch.Tensor:
    """The inverse of ``pack_ternary``: (..., 2 * ceil(F / 8)) uint8 -> (..., F) float32."""
    half = packed.shape[-1] // 2
    return _unbits(packed[..., :half], F).float() - _unbits(packed[..., half:], F).float()


class LabelledRounds:
    """A ring of rounds, each (T, B, N) labelled steps of every environment; batches are whole
    environments of one round (all agents, all T steps), so the core can be unrolled through them."""

    FIELDS = ("obs", "label", "reset", "active")

    def __init__(self, capacity: int, obs_shape: tuple[int, ...]):
        self.capacity, self.obs_shape = capacity, tuple(obs_shape)
        self.features = 1
        for s in obs_shape:
            self.features *= s
        self.data: dict[str, torch.Tensor] = {}
        self.size = 0  # rounds held
        self.next = 0  # where the next round goes

    def add(self, obs: torch.Tensor, label: torch.Tensor, reset: torch.Tensor, active: torch.Tensor) -> None:
        """obs (T, B, N, *obs_shape); label (T, B, N) long; reset, active (T, B, N) bool."""
        T, B, N = label.shape
        row = {"obs": pack_ternary(obs.reshape(T, B, N, self.features)), "label": label.to(torch.int8),
               "reset": reset, "active": active}  # fmt: skip
        if not self.data:
            self.data = {k: v.new_zeros(self.capacity, *v.shape) for k, v in row.items()}
        elif row["label"].shape != self.data["label"].shape[1:]:
            raise ValueError(f"imitation: a round of shape {tuple(label.shape)} does not fit the buffer's "
                             f"{tuple(self.data['label'].shape[1:])}")  # fmt: skip
        for k, v in row.items():
            self.data[k][self.next] = v
        self.next = (self.next + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, envs: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """``envs`` (round, environment) pairs drawn uniformly from the rounds held: obs (T, envs, N,
        *obs_shape) float, label (T, envs, N) long, reset and active (T, envs, N) bool."""
        B = self.data["label"].shape[2]
        picks = torch.randint(0, self.size * B, (envs,), generator=generator)
        rounds, ids = picks // B, picks % B
        out = {k: self.data[k][rounds, :, ids].transpose(0, 1) for k in self.FIELDS}  # (T, envs, N, ...)
        out["obs"] = unpack_ternary(out["obs"], self.features).reshape(*out["label"].shape, *self.obs_shape)
        out["label"] = out["label"].long()
        return out

    def state_dict(self) -> dict:
        held = {k: v[: self.size].clone() for k, v in self.data.items()}
        return {"rounds": held, "size": self.size, "next": self.next}

    def load_state_dict(self, state: dict) -> None:
        self.size, self.next = int(state["size"]), int(state["next"])
        if self.size > self.capacity:
            raise ValueError(f"imitation: the checkpoint holds {self.size} rounds, more than buffer_rounds "
                             f"{self.capacity}")  # fmt: skip
        held = state["rounds"]
        if held:
            self.data = {k: torch.zeros(self.capacity, *v.shape[1:], dtype=v.dtype) for k, v in held.items()}
            for k, v in held.items():
                self.data[k][: self.size] = v
