"""docs/authors_curves.png: success (CSR) against agent-steps on the sparse Bottleneck, one panel per core:
the authors' trainer (their own running mean over its latest training episodes, from
docs/results/authors/curves/) beside our trainer's runs on the same cells (the sweeps' training-map
evaluations, from each sweep's summary/). The two curves measure different episodes (theirs: the fixed
training instances it plays; ours: the evaluation maps), so the figure compares when each learns, not
its level. Run from the repository root; reads only committed files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RESULTS = Path("docs/results")
CORES = ("srmt", "rmt", "empty")
# Our regimes on the same cells, each one colour: (sweep folder, regime, label).
OURS = (
    ("authors-net-ours", "authors-net-ours", "ours: their network, our settings"),
    ("authors-net", "authors-net", "ours: their network, first paper translation"),
    ("authors-net-sf", "authors-net-sf+their-instances", "ours: their network, their iteration + instances"),
    ("paper-sf", "paper-sf+their-instances", "ours: our network, their iteration + instances"),
)
COLOURS = ("tab:green", "tab:red", "tab:orange", "tab:blue")


def their_curve(core: str, seed: int) -> tuple[list[float], list[float]] | None:
    path = RESULTS / "authors" / "curves" / f"authors-sparse-{core}-s{seed}.csv"
    if not path.exists():
        return None
    rows = list(csv.DictReader(path.open()))
    return [int(r["agent_steps"]) / 1e6 for r in rows], [float(r["CSR"]) for r in rows]


def our_curve(folder: str, regime: str, core: str, seed: int) -> tuple[list[float], list[float]] | None:
    path = RESULTS / folder / "summary" / f"{regime}-sparse-{core}-s{seed}.json"
    if not path.exists():
        return None
    curve = json.loads(path.read_text()).get("train_map_curve")
    if not curve or "CSR" not in curve:
        return None
    return [s / 1e6 for s in curve["agent_steps"]], curve["CSR"]


def main(out: str = "docs/authors_curves.png") -> None:
    fig, axes = plt.subplots(1, len(CORES), figsize=(4.2 * len(CORES), 3.6), sharey=True)
    for ax, core in zip(axes, CORES):
        for (folder, regime, label), colour in zip(OURS, COLOURS):
            for seed in (1, 2, 3):
                curve = our_curve(folder, regime, core, seed)
                if curve is not None:
                    ax.plot(*curve, color=colour, lw=1, alpha=0.8, label=label)  # the legend keeps one per label
        for seed, style in zip((1, 2, 3), ("-", "--", ":")):
            curve = their_curve(core, seed)
            if curve is not None:
                ax.plot(*curve, color="black", lw=2, ls=style, label=f"authors' trainer, seed {seed}")
        ax.set_title(core.upper() if core != "empty" else "Empty", fontsize=10)
        ax.set_xlabel("agent-steps (millions)")
        ax.set_xlim(0, 20.5)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("CSR on training episodes")
    handles = {h.get_label(): h for ax in axes for h in ax.get_lines() if not h.get_label().startswith("_")}
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("Sparse Bottleneck: the authors' trainer and ours on the same cells", fontsize=10)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.savefig(out, dpi=80)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
