"""``srmt analyze-memory``: how the agents' memory vectors relate to how far apart they are (the
paper's appendix): along episodes, the cosine distance between two agents' memories against their
grid (Manhattan) distance, as a plot, with Pearson and Spearman correlations. With more than two
agents (crowded bottlenecks, ``--agents N``) every pair of active agents counts, and the summary also
asks whether memories of agents in the same room cluster: the mean distance of same-room pairs
against pairs in different rooms (or the corridor), with a Mann-Whitney U test."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import stats

from .render import render_episode


def memory_distances(
    policy, lengths, seeds, greedy: bool = False, progress=None, agents: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cosine distance, grid distance, same room) of every pair of agents at every step where both
    are active (memory at step k was computed while acting on frame k)."""
    from ..tasks.crowd import room_rows

    if not getattr(getattr(policy, "core", None), "memory", False):
        raise ValueError("checkpoint: this policy has no memory tokens to analyse (use an srmt or rmt checkpoint)")
    R = room_rows(agents) if agents > 2 else 2
    cos, grid, same = [], [], []
    i, j = np.triu_indices(agents, 1)
    for L in lengths:
        for s in seeds:
            ep = render_episode(policy=policy, length=L, seed=s, greedy=greedy, agents=agents)
            m, p, act = ep.memories, ep.positions[:-1], ep.active[:-1]  # (K, N, D), (K, N, 2), (K, N)
            both = act[:, i] & act[:, j]  # (K, pairs)
            a, b = m[:, i], m[:, j]  # (K, pairs, D)
            cosine = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-12)
            room = np.where(p[..., 0] < R, 0, np.where(p[..., 0] >= R + L, 1, 2))  # top, bottom, corridor
            cos.append((1.0 - cosine)[both])
            grid.append(np.abs(p[:, i] - p[:, j]).sum(-1)[both])
            same.append(((room[:, i] == room[:, j]) & (room[:, i] < 2))[both])
            if progress is not None:
                progress.update(1)
    return np.concatenate(cos), np.concatenate(grid), np.concatenate(same)


def analyze_memory(
    policy,
    out: str | Path,
    lengths=(5, 10, 20, 30),
    seeds=range(10),
    title: str = "",
    progress=None,
    agents: int = 2,
) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cos, grid, same = memory_distances(policy, lengths, seeds, progress=progress, agents=agents)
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
        "agents": agents,
    }
    if agents > 2 and same.any() and (~same).any():
        test = stats.mannwhitneyu(cos[same], cos[~same], alternative="less")
        summary.update(same_room_mean=float(cos[same].mean()), other_mean=float(cos[~same].mean()),
                       same_room_pairs=int(same.sum()), other_pairs=int((~same).sum()),
                       mannwhitney_u=float(test.statistic), mannwhitney_p=float(test.pvalue))  # fmt: skip
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(grid, cos, s=4, alpha=0.25, rasterized=True)  # one point per agent-pair step: a bitmap in the SVG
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
