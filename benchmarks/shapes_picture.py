"""docs/shapes.png: the five families of the unseen-geometry suite (bottleneck-shapes) at L = 10, seed 0,
with each agent's start (circle) and goal (cross). Run from the repository root."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from srmt.tasks.shapes import FAMILIES, passage_cells, shape_episode_steps, shape_layout  # noqa: E402


def main(length: int = 10, out: str = "docs/shapes.png") -> None:
    fig, axes = plt.subplots(1, len(FAMILIES), figsize=(2.3 * len(FAMILIES), 4.6))
    for ax, family in zip(axes, FAMILIES):
        layout = shape_layout(family, length, 0, shape_episode_steps(family, length))
        ax.imshow(layout.obstacles, cmap="Greys", vmin=0, vmax=1.4)
        for i, colour in enumerate(("tab:red", "tab:blue")):
            (r, c), (gr, gc) = layout.starts[i], layout.goals[i, 0]
            ax.plot(c, r, "o", color=colour, ms=8)
            ax.plot(gc, gr, "x", color=colour, ms=9, mew=2.5)
        ax.set_title(f"{family}\nP = {passage_cells(family, length)}, limit {shape_episode_steps(family, length)}",
                     fontsize=9)  # fmt: skip
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"bottleneck-shapes at L = {length} (seed 0): start o, goal x per agent", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
