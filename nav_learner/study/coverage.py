"""The paper's mechanism, measured on paths: how much of each successful unseen-pair path of an arm's final
checkpoint is made of fragments of library trajectories of the same scene.

A path is compressed to its positions after moves (consecutive repeats dropped: turns and collisions do not move
the agent), then decomposed greedily from its start: at point i, the longest stretch i..i+L-1 that follows ONE
library trajectory point for point (|path[i+k] - lib[j+k]| <= radius for k < L, j..j+L-1 contiguous in that
trajectory, forward along it; `reverse` also lets it run backwards) is a fragment when L >= min_points, and the
walk jumps past it; otherwise point i is uncovered and the walk moves one point on. Per path: coverage = share of
its points inside fragments, fragments = their number, longest = the longest one-trajectory stretch anywhere in the
path (points, any length). The longest match at every point comes from one backward dynamic programme over the
candidate library points within the radius (a cKDTree ball query): L(i, j) = 1 + L(i + 1, j + 1) when j + 1 is of
the same trajectory and within the radius of point i + 1.

Libraries, per (arm, seed) and scene:
- own_rollouts: the arm's training episodes as its actors recorded them (nav-actor --record-paths: <run>/paths/),
  every ended episode, failed ones included; capped at max_points per scene by a deterministic subsample of whole
  episodes (reported);
- own_rollouts_sized: the same, subsampled (whole episodes, seed 0) to the expert library's point count in that
  scene: the rollouts are many more points than the expert's paths, so this separates "covered because dense" from
  "covered because those are the fragments it learnt";
- expert: the shortest-path expert on the arm's training pairs (the BC data: build_trajectories over the view's
  train split, cached in <view>/demos like the BC learner's).
The BC arms' successful unseen-pair paths against the expert library are the fair comparison.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nav_common.agent.path_record import paths_path, read_paths

ROLLOUT_ARMS = ("ppo", "ppo_1scene", "ppo_mc")  # their actors record the training paths (StudyConfig.record_paths)
BC_ARMS = ("bc", "bc_aug", "bc_1scene")
PATH_EVAL_ARMS = ROLLOUT_ARMS + BC_ARMS  # the final checkpoint's SPLIT evaluation saves its paths
SPLIT = "unseen_pairs"
RADIUS, MIN_POINTS, MAX_LIBRARY_POINTS = 0.15, 4, 2_000_000  # m (forward steps are 0.25 m); points; per scene
STATS = ("coverage", "fragments", "longest")


def compress(xz_cm) -> np.ndarray:
    """[k, 2] metres: the positions (cm, or metres as floats) with consecutive repeats dropped."""
    a = np.asarray(xz_cm, np.float64).reshape(-1, 2)
    if len(a) > 1:
        a = a[np.concatenate([[True], (np.diff(a, axis=0) != 0).any(1)])]
    return a / 100.0


class Library:
    """Trajectories of one scene ([L_i, 2] metres each) behind one kd-tree of all their points."""

    def __init__(self, trajs: list[np.ndarray]):
        trajs = [np.asarray(t, np.float64).reshape(-1, 2) for t in trajs]
        self.num_trajs = len(trajs)
        self.points = np.concatenate(trajs) if trajs else np.zeros((0, 2))
        self.traj = np.repeat(np.arange(len(trajs)), [len(t) for t in trajs])
        self.tree = None
        if len(self.points):
            from scipy.spatial import cKDTree  # lazy: the study's supervisor imports this module

            self.tree = cKDTree(self.points)

    def longest(self, q: np.ndarray, radius: float, reverse: bool = False) -> np.ndarray:
        """[n]: at each path point, the longest run of points from there matching one trajectory (0: none near)."""
        n = len(q)
        best = np.zeros(n, np.int64)
        if self.tree is None or n == 0:
            return best
        cands = [np.sort(np.asarray(c, np.int64)) for c in self.tree.query_ball_point(q, radius)]
        for step in ((1, -1) if reverse else (1,)):
            prev_c, prev_l = np.zeros(0, np.int64), np.zeros(0, np.int64)
            for i in range(n - 1, -1, -1):
                c = cands[i]
                run = np.ones(len(c), np.int64)
                if len(c) and len(prev_c):
                    t = c + step
                    k = np.minimum(np.searchsorted(prev_c, t), len(prev_c) - 1)
                    hit = prev_c[k] == t  # t is a candidate of point i + 1 (so a valid index) ...
                    hit[hit] = self.traj[t[hit]] == self.traj[c[hit]]  # ... of the same trajectory
                    run[hit] += prev_l[k[hit]]
                if len(c):
                    best[i] = max(best[i], int(run.max()))
                prev_c, prev_l = c, run
        return best


def decompose(best: np.ndarray, min_points: int) -> list[tuple[int, int]]:
    """Greedy fragments (start, length) from the longest match at each point: take it when >= min_points."""
    out, i, n = [], 0, len(best)
    while i < n:
        if best[i] >= min_points:
            out.append((i, int(best[i])))
            i += int(best[i])
        else:
            i += 1
    return out


def path_stats(lib: Library | None, q: np.ndarray, radius: float = RADIUS, min_points: int = MIN_POINTS,
               reverse: bool = False) -> dict:
    """coverage (share of the path's points in fragments >= min_points), fragments, longest (points)."""
    if not len(q):
        raise ValueError("path_stats: an empty path")
    best = lib.longest(q, radius, reverse) if lib is not None else np.zeros(len(q), np.int64)
    frags = decompose(best, min_points)
    return {"points": len(q), "coverage": sum(n for _, n in frags) / len(q), "fragments": len(frags),
            "longest": int(best.max())}


def subsample(trajs: list[np.ndarray], max_points: int, seed: int = 0) -> list[np.ndarray]:
    """Whole trajectories in a fixed random order (seed) until max_points would be passed; all when they fit."""
    if sum(len(t) for t in trajs) <= max_points:
        return list(trajs)
    out, total = [], 0
    for i in np.random.default_rng(seed).permutation(len(trajs)):
        if total + len(trajs[i]) > max_points:
            continue
        out.append(trajs[i])
        total += len(trajs[i])
    return out


def rollout_library(run: Path) -> dict[str, list[np.ndarray]]:
    """{scene: compressed training paths} from the run's <run>/paths/*.jsonl (empty when none were recorded)."""
    out: dict[str, list[np.ndarray]] = {}
    for f in sorted((Path(run) / "paths").glob("*.jsonl")):
        for d in read_paths(f):
            out.setdefault(d["scene_id"], []).append(compress(d["xz_cm"]))
    return out


def expert_library(view: Path, run: Path) -> dict[str, list[np.ndarray]]:
    """{scene: compressed expert paths} on the view's train split, with the run's env dynamics (its config.json)."""
    from nav_common.config import from_dict
    from nav_common.data.demos import build_trajectories
    from nav_common.data.fields import open_field_store
    from nav_common.sim.scenes import SceneLibrary
    from nav_common.sim.settings import EnvConfig
    from nav_learner.study.data import episodes_of

    env = from_dict(EnvConfig, json.loads((Path(run) / "config.json").read_text())["train"]["env"])
    eps = episodes_of(view, "train")
    tr = build_trajectories(eps, SceneLibrary(), env, Path(view) / "demos", fields=open_field_store(view))
    out: dict[str, list[np.ndarray]] = {}
    for i, e in enumerate(eps):
        out.setdefault(e.scene_id, []).append(compress(np.rint(tr.poses_of(i)[0][:, ::2] * 100.0)))
    return out


def successful_paths(result_file: str | Path) -> list[tuple[str, np.ndarray]] | None:
    """(scene, compressed path) of each successful episode in the result's paths file; None without one."""
    p = paths_path(result_file)
    if not p.is_file():
        return None
    return [(d["scene_id"], compress(d["xz_cm"])) for d in read_paths(p) if d.get("success")]


def measure(queries: list[tuple[str, np.ndarray]], libs: dict[str, Library], radius: float, min_points: int,
            reverse: bool = False) -> list[dict]:
    return [path_stats(libs.get(s), q, radius, min_points, reverse) for s, q in queries if len(q)]


def _summary(per_path: list[dict]) -> dict:
    if not per_path:
        return {"n": 0}
    return {"n": len(per_path), **{k: float(np.mean([p[k] for p in per_path])) for k in STATS}}


def _libraries(arm: str, rec: dict, max_points: int) -> tuple[dict[str, dict[str, list]], dict]:
    run, view = Path(rec["checkpoint"]).parents[1], Path(rec["view"])
    expert = expert_library(view, run)
    libs, info = {"expert": expert}, {}
    if arm in ROLLOUT_ARMS:
        own = rollout_library(run)
        if not own:
            info["own_rollouts"] = f"no training paths recorded in {run / 'paths'} (StudyConfig.record_paths)"
        else:
            capped = {s: subsample(t, max_points) for s, t in own.items()}
            libs["own_rollouts"] = capped
            libs["own_rollouts_sized"] = {s: subsample(t, sum(len(x) for x in expert.get(s, []))) for s, t in
                                          capped.items()}
            info["own_rollouts_total"] = {"episodes": sum(map(len, own.values())),
                                          "points": int(sum(len(x) for t in own.values() for x in t))}
    for name, by in libs.items():
        info[name] = {"episodes": sum(map(len, by.values())), "points": int(sum(len(x) for t in by.values() for x in t))}
    info["subsampled"] = bool("own_rollouts" in libs and info["own_rollouts"] != info["own_rollouts_total"])
    return libs, info


def analyse(done: dict[str, dict[int, dict]], radius: float = RADIUS, min_points: int = MIN_POINTS,
            max_points: int = MAX_LIBRARY_POINTS, reverse: bool = False) -> dict | None:
    """{"params", "arms": {arm: {"per_seed": {seed: {"n", "libraries": {lib: summary}, "library_size"} | note},
    "pooled": {lib: summary}}}} for the arms of PATH_EVAL_ARMS in `done` ({arm: {seed: done.json record}})."""
    arms = {}
    for arm in PATH_EVAL_ARMS:
        per_seed, pooled = {}, {}
        for seed, rec in sorted(done.get(arm, {}).items()):
            queries = successful_paths(rec.get("eval", {}).get(SPLIT, ""))
            if queries is None:
                per_seed[str(seed)] = {"n": 0, "note": f"no evaluation paths recorded for {SPLIT} (nav-eval --paths)"}
                continue
            if not queries:
                per_seed[str(seed)] = {"n": 0, "note": f"no successful episodes on {SPLIT}"}
                continue
            libs, info = _libraries(arm, rec, max_points)
            res = {}
            for name, by in libs.items():
                rows = measure(queries, {s: Library(t) for s, t in by.items()}, radius, min_points, reverse)
                res[name] = _summary(rows)
                pooled.setdefault(name, []).extend(rows)
            per_seed[str(seed)] = {"n": len(queries), "libraries": res, "library_size": info}
        if per_seed:
            arms[arm] = {"per_seed": per_seed, "pooled": {k: _summary(v) for k, v in pooled.items()}}
    if not arms:
        return None
    return {"params": {"radius_m": radius, "min_points": min_points, "direction": "both" if reverse else "forward",
                       "max_library_points": max_points, "split": SPLIT}, "arms": arms}
