"""A PettingZoo ``ParallelEnv`` over one environment of srmt's engine, as POGEMA's own
``integration='PettingZoo'`` offers it: agents ``player_0 .. player_{N-1}``, POGEMA's observation and
action spaces, POGEMA's rewards, per-agent terminations and truncations, agents leaving ``agents`` when they
finish or the episode ends. Any instance the engine plays: a POGEMA ``GridConfig`` (the same episode as
``pogema_v0(grid_config, integration='PettingZoo')``), or a test case of srmt's suites with any of its
observations (``srmt``, ``follower``, ...).

    from srmt.integrations.pettingzoo import parallel_env
    env = parallel_env(grid_config=GridConfig(size=8, num_agents=4, seed=1))
    obs, infos = env.reset(seed=1)
    obs, rewards, terminations, truncations, infos = env.step({a: env.action_space(a).sample() for a in env.agents})

Needs ``pip install pettingzoo`` (1.24 measured).
"""

from __future__ import annotations

import functools

import numpy as np
import torch

try:
    from pettingzoo import ParallelEnv
except ImportError as err:  # pragma: no cover - the message is the point
    raise ImportError("srmt.integrations.pettingzoo needs PettingZoo: pip install pettingzoo") from err
from gymnasium import spaces

from ..envs.grid import GridEnv


class SrmtParallelEnv(ParallelEnv):
    metadata = {"name": "srmt_grid_v0", "render_modes": []}

    def __init__(self, engine: GridEnv, describe: str):
        """``engine``: a one-environment ``GridEnv`` without auto-reset."""
        if engine.B != 1 or engine.auto_reset:
            raise ValueError("engine: a ParallelEnv is one environment without auto-reset")
        self._describe = describe
        self.engine = engine
        self.possible_agents = [f"player_{i}" for i in range(self.engine.N)]
        self.agents: list[str] = []
        self.render_mode = None

    def __repr__(self) -> str:
        return f"SrmtParallelEnv({self._describe})"

    @functools.cache  # noqa: B019 - PettingZoo asks for the same space object every time
    def observation_space(self, agent: str) -> spaces.Box:
        C, S = self._obs_shape()
        low = 0.0 if self.engine.observation == "pogema" else -1.0
        return spaces.Box(low, 1.0, shape=(C, S, S), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(5)  # stay, up, down, left, right (POGEMA's order)

    def _obs_shape(self) -> tuple[int, int]:
        obs = self.engine.observe()
        return obs.shape[2], obs.shape[3]

    def _dict(self, values) -> dict:
        return {agent: values[i] for i, agent in enumerate(self.possible_agents) if agent in self.agents}

    def _observations(self, obs: torch.Tensor) -> dict:
        arrays = obs[0].cpu().numpy().astype(np.float32)
        return {agent: arrays[i] for i, agent in enumerate(self.possible_agents) if agent in self.agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        """The instance's start. As in POGEMA 1.4.0, ``seed`` does not change the instance (the GridConfig's
        or the case's seed decides it)."""
        obs, _ = self.engine.reset(seed=seed)
        self.agents = self.possible_agents[:]
        return self._observations(obs), {agent: {"is_active": True} for agent in self.agents}

    def step(self, actions: dict):
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise ValueError(
                f"actions: unknown agents {sorted(unknown)}; the agents are player_0..player_{self.engine.N - 1}"
            )
        chosen = torch.zeros(1, self.engine.N, dtype=torch.long)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions and agent in self.agents:
                chosen[0, i] = int(actions[agent])
        obs, reward, terminated, truncated, info = self.engine.step(chosen)
        active = info["active"][0].tolist()
        rewards = self._dict(reward[0].tolist())
        terminations = self._dict([bool(x) for x in terminated[0].tolist()])
        truncations = self._dict([bool(x) for x in truncated[0].tolist()])
        infos = self._dict([{"is_active": a} for a in active])
        if "episode" in info:
            metrics = {k: float(v[0]) for k, v in info["episode"].items() if k != "env_ids"}
            for agent in infos:
                infos[agent]["metrics"] = metrics
        observations = self._observations(obs)
        done = bool(info["done"][0])
        self.agents = [a for i, a in enumerate(self.possible_agents) if a in self.agents and active[i] and not done]
        return observations, rewards, terminations, truncations, infos

    def render(self):
        return None

    def close(self):
        pass

    def state(self) -> np.ndarray:
        """The global state: the canvas's obstacles (flat), then every agent's cell and goal (flat canvas
        indices)."""
        e = self.engine
        parts = (e.obstacles[0, : e.cells], e.pos[0].float(), e.goal[0].float())
        return np.concatenate([p.cpu().numpy() for p in parts]).astype(np.float32)


def parallel_env(grid_config=None, *, case=None, observation: str = "pogema") -> SrmtParallelEnv:
    """The ParallelEnv of a POGEMA ``GridConfig`` (its own observation, ``observation`` ignored) or of a test
    ``case`` of srmt's suites (``srmt.tasks.Case``) with ``observation``."""
    if (grid_config is None) == (case is None):
        raise ValueError("parallel_env: give grid_config or case, not both")
    if grid_config is not None:
        from ..envs.pogema_adapter import env_from_grid_configs

        engine = env_from_grid_configs([grid_config], auto_reset=False)
        return SrmtParallelEnv(engine, f"grid_config seed {getattr(grid_config, 'seed', None)}")
    from ..tasks import eval_env

    return SrmtParallelEnv(eval_env([case], observation=observation), f"{case}, {observation}")
