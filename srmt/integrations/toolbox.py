"""srmt's policies as pogema-toolbox algorithms, so the toolbox's YAML evaluations (the POGEMA benchmark's
way to run every method) play them in real pogema.

    from srmt.integrations import toolbox
    toolbox.register()   # algorithms SRMT, RMT, GRU, Empty, Attention (each takes checkpoint: PATH) and PIBT

and in the evaluation's YAML::

    algorithms:
      SRMT:
        name: SRMT
        checkpoint: checkpoints/srmt-lifelong-mazes.pt

A learned policy sees the observation it was trained on (srmt's path channel, Follower's planner), which
needs the global map and every agent's goal: the algorithm's preprocessing wrapper keeps a one-environment
mirror of our engine in step with pogema's grid (the same mirror ``srmt eval --backend pogema`` uses),
and hands the algorithm the mirror's observation and activity instead of pogema's local views. Actions
are the most likely ones (``greedy: false`` samples them from a stream seeded by the algorithm config's
``seed`` and ``torch_seed``). The environment's ``obs_radius`` must be the one the policy's task was trained
with.
"""

from __future__ import annotations

import functools
import json
from typing import Literal

import numpy as np
import torch
from gymnasium import Wrapper

try:
    from pogema_toolbox.algorithm_config import AlgoBase
except ImportError as err:  # the module is importable only beside the toolbox
    raise ImportError("srmt.integrations.toolbox needs pogema-toolbox (README: 'Use it from your tools')") from err

CORES = {"SRMT": "srmt", "RMT": "rmt", "GRU": "gru", "Empty": "empty", "Attention": "attention"}


class SrmtAlgoConfig(AlgoBase):
    """A toolbox algorithm config for a checkpoint of ours (pydantic, as the toolbox's are)."""

    checkpoint: str = ""
    greedy: bool = True
    torch_seed: int = 0
    device: str = "cpu"
    num_process: int = 1
    parallel_backend: Literal["dask", "sequential", "balanced_dask", "balanced_multiprocessing", "multiprocessing"] = (
        "sequential"
    )
    preprocessing: str = "srmt-mirror"  # any non-empty value makes the toolbox wrap the environment


class MirrorObservations(Wrapper):
    """Replaces pogema's observations by those of a ``PogemaMirror`` (``envs/pogema_adapter.py``): each
    agent's observation is a dict ``{"obs": (C, S, S), "active": bool, "reset": bool}``, ``reset`` true on
    an episode's first step."""

    def __init__(self, env, observation: str, radius: int | None = None):
        super().__init__(env)
        self.observation = observation
        self.radius = radius
        self.mirror = None

    def _wrap(self, reset: bool) -> list[dict]:
        engine = self.mirror.engine
        obs = engine.observe()[0].numpy()
        active = engine.active[0].tolist()
        return [{"obs": o, "active": a, "reset": reset} for o, a in zip(obs, active)]

    def reset(self, **kwargs):
        from ..envs.pogema_adapter import PogemaMirror

        _, infos = self.env.reset(**kwargs)
        gc = self.env.unwrapped.grid_config
        if self.radius is not None and gc.obs_radius != self.radius:
            raise ValueError(f"obs_radius: the policy was trained with radius {self.radius}; the environment "
                             f"has {gc.obs_radius} (set obs_radius: {self.radius})")  # fmt: skip
        self.mirror = PogemaMirror(self.env, self.observation)
        self.mirror.start()
        return self._wrap(reset=True), infos

    def step(self, actions):
        _, rewards, terminated, truncated, infos = self.env.step(actions)
        self.mirror.sync()
        return self._wrap(reset=False), rewards, terminated, truncated, infos


