"""The study's tests, pure: one part of a claim on a bootstrap distribution, Holm's step-down correction, McNemar's
exact test, and the plateau test that says whether an arm has converged.

A part's outcome (d = the comparison's value, [lo, hi] its 95 % interval, m the equivalence margin):
    beats   (d > 0):   holds if lo > 0 and d > m (an effect worth the name); `inside band` if [lo, hi] lies in
                       [-m, m] (shown equivalent: the claimed lead is not there); fails if hi < 0 (reversed)
    close   (d ~ 0):   holds if [lo, hi] lies in [-m, m]; fails if lo > m or hi < -m
    exceeds (d > t):   holds if lo > t; fails if hi < t (a level, e.g. augmented BC's seen SR near 1)
    else inconclusive. The fail side is a test with a bootstrap p-value (two-sided convention: 2 x the one-sided
tail, so p < 0.05 is the 95 % interval's own criterion); within a claim these p-values are Holm-corrected, so a
claim with six parts is not declared broken by one noisy part out of six.
"""
from __future__ import annotations

import math

import numpy as np

from nav_learner.study.stats import p_ge, p_le

HOLDS, FAILS, INCONCLUSIVE, INSIDE_BAND = "holds", "fails", "inconclusive", "inside band"
ALPHA = 0.05


def fail_p(test: str, q: list[float], margin: float, threshold: float = 0.0) -> tuple[float, str]:
    """(p-value of the fail side, the outcome a rejection means)."""
    if test == "beats":
        p_rev = min(1.0, 2 * p_ge(q, 0.0))  # H0 d >= 0 rejected: reversed
        p_eq = min(1.0, 2 * max(p_le(q, -margin), p_ge(q, margin)))  # TOST: inside [-m, m]
        return (p_rev, FAILS) if p_rev <= p_eq else (p_eq, INSIDE_BAND)
    if test == "close":
        return min(1.0, 2 * min(p_le(q, margin), p_ge(q, -margin))), FAILS
    if test == "exceeds":
        return min(1.0, 2 * p_ge(q, threshold)), FAILS
    raise ValueError(f"unknown test {test!r}")


def holds(test: str, mean: float, lo: float, hi: float, margin: float, threshold: float = 0.0) -> bool:
    if test == "beats":
        return lo > 0 and mean > margin
    if test == "close":
        return -margin <= lo and hi <= margin
    if test == "exceeds":
        return lo > threshold
    raise ValueError(f"unknown test {test!r}")


def holm(p: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (step-down, monotone, capped at 1)."""
    order = sorted(range(len(p)), key=lambda i: p[i])
    out, run = [1.0] * len(p), 0.0
    for rank, i in enumerate(order):
        run = max(run, min(1.0, (len(p) - rank) * p[i]))
        out[i] = run
    return out


def judge_parts(parts: list[dict], alpha: float = ALPHA) -> list[str]:
    """parts: [{test, mean, ci, q, margin, threshold}] (None: no data) -> one outcome each, the fail side Holm-
    corrected over the parts that have data."""
    have = [i for i, p in enumerate(parts) if p is not None]
    ps = [fail_p(parts[i]["test"], parts[i]["q"], parts[i]["margin"], parts[i].get("threshold", 0.0)) for i in have]
    adj = holm([p for p, _ in ps])
    out = [INCONCLUSIVE] * len(parts)
    for i, (p, what), a in zip(have, ps, adj):
        d = parts[i]
        d["p_fail"], d["p_fail_holm"] = p, a
        if a < alpha:
            out[i] = what
        elif holds(d["test"], d["mean"], d["ci"][0], d["ci"][1], d["margin"], d.get("threshold", 0.0)):
            out[i] = HOLDS
    return out


def mcnemar(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p-value from the discordant counts (episodes only A solved / only B solved)."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(only_a, n, 0.5).pvalue)


def plateau(x: list[float], y: list[float], k: int, delta: float, half: bool = False, window: int | None = None) -> dict:
    """Has a learning curve (x: env steps or epochs, y: eval SR at each checkpoint) stopped improving?
    Over the last w points the least-squares slope's 95 % t-interval must contain 0, and the last-k mean be within
    delta of the best k-window mean on the curve (the best window, not the best single point: the maximum of
    noisy evaluations is biased upward). w = k, or with `half` the second half of the curve when that is longer:
    over only k noisy points the interval is wide enough to pass a slow rise, and on a rising curve the last window
    is the best one, so neither part would catch it. `window` sets w outright. -> {converged, reason, slope,
    slope_ci, last_k_mean, best_k_mean, k, window}."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    w = window or (max(k, (x.size + 1) // 2) if half else k)
    out = {"k": k, "window": w, "points": int(x.size), "delta": delta}
    if x.size < max(k, w) or min(k, w) < 3:
        return {**out, "converged": False,
                "reason": f"{x.size} evaluations: the test needs the last {max(k, w)} (k >= 3)"}
    xs, ys = x[-w:], y[-w:]
    span = float(xs[-1] - xs[0]) or 1.0
    u = (xs - xs[0]) / span  # slope in SR per test window (the last w points): comparable across arms and budgets
    a, b = np.polyfit(u, ys, 1)
    res = ys - (a * u + b)
    se = math.sqrt(float(res @ res) / (w - 2) / float(((u - u.mean()) ** 2).sum()))
    from scipy.stats import t

    ci = float(t.ppf(0.975, w - 2)) * se
    windows = np.convolve(y, np.ones(k) / k, mode="valid")
    last, best = float(y[-k:].mean()), float(windows.max())
    flat, near = a - ci <= 0 <= a + ci, last >= best - delta
    reason = ("plateau" if flat and near else
              f"still rising (slope {a:+.3f} per window, CI excludes 0)" if not flat and a > 0 else
              f"falling (slope {a:+.3f} per window)" if not flat else
              f"last-{k} mean {last:.3f} more than {delta} below the best window {best:.3f}")
    return {**out, "converged": bool(flat and near), "reason": reason, "slope": float(a),
            "slope_ci": [float(a - ci), float(a + ci)], "last_k_mean": last, "best_k_mean": best}
