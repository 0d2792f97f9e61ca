"""95 % intervals for the study (pure functions of per-episode values; no files).

- SR of one run (n episodes, k successes): Wilson score interval; SPL of one run: seeded percentile bootstrap.
- Everything a verdict reads is a *hierarchical* bootstrap (`hier_boot`): training seeds are resampled, then
  within each drawn seed the scenes (when `cluster`), then the episodes within each drawn scene. Episodes of one
  scene share the scene's difficulty, and runs of one seed share its network init, so treating all episodes as
  independent draws (`cluster=False` and one seed) understates the uncertainty; the clustered interval is the
  one to read wherever a claim is about scenes. With S seeds the seed-level resampling shrinks the spread by
  (S-1)/S in variance (the plug-in bias of the bootstrap), so the seed deviations are scaled by sqrt(S/(S-1)).
  With 3 seeds (or 3 unseen scenes) a bootstrap can only see 10 distinct multisets: the intervals are honest
  about the spread the runs show, not about the spread they could have shown; `ci_seed_t` (Student t over the
  seed means, 2 df at 3 seeds) is printed beside them as the conservative reading.
- A comparison's bootstrap distribution is kept as 1001 quantiles (`q`), from which the verdicts read one-sided
  bootstrap p-values (`p_le`, `p_ge`) for Holm's correction.
"""
from __future__ import annotations

import math

import numpy as np

from nav_common.evaluation.stats import Z95, bootstrap_ci, wilson  # noqa: F401 (wilson: re-exported)

QUANTILES = np.linspace(0.0, 1.0, 1001)


def bootstrap(x, seed: int = 0, resamples: int = 2000) -> tuple[float, float]:
    """Percentile bootstrap 95 % CI of the mean (seeded: the same values give the same interval)."""
    return bootstrap_ci(x, seed, resamples)


def t_interval(x) -> tuple[float, float] | None:
    """Student-t 95 % CI of the mean of x (None with fewer than 2 values)."""
    x = np.asarray(x, np.float64)
    if x.size < 2:
        return None
    from scipy.stats import t

    half = float(t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()) - half, float(x.mean()) + half


def metric_ci(values, metric: str, seed: int, resamples: int) -> tuple[float, float]:
    v = np.asarray(values, np.float64)
    if metric == "success" and np.all((v == 0) | (v == 1)):
        return wilson(float(v.sum()), v.size)
    return bootstrap(v, seed, resamples)  # SPL, or SR averaged over the last k checkpoints (not 0/1)


# -- the hierarchical bootstrap -------------------------------------------------------------------------------------

Groups = dict  # {seed: {scene: np.ndarray of per-episode values}}


def scene_of(key: str) -> str:
    """Episode keys are 'scene|episode_id' (nav_learner.study.data.episode_keys)."""
    return key.rsplit("|", 1)[0]


def group_by_scene(values: dict[str, float]) -> dict[str, np.ndarray]:
    out: dict[str, list[float]] = {}
    for k, v in values.items():
        out.setdefault(scene_of(k), []).append(float(v))
    return {s: np.asarray(v, np.float64) for s, v in sorted(out.items())}


def _seed_mean(scenes: dict[str, np.ndarray]) -> float:
    return float(np.concatenate(list(scenes.values())).mean())


def _seed_draws(scenes: dict[str, np.ndarray], cluster: bool, rng, b: int) -> np.ndarray:
    """(b,) bootstrap means of one seed's episodes: scenes resampled (cluster), then episodes within each."""
    if not cluster or len(scenes) == 1:
        v = np.concatenate(list(scenes.values()))
        return v[rng.integers(0, v.size, size=(b, v.size))].mean(axis=1)
    names = list(scenes)
    n = np.array([scenes[s].size for s in names], np.float64)
    ep = np.stack([scenes[s][rng.integers(0, scenes[s].size, size=(b, scenes[s].size))].mean(axis=1)
                   for s in names])  # (C, b): each scene's episode-bootstrap means
    pick = rng.integers(0, len(names), size=(b, len(names)))  # (b, C) scenes drawn with replacement
    w = n[pick]
    return (ep[pick, np.arange(b)[:, None]] * w).sum(axis=1) / w.sum(axis=1)


def hier_boot(components: list[tuple[float, dict[int, dict[str, np.ndarray]]]], cluster: bool, seed: int = 0,
              resamples: int = 2000) -> dict | None:
    """The bootstrap of sum_c w_c * mean_c over seeds. components: [(w_c, {seed: {scene: values}})]; usually one
    component (w = 1: a per-episode difference of two arms, or one arm's quantity), two for a difference of leads
    on two splits (their episodes differ, so each is resampled on its own within the same drawn seed).
    -> {mean, ci, q, ci_seed_t, seeds, n, scenes, cluster} or None when no seed has every component."""
    seeds = sorted(set.intersection(*(set(k for k, v in g.items() if v) for _, g in components)))
    if not seeds:
        return None
    rng = np.random.default_rng(seed)
    point = np.array([sum(w * _seed_mean(g[s]) for w, g in components) for s in seeds])
    draws = np.stack([sum(w * _seed_draws(g[s], cluster, rng, resamples) for w, g in components) for s in seeds])
    if len(seeds) > 1:  # resample the seeds too, with the plug-in variance correction sqrt(S / (S - 1))
        pick = rng.integers(0, len(seeds), size=(resamples, len(seeds)))
        boot = draws[pick, np.arange(resamples)[:, None]].mean(axis=1)
        boot = point.mean() + math.sqrt(len(seeds) / (len(seeds) - 1)) * (boot - point.mean())
    else:
        boot = draws[0]
    mean = float(point.mean())
    lo, hi = np.quantile(boot, [0.025, 0.975])
    t = t_interval(point)
    first = components[0][1]
    return {"mean": mean, "ci": [min(float(lo), mean), max(float(hi), mean)],
            "q": [round(float(x), 5) for x in np.quantile(boot, QUANTILES)],
            "ci_seed_t": None if t is None else list(t), "seeds": len(seeds), "seed_means": point.tolist(),
            "n": int(sum(v.size for s in seeds for v in first[s].values())),
            "scenes": len({c for s in seeds for c in first[s]}), "cluster": bool(cluster)}


def p_le(q: list[float], x: float) -> float:
    """Bootstrap P(d <= x) read off the stored quantiles (resolution 0.001)."""
    q = np.asarray(q)
    return float(np.searchsorted(q, x, side="right")) / q.size


def p_ge(q: list[float], x: float) -> float:
    q = np.asarray(q)
    return float(q.size - np.searchsorted(q, x, side="left")) / q.size


def pooled_summary(per_seed: dict[int, dict[str, float]], metric: str, cluster: bool, seed: int = 0,
                   resamples: int = 2000) -> dict:
    """One arm's metric on one split over its seeds: {mean, ci, ci_seed_t, seeds, n, scenes, per_seed}; per_seed
    holds every seed's own mean and episode interval. per_seed: {seed: {episode key: value}}."""
    groups = {s: group_by_scene(v) for s, v in per_seed.items() if v}
    out = hier_boot([(1.0, groups)], cluster, seed, resamples) or {"mean": float("nan"), "ci": [float("nan")] * 2,
                                                                    "seeds": 0, "n": 0}
    out.pop("q", None)
    out["per_seed"] = {str(s): {"mean": float(np.mean(list(v.values()))),
                                "ci": list(metric_ci(list(v.values()), metric, seed, resamples)), "n": len(v)}
                       for s, v in per_seed.items() if v}
    return out