class PolicyAlgorithm:
    """A checkpoint of ours behind the toolbox's ``act(observations) -> actions`` and ``reset_states()``."""

    def __init__(self, config: SrmtAlgoConfig, core: str | None = None):
        from ..checkpoint import load_checkpoint
        from ..training import policy_from_checkpoint

        if not config.checkpoint:
            raise ValueError(f"checkpoint: algorithm {config.name} needs checkpoint: PATH in its config")
        self.policy, self.cfg = policy_from_checkpoint(load_checkpoint(config.checkpoint, config.device), config.device)
        if core is not None and self.cfg.model.core != core:
            raise ValueError(f"checkpoint: {config.checkpoint} holds a {self.cfg.model.core} policy, "
                             f"not {core} (algorithm {config.name})")  # fmt: skip
        self.policy.eval()
        self.config = config
        self.state = None
        self.step = 0

    def reset_states(self) -> None:
        self.state, self.step = None, 0

    @torch.no_grad()
    def act(self, observations: list[dict]) -> list[int]:
        from ..eval.sampling import gumbel_noise

        if not isinstance(observations[0], dict):
            raise ValueError("observations: srmt's algorithms need their preprocessing (leave preprocessing set)")
        obs = torch.from_numpy(np.stack([o["obs"] for o in observations]))[None]  # (1, N, C, S, S)
        active = torch.tensor([[o["active"] for o in observations]])
        if self.state is None:
            self.state = self.policy.initial_state(1, len(observations))
        reset = torch.full_like(active, bool(observations[0].get("reset", False)))
        noise = None
        if not self.config.greedy:
            seed = torch.tensor([(self.config.torch_seed * 1_000_003 + (self.config.seed or 0)) % 2**31])
            noise = gumbel_noise(seed, self.step, obs.shape[1], getattr(self.policy, "noise_per_agent", 5))
        out = self.policy.act(obs, self.state, reset, active, greedy=self.config.greedy, gumbel=noise)
        self.state, self.step = out.state, self.step + 1
        return out.action[0].tolist()


class PibtAlgorithm:
    """Our scripted PIBT (``srmt.scripted``), which reads the mirror engine the preprocessing keeps."""

    def __init__(self, config: SrmtAlgoConfig):
        self.config = config
        self.planner = None

    def reset_states(self) -> None:
        self.planner = None

    def act(self, observations: list[dict]) -> list[int]:
        from ..scripted import PIBT

        mirror = observations[0]["mirror"]  # the engine of the preprocessing's PogemaMirror
        if self.planner is None or observations[0].get("reset"):
            self.planner = PIBT(mirror, torch.tensor([self.config.seed or 0]))
        return self.planner.actions()[0].tolist()


class PibtObservations(MirrorObservations):
    """The mirror itself, for PIBT (it plans on the engine's state, not on an observation)."""

    def _wrap(self, reset: bool) -> list[dict]:
        out = super()._wrap(reset)
        for o in out:
            o["mirror"] = self.mirror.engine
        return out


@functools.cache
def _trained_observation(checkpoint: str) -> tuple[str, int]:
    """The observation a checkpoint's policy sees and the engine radius its task was trained with."""
    from ..checkpoint import load_checkpoint
    from ..config import TrainConfig
    from ..tasks.registry import engine_settings

    if not checkpoint:
        raise ValueError("checkpoint: srmt's algorithms need checkpoint: PATH in their config")
    cfg = TrainConfig.from_dict(json.loads(load_checkpoint(checkpoint)["config"]))
    return cfg.model.observation, engine_settings(cfg.task)["obs_radius"]


def register(cores: dict[str, str] | None = None) -> list[str]:
    """Registers srmt's algorithms with ``ToolboxRegistry``: one per core in ``cores`` (toolbox name ->
    our core; default ``CORES``), each loading the YAML's ``checkpoint``, and ``PIBT``. Returns the names."""
    from pogema_toolbox.registry import ToolboxRegistry

    def preprocessing(env, config: SrmtAlgoConfig):
        return MirrorObservations(env, *_trained_observation(config.checkpoint))

    names = []
    for name, core in (cores or CORES).items():
        ToolboxRegistry.register_algorithm(name, lambda config, core=core: PolicyAlgorithm(config, core),
                                           SrmtAlgoConfig, preprocessing)  # fmt: skip
        names.append(name)
    ToolboxRegistry.register_algorithm("PIBT", PibtAlgorithm, SrmtAlgoConfig,
                                       lambda env, config: PibtObservations(env, "pogema"))  # fmt: skip
    return names + ["PIBT"]
