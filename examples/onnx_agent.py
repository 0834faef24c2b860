"""Plays pogema episodes with a policy exported by ``srmt export``, with only numpy, onnxruntime and pogema.

    srmt export --checkpoint checkpoints/srmt-sparse.pt --out srmt-sparse.onnx
    python examples/onnx_agent.py srmt-sparse.onnx --length 20

The exported graph is one step of the policy (see ``srmt/integrations/onnx_export.py``): observation,
recurrent state, reset and active masks in; action logits, value and the next state out. This file
computes the observation the policy was trained on from pogema's global grid, feeds the state back
each step and takes the most likely action, which is what ``srmt eval --backend pogema --greedy`` does.

Observations: ``srmt`` (obstacles -1, free 0, +1 on the agent's shortest path to its goal; the agent
board; the other agents' goals) and ``pogema`` (pogema's own). Follower's planner observations need
the planner, which is srmt's: for those, use ``srmt eval``.
"""

from __future__ import annotations

import argparse
import json
from collections import deque

import numpy as np
import onnxruntime as ort
from pogema import GridConfig, pogema_v0

MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # pogema's up, down, left, right: also the path's tie-break order


class OnnxPolicy:
    """An exported srmt policy: ``policy.actions(obs, reset, active)`` for one environment's N agents."""

    def __init__(self, path: str):
        self.session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        self.observation = meta["observation"]
        self.obs_radius = int(meta["obs_radius"])
        self.initial = np.asarray(json.loads(meta["initial_state"]), dtype=np.float32)  # (D,)
        self.state = None

    def actions(self, obs: np.ndarray, reset: np.ndarray, active: np.ndarray) -> np.ndarray:
        """obs (N, C, S, S), reset and active (N,) bool -> greedy actions (N,)."""
        if self.state is None:
            self.state = np.broadcast_to(self.initial, (len(obs), self.initial.size)).copy()
        feed = {"obs": obs[None].astype(np.float32), "state": self.state[None],
                "reset": reset[None], "active": active[None]}  # fmt: skip
        logits, _value, state = self.session.run(None, feed)
        self.state = state[0]
        return logits[0].argmax(-1)


def next_steps(free: np.ndarray, goal: tuple[int, int]) -> dict[tuple[int, int], tuple[int, int]]:
    """BFS from ``goal`` over ``free`` (H, W) bool: for each cell that reaches it, the first neighbour in
    pogema's move order that is one step closer (the goal maps to itself)."""
    H, W = free.shape
    dist = np.full((H, W), -1, dtype=np.int64)
    dist[goal] = 0
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for dr, dc in MOVES:
            q = (r + dr, c + dc)
            if 0 <= q[0] < H and 0 <= q[1] < W and free[q] and dist[q] < 0:
                dist[q] = dist[r, c] + 1
                queue.append(q)
    step = {goal: goal}
    for r, c in zip(*np.nonzero(dist > 0)):
        for dr, dc in MOVES:
            q = (r + dr, c + dc)
            if 0 <= q[0] < H and 0 <= q[1] < W and dist[q] == dist[r, c] - 1:
                step[(int(r), int(c))] = q
                break
    return step


class SrmtObservation:
    """srmt's ``srmt`` observation from pogema's grid (its arrays are padded by the observation radius with
    obstacles, so every window lies inside them). Shortest-path fields are cached per goal."""

    def __init__(self, radius: int):
        self.r = radius
        self.fields: dict[tuple[int, int], dict] = {}

    def __call__(self, grid) -> np.ndarray:
        r, S = self.r, 2 * self.r + 1
        obstacles = np.asarray(grid.obstacles, dtype=bool)
        board = np.asarray(grid.positions, dtype=np.float32)
        positions = [tuple(map(int, p)) for p in grid.positions_xy]
        goals = [tuple(map(int, g)) for g in grid.finishes_xy]
        out = np.zeros((len(positions), 3, S, S), dtype=np.float32)
        for i, ((pr, pc), goal) in enumerate(zip(positions, goals)):
            window = (slice(pr - r, pr + r + 1), slice(pc - r, pc + r + 1))
            out[i, 0] = -obstacles[window].astype(np.float32)
            out[i, 1] = board[window]
            if goal not in self.fields:
                self.fields[goal] = next_steps(~obstacles, goal)
            step, cell = self.fields[goal], (pr, pc)
            out[i, 0, r, r] = 1  # the path starts at the agent's own cell
            for _ in range(S * S - 1):  # followed until it first leaves the window
                nxt = step.get(cell, cell)
                if nxt == cell or abs(nxt[0] - pr) > r or abs(nxt[1] - pc) > r:
                    break
                out[i, 0, nxt[0] - pr + r, nxt[1] - pc + r] = 1
                cell = nxt
            for j, (gr, gc) in enumerate(goals):
                if j != i and abs(gr - pr) <= r and abs(gc - pc) <= r:
                    out[i, 2, gr - pr + r, gc - pc + r] = 1
        return out


def play(path: str, grid_config: GridConfig) -> tuple[list[list[int]], dict]:
    """One greedy episode of ``pogema_v0(grid_config)`` (its ``obs_radius`` replaced by the policy's).
    Returns the actions of every step and pogema's metrics."""
    policy = OnnxPolicy(path)
    if policy.observation not in ("srmt", "pogema"):
        raise SystemExit(f"observation {policy.observation!r}: this example computes srmt and pogema only")
    env = pogema_v0(grid_config=grid_config.copy(update={"obs_radius": policy.obs_radius}))
    observe = SrmtObservation(policy.obs_radius) if policy.observation == "srmt" else None
    obs, infos = env.reset()
    reset, played = True, []
    while True:
        grid = env.unwrapped.grid
        x = observe(grid) if observe else np.stack(obs).astype(np.float32)
        active = np.array([bool(i["is_active"]) for i in infos])
        actions = policy.actions(x, np.full(len(active), reset), active).tolist()
        played.append(actions)
        reset = False
        obs, _, terminated, truncated, infos = env.step(list(actions))  # a copy: pogema may rewrite its argument
        if all(terminated) or all(truncated):
            return played, dict(infos[0].get("metrics", {}))


def bottleneck_config(length: int) -> GridConfig:
    """The paper's two rooms (9 wide, 2 deep) joined by a corridor of ``length`` cells; the two agents
    start in opposite corners and swap rooms."""
    rows = ["." * 9] * 2 + ["####.####"] * length + ["." * 9] * 2
    bottom = length + 3
    return GridConfig(
        map="\n".join(rows), agents_xy=[[0, 0], [bottom, 8]], targets_xy=[[bottom, 8], [0, 0]],
        collision_system="block_both", on_target="finish", max_episode_steps=2 * length + 100,
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("onnx", help="a file written by srmt export")
    parser.add_argument("--length", type=int, default=20, help="the Bottleneck corridor's length")
    args = parser.parse_args()
    played, metrics = play(args.onnx, bottleneck_config(args.length))
    print(f"{len(played)} steps; " + ", ".join(f"{k} {v:g}" for k, v in metrics.items()))


if __name__ == "__main__":
    main()
