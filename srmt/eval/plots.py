"""The paper's two figures from evaluation records, as PNG and SVG (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .results import axis_of, summarize, tables  # noqa: E402

METRICS = (("CSR", "higher is better"), ("ISR", "higher is better"), ("SoC", "lower is better"))


def _save(fig, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.png", out / f"{name}.svg"]
    for p in paths:
        fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return paths


def bars_by_reward(records: list[dict], out: str | Path) -> list[Path]:
    """Fig. 2: CSR, ISR and SoC per method, one group of bars per reward, 95% intervals."""
    summary = summarize(records)
    rewards = sorted({k[1] for k in summary})
    methods = sorted({k[0] for k in summary})
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    width = 0.8 / max(1, len(methods))
    for ax, (metric, note) in zip(axes, METRICS):
        for j, method in enumerate(methods):
            xs, ys, errs = [], [], []
            for i, reward in enumerate(rewards):
                row = summary.get((method, reward), {}).get("all")
                if row is None or row[metric] is None:
                    continue
                mean, lo, hi = row[metric]
                xs.append(i + (j - (len(methods) - 1) / 2) * width)
                ys.append(mean)
                errs.append([[mean - lo], [hi - mean]])
            if xs:
                yerr = [[e[0][0] for e in errs], [e[1][0] for e in errs]]
                ax.bar(xs, ys, width, yerr=yerr, capsize=3, label=method)
        ax.set_xticks(range(len(rewards)), [r or "-" for r in rewards], rotation=15)
        if metric != "SoC":
            ax.set_ylim(0, 1.05)
        ax.set_title(f"{metric} ({note})")
    axes[0].legend(fontsize=8)
    fig.suptitle("Bottleneck: scores by reward (mean, 95% interval)")
    fig.tight_layout(rect=(0, 0, 1, 0.93))  # room for the title above the panels' own titles
    return _save(fig, Path(out), "fig2_scores_by_reward")


def generalisation(records: list[dict], out: str | Path) -> list[Path]:
    """Fig. 3: CSR, ISR and SoC against corridor length (log axis), one line and 95% band per method,
    one row per reward."""
    summary = summarize(records)
    crowd = axis_of(records) == "num_agents"
    rows = tables(summary)
    fig, axes = plt.subplots(len(rows), 3, figsize=(13, 3.4 * len(rows)), squeeze=False)
    for row_axes, (reward, methods) in zip(axes, rows):
        for ax, (metric, note) in zip(row_axes, METRICS):
            for key in methods:
                by_length = summary[key]
                Ls = sorted(L for L in by_length if L != "all" and by_length[L][metric] is not None)
                if not Ls:
                    continue
                mean = [by_length[L][metric][0] for L in Ls]
                lo = [by_length[L][metric][1] for L in Ls]
                hi = [by_length[L][metric][2] for L in Ls]
                (line,) = ax.plot(Ls, mean, marker=".", label=key[0])
                ax.fill_between(Ls, lo, hi, alpha=0.2, color=line.get_color())
            ax.set_xscale("linear" if crowd else "log")
            if metric != "SoC":
                ax.set_ylim(-0.03, 1.03)
            ax.set_xlabel("agents" if crowd else "corridor length")
            ax.set_title(f"{metric} ({note}), reward {reward or '-'}")
        row_axes[0].legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, Path(out), "crowd_scores_by_agents" if crowd else "fig3_generalisation")
