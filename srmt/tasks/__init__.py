"""The tasks: what is played on the engine (``srmt.envs``, which knows no task). Each task owns its maps,
instances, protocol and training environments in one module; this package maps task names to them.

- ``bottleneck.py``: the Bottleneck (the paper's two-room task), ``bottleneck-train`` / ``-test`` / ``-quick``;
- ``crowd.py``: crowded bottlenecks, ``crowd-test`` (N in {2, 4, 6, 8, 12, 16} x L in {5, 10, 20, 50} x
  seeds 0..9) and ``crowd-train``;
- ``lifelong.py`` (maps in ``benchmark_maps.py``): the POGEMA lifelong benchmark, ``lifelong-mazes`` and
  ``lifelong-random`` (128 validation maps each);
- ``shapes.py``: unseen geometries for zero-shot tests, ``bottleneck-shapes`` (zig-zag, parallel corridors,
  passing bay, dead-end branch, unequal rooms; L in {5, 10, 20, 40} x seeds 0..9);
- ``corridor.py``: one agent, a 5-cell corridor (the smoke task).

Rewards stay in the engine (``envs/rewards.py``): they are functions of what the engine computes
(arrivals, moves along the shortest path), shared by the tasks.
"""

from __future__ import annotations

import importlib
from typing import Any

# The tasks with training environments (``--task``); the registry checks that its Task objects agree.
TRAIN_TASKS = ("bottleneck", "crowd", "corridor", "lifelong-mazes", "lifelong-random")
# The POGEMA benchmark's own names of its lifelong map sets.
SUITE_ALIASES = {"validation-mazes": "lifelong-mazes", "validation-random": "lifelong-random",
                 "wfi_warehouse": "lifelong-warehouse"}  # fmt: skip


def suite_name(name: str) -> str:
    """A map set's name here (``lifelong-mazes``) for it or its benchmark name (``validation-mazes``),
    so that records always carry one name per set."""
    return SUITE_ALIASES.get(name, name)


def __getattr__(name: str) -> Any:
    # Everything else loads on first use (PEP 562): the registry imports torch, and the CLI's help,
    # which needs only the names above, should not wait for it.
    registry = importlib.import_module(".registry", __name__)
    if name not in registry.__all__:  # a submodule (``from srmt.tasks import crowd``) is then imported as usual
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(registry, name)
