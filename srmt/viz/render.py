"""``srmt render``: one episode of a checkpoint or a scripted baseline, on a Bottleneck instance or
any POGEMA ASCII map, as an animated SVG or a GIF."""

from __future__ import annotations

from pathlib import Path

import torch

from ..envs.grid import GridEnv
from ..envs.layout import make_layout
from ..eval.runner import engine_observation, episode_seed, policy_act_fn, scripted_act_fn, shielded_act_fn
from ..eval.suites import Case
from ..tasks import ENGINE_SETTINGS, MAP_SETS, case_layout, engine_settings, get_task
from .record import Episode, record_episode


def render_episode(
    *,
    policy=None,
    scripted: str | None = None,
    length: int = 30,
    seed: int = 0,
    map_text: str | None = None,
    max_steps: int | None = None,
    greedy: bool = False,
    torch_seed: int = 0,
    progress=None,
    agents: int = 2,
    suite: str | None = None,
    shield: str | None = None,
) -> Episode:
    """``agents`` > 2: the crowded bottleneck of that many agents (``tasks/crowd.py``) instead; ``suite``
    a lifelong map set: its map ``seed`` (the warehouse: its environment seed) with ``agents`` agents. The
    engine shows what the policy was trained to see; ``shield``: the policy through CS-PIBT."""
    task = MAP_SETS[suite].task if suite else ("crowd" if agents > 2 else "bottleneck")
    if map_text is not None:
        case = Case(length, seed, max_steps or 256, agents, task)
        layout = make_layout(map_text, max_episode_steps=case.max_steps)
    else:
        length = 0 if get_task(task).lifelong else length  # a lifelong map set's maps have no corridor
        case = Case(length, seed, max_steps or get_task(task).episode_steps(length, agents), agents, task)
        layout = case_layout(case)
    settings = ENGINE_SETTINGS if map_text is not None else engine_settings(task)
    env = GridEnv([layout], auto_reset=False, observation=engine_observation(policy, scripted), **settings)
    seeds = torch.tensor([episode_seed(case, torch_seed)])
    if policy is not None:
        act = shielded_act_fn(policy, env, greedy, seeds) if shield else policy_act_fn(policy, greedy, seeds)
        state = policy.initial_state(1, env.N)
        memory_dim = policy.cfg.hidden if getattr(getattr(policy, "core", None), "memory", False) else 0
    else:
        act = scripted_act_fn(env, scripted or "path_following", seeds)
        state, memory_dim = torch.zeros(1, env.N, 0), 0
    if progress is not None:
        progress.reset(total=layout.max_episode_steps)
    return record_episode(env, act, state, memory_dim, progress)


def write_episode(ep: Episode, out: str | Path, title: str = "") -> Path:
    from .gif import write_gif
    from .svg import write_svg

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".gif":
        return write_gif(ep, out)
    if out.suffix == ".svg":
        return write_svg(ep, out, title=title)
    raise ValueError(f"out: {out} must end in .svg or .gif")
