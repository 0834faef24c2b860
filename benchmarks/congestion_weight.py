"""`srmt eval` with another weight on the Follower planner's congestion cost (docs/RESULTS.md, "GRU-follower",
(8)): entering a cell costs its static penalty plus W x the times the agent has seen another agent on it
(Follower's planner: W = 1). Only what the policy is shown changes; the policy is the one it was trained as.

    python benchmarks/congestion_weight.py W EVAL-ARGS...
    python benchmarks/congestion_weight.py 1.5 --checkpoint P.pt --suite lifelong-mazes-train --maps 128-159 \\
        --agents 64 --algorithm GRU-c1.5 --out c1.5.json.gz

The records name the weight only through ``--algorithm``; they do not carry it otherwise.
"""

from __future__ import annotations

import sys

from srmt.cli import main
from srmt.envs import observe


def run(argv: list[str]) -> int:
    if not argv:
        print("usage: congestion_weight.py W EVAL-ARGS...", file=sys.stderr)
        return 2
    try:
        weight = float(argv[0])
    except ValueError:
        print(f"weight: not a number: {argv[0]!r}", file=sys.stderr)
        return 2
    if weight < 0:
        print(f"weight: must be 0 or more, got {weight}", file=sys.stderr)
        return 2
    for planner in observe.PLANNED.values():
        if planner["dynamic_cost"]:  # the observations whose planner counts the agents seen
            planner["dynamic_cost"] = weight
    return main(["eval", *argv[1:]])


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
