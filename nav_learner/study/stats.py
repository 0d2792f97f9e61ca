"""95 % confidence intervals for the study: over episodes and over seeds, and for paired differences of arms.

- SR of one run (n episodes, k successes): Wilson score interval (exact enough at n ~ 50-1000, never outside [0, 1]).
- SPL of one run: seeded percentile bootstrap of the mean over episodes.
- Pooled over seeds: the mean of the seed means; `ci_seeds` is the Student-t interval over the seed means
  (needs >= 2 seeds, else None); `ci_episodes` the episode interval of all seeds' episodes together (Wilson for
  SR, bootstrap for SPL). `ci` is their union (the conservative one the tables show).
- A difference between two arms (or a quantity of one arm, like SR - SPL) is computed per episode, pairing the
  two arms' runs of the same seed on the same episodes (matched by scene and episode id, so a 1-scene arm pairs
  with the 4-scene arm on its scene's episodes). `ci_episodes`: bootstrap over episodes of the per-episode value
  averaged over seeds; `ci_seeds`: t interval over the per-seed means (>= 2 seeds). `ci`: their union.
"""
from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054


def wilson(k: float, n: int, z: float = Z95) -> tuple[float, float]:
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, min(p, mid - half)), min(1.0, max(p, mid + half))  # float: keep p inside at k = 0 or n


def bootstrap(x, seed: int = 0, resamples: int = 2000) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean (seeded: the same values give the same interval)."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    m = float(x.mean())
    return min(float(lo), m), max(float(hi), m)


def t_interval(x) -> tuple[float, float] | None:
    """Student-t 95 % CI of the mean of x (None with fewer than 2 values)."""
    x = np.asarray(x, np.float64)
    if x.size < 2:
        return None
    from scipy.stats import t

    half = float(t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()) - half, float(x.mean()) + half


def union(a, b) -> list[float]:
    if b is None:
        return list(a)
    return [min(a[0], b[0]), max(a[1], b[1])]


def metric_ci(values, metric: str, seed: int, resamples: int) -> tuple[float, float]:
    if metric == "success":
        v = np.asarray(values, np.float64)
        return wilson(float(v.sum()), v.size)
    return bootstrap(values, seed, resamples)


def run_summary(rows: list[dict], seed: int = 0, resamples: int = 2000) -> dict:
    """{metric: {mean, ci, n}} for success and spl of one run's per-episode rows."""
    out = {}
    for m in ("success", "spl"):
        v = [float(r[m]) for r in rows]
        out[m] = {"mean": float(np.mean(v)) if v else float("nan"), "ci": list(metric_ci(v, m, seed, resamples)),
                  "n": len(v)}
    return out


def pooled_summary(per_seed: dict[int, list[dict]], seed: int = 0, resamples: int = 2000) -> dict:
    """{metric: {mean, ci, ci_seeds, ci_episodes, seeds, n}} over the seeds' runs of one arm on one split."""
    out = {}
    for m in ("success", "spl"):
        means = [float(np.mean([r[m] for r in rows])) for rows in per_seed.values() if rows]
        every = [float(r[m]) for rows in per_seed.values() for r in rows]
        ci_ep = list(metric_ci(every, m, seed, resamples))
        ci_s = t_interval(means)
        out[m] = {"mean": float(np.mean(means)) if means else float("nan"), "ci": union(ci_ep, ci_s),
                  "ci_seeds": None if ci_s is None else list(ci_s), "ci_episodes": ci_ep, "seeds": len(means),
                  "n": len(every)}
    return out


def episode_value(kind: str, a: dict, b: dict | None) -> float:
    """The per-episode quantity of a comparison: a - b in success or spl; `gap` (a's SR - SPL minus b's, or a's
    alone when b is None); `adv_sr_minus_spl` ((a - b) in SR minus (a - b) in SPL)."""
    if kind in ("success", "spl"):
        return float(a[kind]) - (float(b[kind]) if b is not None else 0.0)
    ga = float(a["success"]) - float(a["spl"])
    if kind == "gap":
        return ga - ((float(b["success"]) - float(b["spl"])) if b is not None else 0.0)
    if kind == "adv_sr_minus_spl":
        return ga - (float(b["success"]) - float(b["spl"]))
    raise ValueError(f"unknown comparison {kind!r}")


def paired_diff(a: dict[int, dict[str, dict]], b: dict[int, dict[str, dict]] | None, kind: str, seed: int = 0,
                resamples: int = 2000) -> dict | None:
    """a, b: {seed: {episode key: row}} of two arms on one split (b None: a quantity of arm a alone).
    -> {mean, ci, ci_seeds, ci_episodes, seeds, n} or None when no seed/episode pairs up."""
    per_key: dict[str, list[float]] = {}
    seed_means = []
    for s, rows_a in sorted(a.items()):
        rows_b = None if b is None else b.get(s)
        if b is not None and not rows_b:
            continue
        keys = [k for k in rows_a if rows_b is None or k in rows_b]
        if not keys:
            continue
        vals = [episode_value(kind, rows_a[k], None if rows_b is None else rows_b[k]) for k in keys]
        seed_means.append(float(np.mean(vals)))
        for k, v in zip(keys, vals):
            per_key.setdefault(k, []).append(v)
    if not per_key:
        return None
    ep = [float(np.mean(v)) for v in per_key.values()]
    ci_ep = list(bootstrap(ep, seed, resamples))
    ci_s = t_interval(seed_means)
    return {"mean": float(np.mean(seed_means)), "ci": union(ci_ep, ci_s), "ci_seeds": None if ci_s is None else
            list(ci_s), "ci_episodes": ci_ep, "seeds": len(seed_means), "n": len(ep)}
