"""The paper's mechanism, measured where the rows allow (reported, not judged):

- who succeeds where: per split, the episodes only PPO solved vs only BC solved (each seed's final checkpoint,
  one 0/1 per episode), with McNemar's exact test per seed and on the counts summed over seeds. The paper's story
  (PPO stitches paths BC cannot imitate) predicts many PPO-only episodes and few BC-only ones off the seen pairs.
- unseen-pair success by distance to the nearest training pair: d = min over the arm's training pairs in the same
  scene of |s0 - s0'| + |g - g'| (horizontal metres); SR per distance tercile. Imitation should fall off with d
  faster than stitching does.
- coverage (nav_learner.study.coverage): how much of each successful unseen-pair path of the final checkpoint is
  made of fragments of the arm's own training rollouts vs of the expert's paths on its training pairs (and, for the
  BC arms, of the expert's paths). Stitching predicts PPO's paths are covered by its own rollouts' fragments more
  than by the expert's, in several fragments.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nav_learner.study import coverage, inference
from nav_learner.study.data import episodes_of

# bc_hindsight: same train pairs as ppo; if relabelling gives BC PPO's stitching, its PPO-only count should shrink
PAIRS = (("ppo", "bc"), ("ppo", "bc_aug"), ("ppo_1scene", "bc_1scene"), ("ppo", "bc_hindsight"))


def _binary(row: dict) -> int:
    return int(round(float(row.get("last_success", row["success"]))))


def contingency(rows: dict, a: str, b: str, split: str) -> dict | None:
    per_seed, tot = {}, np.zeros(4, int)
    for seed, ra in rows.get(a, {}).items():
        rb = rows.get(b, {}).get(seed, {}).get(split)
        if not rb:
            continue
        c = np.zeros(4, int)  # both, only a, only b, neither
        for k, r in ra.get(split, {}).items():
            if k in rb:
                x, y = _binary(r), _binary(rb[k])
                c[0 if x and y else 1 if x else 2 if y else 3] += 1
        per_seed[str(seed)] = {"both": int(c[0]), f"only_{a}": int(c[1]), f"only_{b}": int(c[2]),
                               "neither": int(c[3]), "mcnemar_p": inference.mcnemar(int(c[1]), int(c[2]))}
        tot += c
    if not per_seed:
        return None
    return {"per_seed": per_seed, "total": {"both": int(tot[0]), f"only_{a}": int(tot[1]), f"only_{b}": int(tot[2]),
                                            "neither": int(tot[3])},
            "mcnemar_p_summed": inference.mcnemar(int(tot[1]), int(tot[2]))}


def nearest_train_distance(view: Path, split: str = "unseen_pairs") -> dict[str, float]:
    """{episode key: distance in (s0, g) space to the nearest training pair of the same scene}."""

    train: dict[str, np.ndarray] = {}
    for e in episodes_of(view, "train"):
        train.setdefault(e.scene_id, []).append([e.start_position[0], e.start_position[2], e.goal_position[0],
                                                 e.goal_position[2]])
    train = {s: np.asarray(v, np.float64) for s, v in train.items()}
    out = {}
    for e in episodes_of(view, split):
        t = train.get(e.scene_id)
        if t is None:
            continue
        q = np.array([e.start_position[0], e.start_position[2], e.goal_position[0], e.goal_position[2]])
        d = np.hypot(t[:, 0] - q[0], t[:, 1] - q[1]) + np.hypot(t[:, 2] - q[2], t[:, 3] - q[3])
        out[f"{e.scene_id}|{e.episode_id}"] = float(d.min())
    return out


def by_distance(rows: dict, views: dict, arms=("ppo", "bc", "bc_aug"), bins: int = 3) -> dict | None:
    """SR of each arm on unseen pairs per tercile of the distance to its nearest training pair (pooled seeds)."""
    pts: dict[str, list[tuple[float, float]]] = {}
    for arm in arms:
        for seed, by in rows.get(arm, {}).items():
            view = views.get(arm, {}).get(seed)
            if view is None:
                continue
            dist = nearest_train_distance(view)
            pts.setdefault(arm, []).extend((dist[k], float(r["success"])) for k, r in by.get("unseen_pairs", {}).items()
                                           if k in dist)
    if not pts:
        return None
    every = np.concatenate([[d for d, _ in v] for v in pts.values()])
    edges = np.quantile(every, np.linspace(0, 1, bins + 1)).tolist()
    out = {"edges_m": edges, "arms": {}}
    for arm, v in pts.items():
        d, s = np.array([x for x, _ in v]), np.array([y for _, y in v])
        idx = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, bins - 1)
        out["arms"][arm] = [{"sr": float(s[idx == i].mean()) if (idx == i).any() else None, "n": int((idx == i).sum())}
                            for i in range(bins)]
    return out


def analyses(rows: dict, views: dict, done: dict | None = None) -> dict:
    """done: {arm: {seed: done.json record}} (the coverage analysis reads the runs' recorded paths)."""
    out = {"contingency": {}}
    for a, b in PAIRS:
        for split in ("seen_pairs", "unseen_pairs", "unseen_scenes"):
            c = contingency(rows, a, b, split)
            if c is not None:
                out["contingency"][f"{a}-{b}@{split}"] = c
    try:
        out["distance"] = by_distance(rows, views)
    except (OSError, ValueError, KeyError) as e:  # a view folder gone (rows from elsewhere): say so, keep the rest
        out["distance"] = {"error": str(e)}
    try:
        out["coverage"] = coverage.analyse(done or {})
    except (OSError, ValueError, KeyError) as e:  # a run or view folder gone: say so, keep the rest
        out["coverage"] = {"error": f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"}
    return out
