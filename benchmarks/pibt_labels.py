"""How much of PIBT's decision one agent's view holds: the ceiling of imitating it step by step.

PIBT drives rounds of the imitation preset's training (16 training mazes x 64 agents, 128 steps, fresh
starts); every active agent-step not on its goal is labelled with PIBT's action. Printed:
- what the labels are: moves that shorten the agent's distance to its goal, stays, moves away;
- how often the first shortest-path step (the cell order stay, up, down, left, right) is PIBT's action,
  and how often PIBT moved closer where two neighbouring cells were as close (a random draw of its own);
- the held-out accuracy of a feed-forward classifier (the Empty core at the lifelong size) trained on
  the labels for several epochs: what one step's observation can predict, for an observation.
With ``--priorities`` the observation gains a channel that PIBT's decision rests on but no agent sees:
at each other agent's cell in the window, +1 where its PIBT priority is above the observing agent's and
-1 where below. The gain in held-out accuracy is what a channel carrying priorities (a message, SRMT's
shared memory) could add to imitation; what stays missing lies beyond the window (chains of pushes).

    python benchmarks/pibt_labels.py [--observation follower-plain] [--rounds 5] [--epochs 8] [--priorities]
        [--expert pibt-ordered]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch
from torch.nn import functional as F

from srmt.config import preset
from srmt.envs.observe import observation_channels
from srmt.models.config import MODEL_SIZES
from srmt.models.policy import ActorCritic
from srmt.scripted import PIBT
from srmt.tasks import make_train_env, task_radius


def priority_channel(env, priority: np.ndarray, radius: int) -> torch.Tensor:
    """(B, N, 1, S, S): at each other agent's cell of an agent's window the sign of its priority minus the
    agent's own (PIBT's priorities, ``priority`` (B, N)); 0 elsewhere and at the centre."""
    W, side = env.W, 2 * radius + 1
    rows = torch.arange(-radius, radius + 1)
    offsets = (rows[:, None] * W + rows[None, :]).reshape(-1)  # (S*S,) row-major, as the window's
    pos = env.pos.cpu()
    board = torch.full((env.B, env.cells), float("nan"))
    own = torch.from_numpy(priority).float()  # (B, N)
    board.scatter_(1, pos, own)
    seen = board.gather(1, (pos[..., None] + offsets).reshape(env.B, -1)).reshape(env.B, env.N, -1)
    sign = torch.sign(seen - own[..., None]).nan_to_num(0.0)
    return sign.reshape(env.B, env.N, 1, side, side)


def labelled_rounds(cfg, rounds: int, priorities: bool = False,
                    random_ties: bool = True) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:  # fmt: skip
    env = make_train_env(cfg)
    W = env.W
    steps = (0, -W, W, -1, 1)
    xs, ys = [], []
    # closer_tied: a move closer where another neighbouring cell is as close: PIBT drew between them
    counts = dict(labels=0, closer=0, stay=0, away=0, first_shortest_step=0, closer_tied=0)
    for r in range(rounds):
        obs, _ = env.reset(seed=1000 + r)
        expert = PIBT(env, torch.arange(env.B) + 100 * r, random_ties=random_ties)
        for _ in range(cfg.rollout):
            label = expert.actions()
            pos, goal, active = env.pos.numpy(), env.goal.numpy(), env.active.numpy()
            b, n = np.nonzero(active & (pos != goal))
            fields = expert.distances.get(b, goal[b, n])
            for e, i, field in zip(b, n, fields):
                here, a = field[pos[e, i]], int(label[e, i])
                closer = [m for m in range(1, 5) if field[pos[e, i] + steps[m]] == here - 1]
                first = closer[0]
                counts["labels"] += 1
                counts["first_shortest_step"] += a == first
                after = field[pos[e, i] + steps[a]]
                counts["closer" if after < here else "stay" if a == 0 else "away"] += 1
                counts["closer_tied"] += after < here and len(closer) > 1
            keep = torch.from_numpy(active & (pos != goal))
            if priorities:  # obs (B, N, C, S, S) -> (B, N, C + 1, S, S)
                obs = torch.cat([obs, priority_channel(env, expert.priority, obs.shape[-1] // 2)], dim=2)
            xs.append(obs[keep].clone())
            ys.append(label[keep].clone())
            obs, *_ = env.step(label)
    total = counts.pop("labels")
    return torch.cat(xs), torch.cat(ys), {k: v / total for k, v in counts.items()} | {"labels": total}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--observation", default="follower-plain")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--priorities", action="store_true", help="add the neighbours' PIBT priority channel")
    parser.add_argument(
        "--expert", default="pibt", choices=["pibt", "pibt-ordered"], help="pibt-ordered: ties not drawn"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    obs_name = args.observation
    radius = task_radius("lifelong-mazes", obs_name)
    model = replace(MODEL_SIZES["lifelong"], core="empty", observation=obs_name,
                    obs_channels=observation_channels(obs_name) + args.priorities, obs_radius=radius)  # fmt: skip
    cfg = replace(preset("imitation-lifelong-mazes"), model=model)
    start = time.time()
    x, y, shares = labelled_rounds(cfg, args.rounds, args.priorities, args.expert == "pibt")
    print(f"{shares.pop('labels'):,} labels in {time.time() - start:.0f} s: "
          + ", ".join(f"{k} {v:.3f}" for k, v in shares.items()))  # fmt: skip
    held = len(y) // 5  # the last round's share: held out
    policy = ActorCritic(model)
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def logits(batch: torch.Tensor) -> torch.Tensor:
        return policy.actor(policy.encoder(batch[None]))[0]

    def accuracy(xs: torch.Tensor, ys: torch.Tensor) -> float:
        with torch.no_grad():
            guess = torch.cat([logits(xs[i : i + 8192]).argmax(-1) for i in range(0, len(ys), 8192)])
        return float((guess == ys).float().mean())

    for epoch in range(args.epochs):
        for idx in torch.randperm(len(y) - held).split(1024):
            loss = F.cross_entropy(logits(x[idx]), y[idx])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        print(f"epoch {epoch}: train accuracy {accuracy(x[:50_000], y[:50_000]):.3f}, "
              f"held-out {accuracy(x[-held:], y[-held:]):.3f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
