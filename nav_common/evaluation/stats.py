"""Aggregates of per-episode rows with seeded percentile-bootstrap 95 % confidence intervals (numpy only)."""
from __future__ import annotations

import numpy as np

METRICS = ("success", "spl", "soft_spl", "distance_to_goal", "path_length", "collisions", "steps")


def bootstrap_ci(values, seed: int = 0, resamples: int = 1000, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean: `resamples` means of n draws with replacement. Seeded, so the same
    values give the same interval. One value gives a zero-width interval at that value."""
    x = np.asarray(values, np.float64)
    if x.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    mean = float(x.mean())  # percentile bounds can miss the mean by a float ulp on constant data
    return min(float(lo), mean), max(float(hi), mean)


def aggregate(rows: list[dict], seed: int = 0, resamples: int = 1000) -> dict:
    """{"episodes": n, metric: mean, metric + "_ci": [lo, hi], ...} for every metric in METRICS."""
    out: dict = {"episodes": len(rows)}
    for m in METRICS:
        v = [float(r[m]) for r in rows]
        out[m] = float(np.mean(v)) if v else float("nan")
        out[m + "_ci"] = list(bootstrap_ci(v, seed, resamples))  # one seed: the same resamples for every metric
    return out
