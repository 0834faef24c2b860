"""The batched grid engine: B environments x N agents stepped as tensors, with POGEMA 1.4.0's semantics.

State lives on a flat *canvas* per environment: the map surrounded by POGEMA's artificial border
(``obs_radius`` cells wide; the ring right outside the map is obstacle, the cells beyond it free, as
POGEMA's ``empty_outside``), padded with obstacles to the largest map of the batch. Positions and
goals are flat indices into that canvas, so a move is an addition and an observation window S runs of S cells.

Besides true positions the engine keeps POGEMA's *agent board* (``Grid.positions``), from which the
agents channel of the observation is read. POGEMA updates it agent by agent in index order; under
``soft`` collisions an agent that follows a higher-index agent into its cell is therefore missing from
the board until it stays still once. We keep that quirk so that observations equal POGEMA's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from .collisions import COLLISION_SYSTEMS, Moves
from .layout import Layout
from .metrics import episode_metrics
from .observe import NEEDS_PATHS, OBSERVATIONS, PLANNED
from .paths import PathFields
from .planner import FollowerPlanner
from .rewards import NEEDS_PATHS as REWARD_NEEDS_PATHS
from .rewards import REWARDS, RewardInputs

MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))  # stay, up, down, left, right: POGEMA's order
ON_TARGET = ("finish", "nothing", "restart")

LayoutFn = Callable[[int, np.random.Generator], Layout]


def _choice(name: str, value: str, valid: Sequence[str]) -> str:
    if value not in valid:
        raise ValueError(f"{name}: unknown value {value!r}; valid: {', '.join(valid)}")
    return value


class GridEnv:
    """B POGEMA environments stepped together.

    ``reset(seed) -> obs, info``; ``step(actions (B, N) long) -> obs, reward, terminated, truncated,
    info``, all ``(B, N, ...)`` tensors on ``device``. Finished environments are reset inside
    ``step`` (when ``auto_reset``); ``info["final_obs"]`` and ``info["final_pos"]`` then hold their last
    observation and positions, and ``info["episode"]`` their metrics. ``layout_fn(env_index, rng)`` draws
    the next instance of an environment; without it each environment replays its initial layout. Each
    environment draws from a random stream of its own, seeded by the reset seed and its global index
    ``env_offset + b``, so that an environment's instances do not depend on how many others share its
    batch or process.
    """

    def __init__(
        self,
        layouts: Sequence[Layout],
        *,
        obs_radius: int = 5,
        collision_system: str = "priority",
        on_target: str = "finish",
        device: str | torch.device = "cpu",
        auto_reset: bool = True,
        layout_fn: LayoutFn | None = None,
        canvas_shape: tuple[int, int] | None = None,
        num_agents: int | None = None,
        observation: str = "pogema",
        reward: str = "env",
        env_offset: int = 0,
    ):
        if not isinstance(obs_radius, int) or obs_radius < 1:
            raise ValueError(f"obs_radius: must be an integer >= 1, got {obs_radius!r}")
        if len(layouts) == 0:
            raise ValueError("layouts: need at least one environment")
        self.collision_system = _choice("collision_system", collision_system, tuple(COLLISION_SYSTEMS))
        self.on_target = _choice("on_target", on_target, ON_TARGET)
        self.observation = _choice("observation", observation, tuple(OBSERVATIONS))
        self._observe = OBSERVATIONS[observation]
        self.reward = _choice("reward", reward, tuple(REWARDS))
        self._reward = REWARDS[reward]
        self._resolve = COLLISION_SYSTEMS[collision_system]
        self.r = obs_radius
        self.device = torch.device(device)
        self.auto_reset = auto_reset
        self.layout_fn = layout_fn
        self.layouts = list(layouts)

        self.B = len(layouts)
        self.N = num_agents or max(lay.num_agents for lay in layouts)
        self.K = max(lay.goals.shape[1] for lay in layouts)
        hmax, wmax = canvas_shape or (max(lay.shape[0] for lay in layouts), max(lay.shape[1] for lay in layouts))
        self.map_shape = (hmax, wmax)
        self.H, self.W = hmax + 2 * obs_radius, wmax + 2 * obs_radius
        self.cells = self.H * self.W
        self.moves = torch.tensor([dr * self.W + dc for dr, dc in MOVES], device=self.device)
        B, N, dev = self.B, self.N, self.device
        # Obstacles and POGEMA's agent board side by side, so one read takes both windows. Each
        # plane has one extra "sink" cell at the end: masked-out scatters write there; it stays 0.
        # Behind the planes, one window row of zeros that observations read for all-zero rows.
        S = 2 * obs_radius + 1
        plane = self.cells + 1
        storage = torch.zeros(B * 2 * plane + S, device=dev)
        self.planes = storage[: B * 2 * plane].view(B, 2, plane)
        # Every run of S consecutive cells of the storage, as a row: a window is S of these rows.
        self.rows = storage.as_strided((storage.numel() - S + 1, S), (1, 1))
        self.zero_row = B * 2 * plane
        d = torch.arange(-obs_radius, obs_radius + 1, device=dev)
        self.window_rows = d * self.W - obs_radius  # (S,) first cell of each window row, from the centre
        self.env_base = torch.arange(B, device=dev)[:, None] * (2 * plane)  # (B, 1) storage offset
        self.obstacles = self.planes[:, 0]
        self.obstacles[:, : self.cells] = 1.0
        self.board = self.planes[:, 1]
        # Who stands where (active agents only), for O(B*N) conflict checks; and a zeroed scratch grid.
        self.occ = torch.full((B, self.cells + 1), -1, dtype=torch.int32, device=dev)
        self._scratch = torch.zeros(B, self.cells + 1, dtype=torch.int32, device=dev)
        self._index = torch.arange(self.N, dtype=torch.int32, device=dev).expand(B, self.N)
        self.pos = torch.zeros(B, N, dtype=torch.long, device=dev)
        self.goal_seq = torch.zeros(B, N, self.K, dtype=torch.long, device=dev)
        self.goal_len = torch.ones(B, N, dtype=torch.long, device=dev)
        self.goal_idx = torch.zeros(B, N, dtype=torch.long, device=dev)
        self.goal = torch.zeros(B, N, dtype=torch.long, device=dev)
        self.exists = torch.zeros(B, N, dtype=torch.bool, device=dev)
        self.active = torch.zeros(B, N, dtype=torch.bool, device=dev)
        self.max_steps = torch.ones(B, dtype=torch.long, device=dev)
        self.t = torch.zeros(B, dtype=torch.long, device=dev)
        # Episode statistics for the metrics (see ``metrics.py``).
        self.arrival_step = torch.zeros(B, N, dtype=torch.long, device=dev)  # first arrival, 1-based; 0 = none
        self.arrivals = torch.zeros(B, N, dtype=torch.long, device=dev)
        self.on_goal_since = torch.zeros(B, N, dtype=torch.long, device=dev)  # 1-based; 0 = not on goal
        # The initial state of each environment's current episode; resets copy from it.
        self._init = {}
        self.env_offset = env_offset
        self._rngs = self._streams(None)
        self.map_keys = [0] * B  # identifies each environment's map, for the path cache
        self._load(torch.arange(B), self.layouts)
        # Follower's planner where the observation shows its paths; the path rewards then pay for its
        # waypoint. Otherwise shortest-path fields where the observation or the reward needs them.
        self.planner = FollowerPlanner(self, **PLANNED[observation]) if observation in PLANNED else None
        needs_paths = observation in NEEDS_PATHS or (reward in REWARD_NEEDS_PATHS and self.planner is None)
        self.paths: PathFields | None = PathFields(self) if needs_paths else None

    # -----------------------------------------------------------------------------------------
    # Layouts -> tensors

    def _load(self, env_ids: torch.Tensor, layouts: Sequence[Layout]) -> None:
        """Writes layouts into the initial-state buffers of ``env_ids``."""
        r, W, N, K = self.r, self.W, self.N, self.K
        n_ids = len(layouts)
        obst = np.ones((n_ids, self.H, self.W), dtype=np.float32)
        # Padding agents sit on a cell whose window stays inside the canvas; they never act.
        pos = np.full((n_ids, N), r * W + r, dtype=np.int64)
        goals = np.full((n_ids, N, K), r * W + r, dtype=np.int64)
        glen = np.ones((n_ids, N), dtype=np.int64)
        exists = np.zeros((n_ids, N), dtype=bool)
        steps = np.zeros(n_ids, dtype=np.int64)
        for k, lay in enumerate(layouts):
            h, w = lay.shape
            n = lay.num_agents
            if h > self.map_shape[0] or w > self.map_shape[1]:
                hm, wm = self.map_shape
                raise ValueError(f"map: {h}x{w} does not fit this batch's {hm}x{wm} canvas")
            if n > N:
                raise ValueError(f"num_agents: layout has {n} agents, the batch holds {N}")
            if lay.goals.shape[1] > K:
                raise ValueError(f"goals: layout has {lay.goals.shape[1]} goals per agent, the batch holds {K}")
            # POGEMA's border: free beyond the ring, the ring (distance 1 from the map) obstacle.
            obst[k, : h + 2 * r, : w + 2 * r] = 0.0
            obst[k, r - 1, r - 1 : w + r + 1] = 1.0
            obst[k, h + r, r - 1 : w + r + 1] = 1.0
            obst[k, r - 1 : h + r + 1, r - 1] = 1.0
            obst[k, r - 1 : h + r + 1, w + r] = 1.0
            obst[k, r : h + r, r : w + r] = lay.obstacles
            pos[k, :n] = (lay.starts[:, 0] + r) * W + lay.starts[:, 1] + r
            kk = lay.goals.shape[1]
            goals[k, :n, :kk] = (lay.goals[..., 0] + r) * W + lay.goals[..., 1] + r
            glen[k, :n] = kk
            exists[k, :n] = True
            steps[k] = lay.max_episode_steps
            self.map_keys[int(env_ids[k])] = hash((lay.shape, lay.obstacles.tobytes()))
        dev = self.device
        ids = env_ids.to(dev)
        if not self._init:
            self._init = {
                "obstacles": self.obstacles.clone(),
                "pos": self.pos.clone(),
                "goal_seq": self.goal_seq.clone(),
                "goal_len": self.goal_len.clone(),
                "exists": self.exists.clone(),
                "max_steps": self.max_steps.clone(),
            }
        init = self._init
        init["obstacles"][ids, : self.cells] = torch.from_numpy(obst.reshape(n_ids, -1)).to(dev)
        init["pos"][ids] = torch.from_numpy(pos).to(dev)
        init["goal_seq"][ids] = torch.from_numpy(goals).to(dev)
        init["goal_len"][ids] = torch.from_numpy(glen).to(dev)
        init["exists"][ids] = torch.from_numpy(exists).to(dev)
        init["max_steps"][ids] = torch.from_numpy(steps).to(dev)

    def _restore(self, mask: torch.Tensor) -> None:
        """Puts the environments in ``mask`` (B,) at the start of their (stored) episode."""
        init = self._init
        ids = mask.nonzero().squeeze(1)
        self.obstacles[ids] = init["obstacles"][ids]
        self.pos[ids] = init["pos"][ids]
        self.goal_seq[ids] = init["goal_seq"][ids]
        self.goal_len[ids] = init["goal_len"][ids]
        self.exists[ids] = init["exists"][ids]
        self.max_steps[ids] = init["max_steps"][ids]
        self.active[ids] = init["exists"][ids]
        self.goal_idx[ids] = 0
        self._update_goal()
        self.t[ids] = 0
        self.arrival_step[ids] = 0
        self.arrivals[ids] = 0
        self.on_goal_since[ids] = 0
        board = torch.zeros(len(ids), self.cells + 1, device=self.device)
        start = torch.where(self.exists[ids], self.pos[ids], self.cells)
        board.scatter_(1, start, 1.0)
        board[:, self.cells] = 0.0
        self.board[ids] = board
        occ = torch.full((len(ids), self.cells + 1), -1, dtype=torch.int32, device=self.device)
        occ.scatter_(1, start, self._index[: len(ids)])
        self.occ[ids] = occ
        if self.paths is not None:
            b, n = self.exists[ids].nonzero(as_tuple=True)
            self.paths.refresh(ids[b], n)
        if self.planner is not None:
            self.planner.reset(ids)

    def _new_episodes(self, mask: torch.Tensor) -> None:
        if self.layout_fn is not None:
            ids = mask.nonzero().squeeze(1)
            layouts = [self.layout_fn(int(i), self._rngs[int(i)]) for i in ids.tolist()]
            for i, lay in zip(ids.tolist(), layouts):
                self.layouts[i] = lay
            self._load(ids, layouts)
        self._restore(mask)

    # -----------------------------------------------------------------------------------------
    # Public API

    def _update_goal(self) -> None:
        """``self.goal`` (B, N): the current goal of each agent, a flat canvas index."""
        self.goal = self.goal_seq.gather(2, self.goal_idx[..., None]).squeeze(2)

    def rowcol(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Canvas flat index -> (row, col) in map coordinates (without the border)."""
        return flat // self.W - self.r, flat % self.W - self.r

    def _streams(self, seed: int | None) -> list[np.random.Generator]:
        if seed is None:
            return [np.random.default_rng() for _ in range(self.B)]
        return [np.random.default_rng([seed, self.env_offset + b]) for b in range(self.B)]

    def reset(self, seed: int | None = None) -> tuple[torch.Tensor, dict]:
        self._rngs = self._streams(seed)
        all_envs = torch.ones(self.B, dtype=torch.bool, device=self.device)
        if self.layout_fn is not None:
            self._new_episodes(all_envs)
        else:
            self._restore(all_envs)
        return self.observe(), {"active": self.active.clone()}

    def reset_envs(self, mask: torch.Tensor) -> torch.Tensor:
        """Starts the next episode of the environments in ``mask`` (B,) bool (what ``step`` does itself with
        ``auto_reset``) and returns every environment's observation; for wrappers that reset on request."""
        mask = mask.to(self.device).reshape(self.B)
        if bool(mask.any()):
            self._new_episodes(mask)
        return self.observe()

    def observe(self) -> torch.Tensor:
        return self._observe(self)

    def _check_actions(self, actions: torch.Tensor) -> torch.Tensor:
        if not isinstance(actions, torch.Tensor):
            actions = torch.as_tensor(np.asarray(actions))
        if actions.shape != (self.B, self.N):
            raise ValueError(f"actions: expected shape ({self.B}, {self.N}), got {tuple(actions.shape)}")
        if actions.dtype.is_floating_point or actions.dtype == torch.bool:
            raise TypeError(f"actions: expected an integer tensor, got {actions.dtype}")
        actions = actions.to(self.device, torch.long)
        lo, hi = int(actions.min()), int(actions.max())
        if lo < 0 or hi >= len(MOVES):
            raise ValueError(f"actions: values must be in 0..{len(MOVES) - 1}, got {lo if lo < 0 else hi}")
        return actions

    def step(self, actions: torch.Tensor):
        actions = self._check_actions(actions)
        active = self.active
        movers = active & (actions != 0)
        target = self.pos + self.moves[actions]
        target_is_obstacle = self.obstacles.gather(1, target) > 0
        on_path = self._next_on_path()
        moves = Moves(self.pos, target, movers, active, target_is_obstacle, self.occ, self._scratch, self.cells)
        moved, late_enter = self._resolve(moves)
        new_pos = torch.where(moved, target, self.pos)
        self._write_board(moved, late_enter, new_pos)
        self.occ.scatter_(1, torch.where(moved, self.pos, self.cells), -1)
        self.occ.scatter_(1, torch.where(moved, new_pos, self.cells), self._index)
        self.pos = new_pos
        self.t += 1

        on_goal = self.pos == self.goal
        arrived = on_goal & active
        if self.on_target == "nothing":
            solved = (on_goal | ~self.exists).all(1)
            env_reward = (solved[:, None] & self.exists).float()
            terminated = solved[:, None] & self.exists
        else:
            env_reward = arrived.float()
            terminated = on_goal & self.exists if self.on_target == "finish" else torch.zeros_like(on_goal)
        along = moved & (new_pos == on_path) if on_path is not None else torch.zeros_like(moved)
        reward = self._reward(RewardInputs(env_reward, along, actions != 0, active))
        if self.on_target == "finish":
            # POGEMA hides an agent on its goal: it leaves the board and stops acting.
            self.active = active & ~arrived
            hidden = torch.where(arrived, self.pos, self.cells)
            self.board.scatter_(1, hidden, 0.0)
            self.occ.scatter_(1, hidden, -1)
        elif self.on_target == "restart":
            self.goal_idx = torch.where(arrived, (self.goal_idx + 1) % self.goal_len, self.goal_idx)
            self._update_goal()
            if self.paths is not None:
                self.paths.refresh(*arrived.nonzero(as_tuple=True))
        if self.planner is not None:
            self.planner.update()  # the plans the observation shows and the next step's reward pays for

        truncated = (self.t >= self.max_steps)[:, None] & self.exists
        done = truncated.any(1) | (terminated | ~self.exists).all(1)
        self._record(arrived, on_goal, done)
        obs = self.observe()
        info: dict = {"active": self.active, "done": done}
        if bool(done.any()):
            info["episode"] = episode_metrics(self, done)
            if self.auto_reset:
                info["final_obs"] = obs
                info["final_pos"] = self.pos.clone()  # where the finished episodes ended (value learners' state)
                obs = obs.clone()
                self._new_episodes(done)
                obs[done] = self.observe()[done]
                info["active"] = self.active
        return obs, reward, terminated, truncated, info

    def _next_on_path(self) -> torch.Tensor | None:
        """(B, N): the cell a step along the agent's path reaches: the planner's waypoint, or the next cell
        of the shortest path; None where the engine keeps neither."""
        if self.planner is not None:
            return self.planner.waypoint.to(self.device)
        return self.paths.step_target(self.pos) if self.paths is not None else None

    def _write_board(self, moved: torch.Tensor, late_enter: torch.Tensor, new_pos: torch.Tensor) -> None:
        """POGEMA's board after its index-ordered writes: a mover clears its old cell and marks its new
        one; a soft-system agent that entered a cell vacated by a higher index is cleared again by that
        agent's later write; a soft-system agent that stays rewrites its own cell."""
        sink = self.cells
        self.board.scatter_(1, torch.where(moved, self.pos, sink), 0.0)
        self.board.scatter_(1, torch.where(moved & ~late_enter, new_pos, sink), 1.0)
        self.board.scatter_(1, torch.where(self.active & ~moved, self.pos, sink), 1.0)
        self.board[:, sink] = 0.0

    def _record(self, arrived: torch.Tensor, on_goal: torch.Tensor, done: torch.Tensor) -> None:
        first = arrived & (self.arrival_step == 0)
        self.arrival_step = torch.where(first, self.t[:, None], self.arrival_step)
        self.arrivals += arrived.long()
        # Start of the current stay on the goal; like POGEMA's SoC metric, a stay that ends on the
        # episode's last step still counts.
        started = on_goal & (self.on_goal_since == 0)
        since = torch.where(started, self.t[:, None], self.on_goal_since)
        self.on_goal_since = torch.where(on_goal | done[:, None], since, 0)
