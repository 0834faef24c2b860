"""Policy models: spatial encoder -> core (srmt, rmt, attention, gru, empty) -> actor-critic heads.

The names load on first use (PEP 562), so that importing ``srmt.models.config`` (the CLI's help does)
does not import torch."""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {"MODEL_SIZES": "config", "ModelConfig": "config", "CORES": "cores", "make_core": "cores",
          "ActorCritic": "policy"}  # fmt: skip
__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name not in _HOMES:  # a submodule (``from srmt.models import cores``) is then imported as usual
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
