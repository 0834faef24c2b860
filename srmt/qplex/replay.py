"""Whole episodes for QPLEX: collected from the batched engine with epsilon-greedy actions, kept in a
ring buffer, sampled as padded batches of whole episodes (PyMARL's episode replay).

The mixer's global state is built from what is stored, as POGEMA's ``get_state`` builds it: the map's
obstacles (flattened) and every agent's position and goal (normalised by the map size), plus here
whether the agent is still on the board. Obstacles and goals are stored once per episode, positions per
step, so the buffer holds 5000 episodes of 512 steps in a few hundred MB.
"""

from __future__ import annotations

import torch

from ..envs.grid import GridEnv
from ..episodes import EpisodeTracker
from .agent import QAgent
from .config import QplexConfig


def state_dim(cells: int, agents: int) -> int:
    return cells + 5 * agents


def global_state(obstacles: torch.Tensor, pos: torch.Tensor, goal: torch.Tensor, alive: torch.Tensor,
                 shape: tuple[int, int]) -> torch.Tensor:  # fmt: skip
    """obstacles (..., cells) 0/1, pos and goal (..., N, 2) map (row, col), alive (..., N) -> (..., cells + 5N)."""
    scale = torch.tensor(shape, dtype=torch.float32, device=pos.device)
    agents = torch.cat([pos.float() / scale, goal.float() / scale, alive.float()[..., None]], -1)  # (..., N, 5)
    return torch.cat([obstacles.float(), agents.flatten(-2)], -1)


