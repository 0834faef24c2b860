"""A trained policy or a scripted baseline on a list of cases, to records: the one path from a
checkpoint to records that ``srmt eval``, the sweep and the quickstart share."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import torch

from ..config import TrainConfig
from ..training import algo_label, method_name
from .baselines import SCRIPTED_NAMES
from .results import case_records
from .runner import evaluate, evaluate_in_pogema
from .suites import Case


def policy_fields(cfg: TrainConfig, checkpoint: str, observation: str | None = None) -> dict:
    """What every record of a trained policy carries besides its metrics: how it was trained (reward,
    seed, core, algorithm), where its weights are, and what it observed."""
    return dict(reward=cfg.reward, train_seed=cfg.seed, checkpoint=checkpoint, core=method_name(cfg).lower(),
                observation=observation or cfg.model.observation, algo=algo_label(cfg))  # fmt: skip


def record_fields(
    *,
    suite: str,
    cfg: TrainConfig | None = None,
    checkpoint: str = "",
    scripted: str | None = None,
    algorithm: str | None = None,
    greedy: bool = False,
    backend: str = "srmt",
    observation: str | None = None,
    shield: str | None = None,
    **extra,
) -> tuple[str, dict]:
    """The ``algorithm`` name and the other fields of the records of a trained policy (``cfg``) or of the
    ``scripted`` baseline, as ``run_suite`` writes them. A shielded policy's records carry ``shield`` and,
    by default, the name ``<core>+CS-PIBT``."""
    if cfg is not None:
        name, meta = algorithm or method_name(cfg), policy_fields(cfg, checkpoint, observation)
        if shield:
            name, meta = algorithm or f"{name}+CS-PIBT", {**meta, "shield": shield}
    else:
        name, meta = algorithm or SCRIPTED_NAMES.get(scripted, scripted), {}
    return name, dict(suite=suite, greedy=greedy, backend=backend, **meta, **extra)


def run_suite(
    cases: Sequence[Case],
    *,
    suite: str,
    policy: torch.nn.Module | None = None,
    cfg: TrainConfig | None = None,
    checkpoint: str = "",
    scripted: str | None = None,
    algorithm: str | None = None,
    greedy: bool = False,
    backend: str = "srmt",
    torch_seed: int = 0,
    device: str | torch.device = "cpu",
    observation: str | None = None,
    shield: str | None = None,
    progress=None,
    finished: Callable[[int, dict[str, float]], None] | None = None,
    map_cases: Callable | None = None,
    **extra,
) -> tuple[list[dict], list[dict]]:
    """One episode per case with ``policy`` (trained with ``cfg``, its weights at ``checkpoint``; ``shield``:
    through CS-PIBT, ``runner.shielded_act_fn``) or the ``scripted`` baseline; returns (records, metrics per
    case). ``map_cases(fn, cases)`` runs ``fn`` on
    the cases (default: all here; ``srmt eval`` shards them over torchrun's processes); ``extra`` fields
    join every record (a sweep's regime, say)."""
    if (policy is None) == (scripted is None):
        raise ValueError("run_suite: give a policy or a scripted baseline, not both or neither")
    if policy is None:
        run = functools.partial(evaluate, scripted=scripted, torch_seed=torch_seed, device=device, progress=progress,
                                finished=finished)  # fmt: skip
    else:
        if cfg is None:
            raise ValueError("run_suite: a policy needs the config it was trained with")
        observation = observation or cfg.model.observation
        if shield and backend == "pogema":
            raise ValueError("shield: runs on the srmt backend only")
        if backend == "pogema":
            run = functools.partial(evaluate_in_pogema, policy=policy, greedy=greedy, torch_seed=torch_seed,
                                    observation=observation, progress=progress, finished=finished)  # fmt: skip
        else:
            run = functools.partial(evaluate, policy=policy, greedy=greedy, torch_seed=torch_seed, device=device,
                                    observation=observation, shield=shield, progress=progress,
                                    finished=finished)  # fmt: skip
    results = map_cases(run, cases) if map_cases is not None else run(cases)
    name, fields = record_fields(suite=suite, cfg=cfg if policy is not None else None, checkpoint=checkpoint,
                                 scripted=scripted, algorithm=algorithm, greedy=greedy, backend=backend, shield=shield,
                                 observation=observation, **extra)  # fmt: skip
    return case_records(cases, results, algorithm=name, **fields), results
