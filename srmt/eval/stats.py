"""Confidence intervals and the Wilcoxon signed-rank test."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# scipy.stats is imported inside the two functions that use it, not here: it takes seconds to import, and every
# `srmt eval` and sweep run imports this module to write its records before any interval is asked for


def mean_ci(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean and Student-t confidence interval ``(mean, low, high)``; a single value has zero width."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        raise ValueError("values: need at least one value")
    m = float(x.mean())
    if x.size == 1:
        return m, m, m
    from scipy import stats

    half = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))
    return m, m - half, m + half


def bootstrap_ci(
    values: Sequence[float], confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean and percentile-bootstrap interval of the mean."""
    x = np.asarray(values, dtype=float)
    means = np.random.default_rng(seed).choice(x, size=(resamples, x.size)).mean(1)
    lo, hi = np.quantile(means, [0.5 - confidence / 2, 0.5 + confidence / 2])
    return float(x.mean()), float(lo), float(hi)


def wilcoxon(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """Two-sided Wilcoxon signed-rank test of paired samples; pairs with equal values are dropped
    (scipy's ``zero_method='wilcox'``). All pairs equal: no evidence of a difference, p = 1."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"wilcoxon: paired samples differ in size ({x.size} vs {y.size})")
    d = x - y
    if not np.any(d != 0):
        return {"statistic": 0.0, "pvalue": 1.0, "n": 0}
    from scipy import stats

    res = stats.wilcoxon(x, y, zero_method="wilcox")
    return {"statistic": float(res.statistic), "pvalue": float(res.pvalue), "n": int(np.count_nonzero(d))}