class EpisodeReplay:
    """A ring buffer of ``capacity`` episodes of at most ``max_steps`` steps, ``agents`` agents each."""

    def __init__(self, capacity: int, max_steps: int, agents: int, obs_shape: tuple[int, ...], cells: int,
                 device: torch.device | str = "cpu"):  # fmt: skip
        T, N, dev = max_steps, agents, device
        self.capacity, self.max_steps = capacity, max_steps
        self.obs = torch.zeros(capacity, T + 1, N, *obs_shape, dtype=torch.int8, device=dev)  # values -1, 0, 1
        self.pos = torch.zeros(capacity, T + 1, N, 2, dtype=torch.int16, device=dev)
        self.alive = torch.zeros(capacity, T + 1, N, dtype=torch.bool, device=dev)
        self.actions = torch.zeros(capacity, T, N, dtype=torch.int8, device=dev)
        self.reward = torch.zeros(capacity, T, device=dev)  # the team's: the sum over agents
        self.terminal = torch.zeros(capacity, dtype=torch.bool, device=dev)  # ended by the task, not the limit
        self.length = torch.zeros(capacity, dtype=torch.long, device=dev)
        self.goal = torch.zeros(capacity, N, 2, dtype=torch.int16, device=dev)
        self.obstacles = torch.zeros(capacity, cells, dtype=torch.bool, device=dev)
        self.size = 0
        self.head = 0  # the slot the next episode goes to
        self.added = 0

    def add(self, episode: dict[str, torch.Tensor]) -> None:
        """One finished episode: obs (L+1, N, ...), pos (L+1, N, 2), alive (L+1, N), actions (L, N),
        reward (L,), terminal (), goal (N, 2), obstacles (cells,)."""
        i, L = self.head, episode["actions"].shape[0]
        for key in ("obs", "pos", "alive"):
            getattr(self, key)[i, : L + 1] = episode[key]
        for key in ("actions", "reward"):
            getattr(self, key)[i, :L] = episode[key]
            getattr(self, key)[i, L:] = 0
        self.terminal[i], self.length[i] = episode["terminal"], L
        self.goal[i], self.obstacles[i] = episode["goal"], episode["obstacles"]
        self.head = (self.head + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.added += 1

    def sample(self, batch: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """``batch`` whole episodes drawn uniformly without replacement, time-major and cut to the
        longest of them: obs (T+1, B, N, ...), pos (T+1, B, N, 2), alive (T+1, B, N), actions (T, B, N),
        reward (T, B), mask (T, B) (steps that happened), terminal (T, B) (the step ended the episode by
        the task: no bootstrap), goal (B, N, 2), obstacles (B, cells)."""
        if batch > self.size:
            raise ValueError(f"replay: {batch} episodes asked for, {self.size} stored")
        ids = torch.randperm(self.size, generator=generator)[:batch].to(self.length.device)
        length = self.length[ids]
        T = int(length.max())
        steps = torch.arange(T, device=length.device)
        mask = steps[:, None] < length[None, :]  # (T, B)
        terminal = (steps[:, None] == length[None, :] - 1) & self.terminal[ids][None, :]
        time_major = lambda x: x.transpose(0, 1)  # noqa: E731
        return {
            "obs": time_major(self.obs[ids, : T + 1]),
            "pos": time_major(self.pos[ids, : T + 1]),
            "alive": time_major(self.alive[ids, : T + 1]),
            "actions": time_major(self.actions[ids, :T]).long(),
            "reward": time_major(self.reward[ids, :T]),
            "mask": mask,
            "terminal": terminal,
            "goal": self.goal[ids],
            "obstacles": self.obstacles[ids],
            "ids": ids,
        }


class EpisodeCollector:
    """Steps all environments together with epsilon-greedy actions of the agent network, writes each
    environment's current episode into a buffer of its own and hands finished episodes to the replay.
    A time limit is not a terminal state: truncated episodes keep their last observation and positions
    (``final_obs``, ``final_pos``) so that their last step bootstraps."""

    def __init__(self, env: GridEnv, agent: QAgent, replay: EpisodeReplay, cfg: QplexConfig, seed: int,
                 env_steps: int = 0):  # fmt: skip
        if not env.auto_reset or env.on_target != "finish":
            raise ValueError("qplex: needs an auto-resetting engine whose agents finish on their goals")
        self.env, self.agent, self.replay, self.cfg = env, agent, replay, cfg
        self.env_steps = env_steps
        self.generator = torch.Generator(device=env.device).manual_seed(seed * 7919 + env_steps)
        B, N, T = env.B, env.N, replay.max_steps
        obs, info = env.reset(seed=seed)
        self.cur = {
            "obs": torch.zeros(B, T + 1, *obs.shape[1:], dtype=torch.int8, device=env.device),
            "pos": torch.zeros(B, T + 1, N, 2, dtype=torch.int16, device=env.device),
            "alive": torch.zeros(B, T + 1, N, dtype=torch.bool, device=env.device),
            "actions": torch.zeros(B, T, N, dtype=torch.int8, device=env.device),
            "reward": torch.zeros(B, T, device=env.device),
            "goal": torch.zeros(B, N, 2, dtype=torch.int16, device=env.device),
            "obstacles": torch.zeros(B, replay.obstacles.shape[1], dtype=torch.bool, device=env.device),
        }
        self.t = torch.zeros(B, dtype=torch.long, device=env.device)
        self.obs = obs
        self.state = agent.initial_state(B, N, env.device)
        self.episodes = EpisodeTracker(env, info)
        self.stats = self.episodes.stats
        self._start(torch.ones(B, dtype=torch.bool, device=env.device))

    def _rowcol(self, flat: torch.Tensor) -> torch.Tensor:
        r, c = self.env.rowcol(flat)
        return torch.stack([r, c], -1).to(torch.int16)

    def _start(self, envs: torch.Tensor) -> None:
        """Records the first step of new episodes in the environments ``envs`` (B,) bool."""
        env, ids = self.env, envs.nonzero().squeeze(1)
        hm, wm = env.map_shape
        grid = env.obstacles[ids, : env.cells].reshape(-1, env.H, env.W)[:, env.r : env.r + hm, env.r : env.r + wm]
        self.cur["obstacles"][ids] = grid.flatten(1) > 0
        self.cur["goal"][ids] = self._rowcol(env.goal[ids])
        self.t[ids] = 0
        self._write_step(ids, self.obs[ids], self._rowcol(env.pos[ids]), self.episodes.active[ids])

    def _write_step(self, ids: torch.Tensor, obs: torch.Tensor, pos: torch.Tensor, alive: torch.Tensor) -> None:
        t = self.t[ids]
        self.cur["obs"][ids, t] = obs.to(torch.int8)
        self.cur["pos"][ids, t] = pos
        self.cur["alive"][ids, t] = alive

    @torch.inference_mode()
    def collect(self, steps: int) -> int:
        """``steps`` steps of every environment; returns the number of episodes that finished."""
        env, agent, B, episodes = self.env, self.agent, self.env.B, self.episodes
        every = torch.arange(B, device=env.device)
        finished = 0
        for _ in range(steps):
            q, h = agent.step(self.obs, self.state, episodes.reset)
            epsilon = self.cfg.epsilon(self.env_steps)
            explore = torch.rand(q.shape[:2], generator=self.generator, device=env.device) < epsilon
            random = torch.randint(0, q.shape[-1], q.shape[:2], generator=self.generator, device=env.device)
            action = torch.where(explore, random, q.argmax(-1))  # "stay" is as legal as any move
            was_active = episodes.active
            next_obs, r, terminated, truncated, info = env.step(action)
            self.env_steps += B
            self.cur["actions"][every, self.t] = action.to(torch.int8)
            self.cur["reward"][every, self.t] = (r * was_active).sum(1)  # the team's reward
            self.t += 1
            done = info["done"]
            pos = self._rowcol(info.get("final_pos", env.pos))
            self._write_step(every, info.get("final_obs", next_obs), pos, was_active & ~terminated)
            if bool(done.any()):
                ids = done.nonzero().squeeze(1)
                all_arrived = (terminated | ~env.exists).all(1)
                for b in ids.tolist():
                    L = int(self.t[b])
                    cur = self.cur
                    episode = {k: cur[k][b, : L + 1] for k in ("obs", "pos", "alive")}
                    episode.update({k: cur[k][b, :L] for k in ("actions", "reward")})
                    episode.update(goal=cur["goal"][b], obstacles=cur["obstacles"][b], terminal=all_arrived[b])
                    self.replay.add(episode)
            finished += episodes.after_step(r, info)
            self.obs = next_obs
            self.state = agent.next_state(h, action)
            if bool(done.any()):
                self._start(done)
        return finished
