"""The paper's two figures from evaluation records, as PNG and SVG (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import EngFormatter  # noqa: E402

from .results import axis_of, summarize, tables  # noqa: E402

METRICS = (("CSR", "higher is better"), ("ISR", "higher is better"), ("SoC", "lower is better"))
UNTRAINED = "scripted"  # the group of records without a training reward: the scripted floors
# A t interval over 2-3 seeds can pass a metric's range; the bars' whiskers stop at its ends.
RANGES = {"CSR": (0.0, 1.0), "ISR": (0.0, 1.0), "SoC": (0.0, float("inf"))}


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
                lo, hi = max(lo, RANGES[metric][0]), min(hi, RANGES[metric][1])
                xs.append(i + (j - (len(methods) - 1) / 2) * width)
                ys.append(mean)
                errs.append([[mean - lo], [hi - mean]])
            if xs:
                yerr = [[e[0][0] for e in errs], [e[1][0] for e in errs]]
                ax.bar(xs, ys, width, yerr=yerr, capsize=3, label=method)
        ax.set_xticks(range(len(rewards)), [r or UNTRAINED for r in rewards], rotation=15)
        if metric != "SoC":
            ax.set_ylim(0, 1.05)
        ax.set_title(f"{metric} ({note})")
    axes[-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # beside the bars, not on them
    fig.suptitle("Bottleneck: scores by reward (mean, 95% interval over training seeds, cut at the metric's range)")
    fig.tight_layout(rect=(0, 0, 1, 0.93))  # room for the title above the panels' own titles
    return _save(fig, Path(out), "fig2_scores_by_reward")


def generalisation(records: list[dict], out: str | Path) -> list[Path]:
    """Fig. 3: CSR, ISR and SoC against corridor length (log axis), one line and 95% band per method,
    one row per reward."""
    summary = summarize(records)
    axis = axis_of(records)
    crowd, shapes = axis == "num_agents", axis == "family"
    families = sorted({r["env_grid_search"]["family"] for r in records}) if shapes else []
    rows = tables(summary)
    fig, axes = plt.subplots(len(rows), 3, figsize=(13, 3.4 * len(rows)), squeeze=False)
    for row_axes, (reward, methods) in zip(axes, rows):
        for ax, (metric, note) in zip(row_axes, METRICS):
            for i, key in enumerate(methods):
                by_length = summary[key]
                Ls = sorted(L for L in by_length if L != "all" and by_length[L][metric] is not None)
                if not Ls:
                    continue
                mean = np.array([by_length[L][metric][0] for L in Ls])
                lo = np.array([by_length[L][metric][1] for L in Ls])
                hi = np.array([by_length[L][metric][2] for L in Ls])
                if shapes:  # families are categories: a point and interval per family, methods side by side
                    x = np.array([families.index(f) for f in Ls]) + 0.8 * (i + 0.5) / len(methods) - 0.4
                    ax.errorbar(x, mean, yerr=[mean - lo, hi - mean], fmt="o", ms=4, capsize=2, label=key[0])
                    continue
                (line,) = ax.plot(Ls, mean, marker=".", label=key[0])
                ax.fill_between(Ls, lo, hi, alpha=0.2, color=line.get_color())
            if shapes:
                ax.set_xticks(range(len(families)), families)
            else:
                ax.set_xscale("linear" if crowd else "log")
            if metric != "SoC":
                ax.set_ylim(-0.03, 1.03)
            ax.set_xlabel("agents" if crowd else "family" if shapes else "corridor length")
            ax.set_title(f"{metric} ({note}), " + (f"reward {reward}" if reward else UNTRAINED))
        row_axes[0].legend(fontsize=8)
    fig.tight_layout()
    name = "crowd_scores_by_agents" if crowd else "shapes_scores_by_family" if shapes else "fig3_generalisation"
    return _save(fig, Path(out), name)


EVALUATED = ("CSR", "ISR", "throughput")  # the curves' evaluated metrics; entropy and lr come from training


def run_curves(
    summaries: list[dict], metric: str
) -> tuple[dict[tuple[str, str], list[tuple[list[int], list[float]]]], dict[str, str]]:
    """Per (reward, method), each run's training-map ``metric`` as (agent-steps, values), a missing value
    (JSON null) as NaN; and per fine-tuning method, the method it starts from. A fine-tuning run (its
    summary's ``starts_from``) whose starting run is among ``summaries`` is placed after it: its
    agent-steps count from the end of the starting run's, so the imitation that labelled the first
    samples and the PPO that followed read along one axis."""
    by_name = {s["name"]: s for s in summaries if "name" in s}
    curves: dict[tuple[str, str], list[tuple[list[int], list[float]]]] = {}
    parent: dict[str, str] = {}
    for s in summaries:
        start = by_name.get(s.get("starts_from", ""))
        if start is not None:
            parent[s["algorithm"]] = start["algorithm"]
        curve = s.get("train_map_curve", {})
        if not curve.get(metric):
            continue
        offset = start.get("agent_steps", 0) if start is not None else 0
        steps = [offset + a for a in curve["agent_steps"]]
        values = [np.nan if v is None else v for v in curve[metric]]
        curves.setdefault((s["reward"], s["algorithm"]), []).append((steps, values))
    return curves, parent


def learning_curves(summaries: list[dict], out: str | Path, metric: str = "CSR") -> list[Path]:
    """Training-map ``metric`` against agent-steps from sweep summaries (their ``train_map_curve``):
    one panel per reward, per method a thin line for every seed and a thick one for the mean over the
    seeds, straight between evaluations (``run_curves``: a fine-tuning run after the run it starts from).
    A run that stopped early keeps its last value to the end of its method's longest run (the
    early-stopping rule ends a run only once it is solved), so the mean is over the same seeds at every
    step."""
    import warnings

    curves, parent = run_curves(summaries, metric)  # parent: a fine-tuning method drawn in its start's colour
    if not curves:
        raise ValueError(f"curves: no summary holds a training-map {metric} curve")
    rewards = sorted({reward for reward, _ in curves})
    below = max(sum(r == reward for r, _ in curves) for reward in rewards) > 4  # the legend, where it hides nothing
    fig, axes = plt.subplots(1, len(rewards), figsize=(5.2 * len(rewards), 5.4 if below else 3.6), squeeze=False)
    first = min(steps[0] for runs in curves.values() for steps, _ in runs)
    end = max(steps[-1] for runs in curves.values() for steps, _ in runs)
    grid = np.linspace(first, end, 200)
    for ax, reward in zip(axes[0], rewards):
        colours: dict[str, str] = {}
        methods = sorted((m for r, m in curves if r == reward), key=lambda m: (m in parent, m))  # parents first
        for method in methods:
            runs = curves[(reward, method)]
            # straight between evaluations, a gap before a run's first one, its last value held after its end
            # up to the end of this method's longest run (not across a fine-tuning run that follows it)
            method_end = max(steps[-1] for steps, _ in runs)
            held = [np.where((grid < steps[0]) | (grid > method_end), np.nan, np.interp(grid, steps, values))
                    for steps, values in runs]  # fmt: skip
            with warnings.catch_warnings():  # steps before any seed's first evaluation: a gap, not a warning
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(held, axis=0)
            style = dict(color=colours[parent[method]], ls="--") if colours.get(parent.get(method)) else {}
            (line,) = ax.plot(grid, mean, lw=2, label=f"{method} ({len(runs)})", **style)
            colours[method] = line.get_color()
            for h in held:
                ax.plot(grid, h, lw=0.6, alpha=0.35, color=line.get_color(), ls=style.get("ls", "-"))
        ax.set_title(f"reward {reward}")
        ax.set_xlabel("agent-steps (fine-tuning after the run it starts from)" if parent else "agent-steps")
        ax.xaxis.set_major_formatter(EngFormatter())  # 2M, not 0.2 with "1e7" at the corner
        if metric in ("CSR", "ISR"):
            ax.set_ylim(-0.03, 1.03)
        if metric == "lr":
            ax.set_yscale("log")
        ax.set_ylabel(f"training-map {metric}" if metric in EVALUATED else f"{metric} (training)")
        if below:
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)
        else:
            ax.legend(fontsize=7)
    what = f"Training-map {metric}" if metric in EVALUATED else f"Policy {metric}"
    fig.suptitle(f"{what} during training, at each training-map evaluation (thin lines: seeds)")
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    return _save(fig, Path(out), f"learning_curves_{metric}")
