"""``srmt analyze-memory``: how the two agents' memory vectors relate to how far apart they are (the
paper's appendix): along episodes, the cosine distance between the agents' memories against their
grid (Manhattan) distance, as a plot, with Pearson and Spearman correlations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import stats

from .render import render_episode


def memory_distances(policy, lengths, seeds, greedy: bool = False, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """(cosine distance, grid distance) of agents 0 and 1 at every step where both are active."""
    if not getattr(policy.core, "memory", False):
        raise ValueError(f"checkpoint: core {policy.cfg.core!r} has no memory to analyse (use srmt or rmt)")
    cos, grid = [], []
    for L in lengths:
        for s in seeds:
            ep = render_episode(policy=policy, length=L, seed=s, greedy=greedy)
            both = ep.active[:-1].all(1)  # memory at step k was computed while acting on frame k
            m = ep.memories[both]  # (K, 2, D)
            p = ep.positions[:-1][both]  # (K, 2, 2)
            a, b = m[:, 0], m[:, 1]
            cosine = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
            cos.append(1.0 - cosine)
            grid.append(np.abs(p[:, 0] - p[:, 1]).sum(1))
            if progress is not None:
                progress.update(1)
    return np.concatenate(cos), np.concatenate(grid)


def analyze_memory(
    policy, out: str | Path, lengths=(5, 10, 20, 30), seeds=range(10), title: str = "", progress=None
) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cos, grid = memory_distances(policy, lengths, seeds, progress=progress)
    if len(cos) < 3:
        raise ValueError("analyze-memory: fewer than 3 steps with both agents active; nothing to correlate")
    pearson = stats.pearsonr(grid, cos)
    spearman = stats.spearmanr(grid, cos)
    summary = {
        "steps": int(len(cos)),
        "pearson_r": float(pearson.statistic),
        "pearson_p": float(pearson.pvalue),
        "spearman_rho": float(spearman.statistic),
        "spearman_p": float(spearman.pvalue),
        "lengths": list(lengths),
        "seeds": list(seeds),
    }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(grid, cos, s=4, alpha=0.25)
    ds = np.unique(grid)
    ax.plot(ds, [cos[grid == d].mean() for d in ds], color="black", label="mean per distance")
    ax.set_xlabel("grid distance between the agents (cells)")
    ax.set_ylabel("cosine distance of their memories")
    ax.set_title(f"{title} Pearson r={summary['pearson_r']:.2f}, Spearman rho={summary['spearman_rho']:.2f}")
    ax.legend()
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(out / f"memory_vs_distance.{ext}", dpi=120)
    plt.close(fig)
    (out / "memory_vs_distance.json").write_text(json.dumps(summary, indent=2))
    return summary
