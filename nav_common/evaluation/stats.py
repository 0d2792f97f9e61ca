"""Aggregates of per-episode rows with 95 % confidence intervals (numpy only): the Wilson score interval for the
success rate (a proportion: 0/4 gives [0, 0.49], not the bootstrap's [0, 0]), seeded percentile-bootstrap
intervals of the mean for every other metric."""
from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson(k: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (never outside [0, 1]; not zero-width at k = 0 or n)."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, min(p, mid - half)), min(1.0, max(p, mid + half))  # float: keep p inside at k = 0 or n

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
        if m == "success":  # a proportion: Wilson (as nav-study does); the bootstrap collapses at 0/n and n/n
            out[m + "_ci"] = list(wilson(sum(v), len(v)))
        else:
            out[m + "_ci"] = list(bootstrap_ci(v, seed, resamples))  # one seed: the same resamples for every metric
    return out
