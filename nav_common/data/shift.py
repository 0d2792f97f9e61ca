"""The distribution shift a policy faces between a dataset's splits: what the study report states per preset.

    rep = distribution_shift(splits, SceneLibrary(scene_dir))          # splits: {name: [Episode]}
    rep = dataset_shift("runs/study/data")                              # the same from a dataset folder
    for line in shift_lines(rep): print(line)

Per split (at most `max_episodes` episodes, a seeded subset; every scene of the split for the free-space part):
  geodesic         start-goal geodesic (m), as stored
  tortuosity       geodesic / straight-line distance
  expert_path      length (m) of the expert's path in the real env (nav_common.sim.expert.demonstrate)
  start_depth      the depth camera at each start: mean depth (m) and share of pixels beyond 3 m
  free_space       per scene: navigable area of the largest island (m²), islands, clearance to the nearest
                   obstacle over navigable cells (m: median, share below 0.3 m)
Each quantity is summarised as {n, mean, median, p10, p90}. `shift[split]` compares each split with the
`reference` split (train): the Wasserstein-1 distance and the two-sample Kolmogorov-Smirnov statistic of each
per-episode (or per-cell) distribution, so "unseen scenes differ from training" is a number, not a claim.
"""
from __future__ import annotations

from pathlib import Path
import json

import numpy as np

from nav_common.errors import EpisodeError
from nav_common.sim.episode import Episode
from nav_common.sim.expert import demonstrate
from nav_common.sim.render import Renderer
from nav_common.sim.env import EnvConfig
from nav_common.data.dataset import read_split, split_path
from nav_common.sim.scenes import SceneLibrary

NEAR_WALL = 0.3  # m: clearance below this counts as cluttered
FAR = 3.0  # m: depth pixels beyond this count as open view
_CELLS_PER_SCENE = 4000  # clearance samples per scene in the shift statistics (bounded memory, seeded)


def _summary(x) -> dict:
    x = np.asarray([v for v in x if np.isfinite(v)], np.float64)
    if not len(x):
        return {"n": 0}
    return {"n": int(len(x)), "mean": round(float(x.mean()), 4), "median": round(float(np.median(x)), 4),
            "p10": round(float(np.percentile(x, 10)), 4), "p90": round(float(np.percentile(x, 90)), 4)}


def _clearance(grid) -> np.ndarray:
    from scipy import ndimage

    d = ndimage.distance_transform_edt(grid.navigable) * grid.spec.cell
    return d[grid.navigable]


def _split_stats(episodes: list[Episode], scenes, env_cfg, camera, rng, expert: bool) -> tuple[dict, dict]:
    geo, tort, path, depth_mean, depth_far = [], [], [], [], []
    by_scene: dict[str, list[Episode]] = {}
    for ep in episodes:
        by_scene.setdefault(ep.scene_id, []).append(ep)
    for sid, eps in by_scene.items():
        asset = scenes.get(sid)
        r = Renderer(camera, [asset.mesh], max_batch=len(eps))
        pos = np.array([e.start_position for e in eps], np.float64)
        for k in range(len(pos)):
            y = float(asset.grid.floor_at(pos[k, 0], pos[k, 2]))
            pos[k, 1] = y if np.isfinite(y) else pos[k, 1]
        depth = np.zeros((len(eps), camera.height, camera.width, 1), np.float32)
        r.render(np.zeros(len(eps), np.int64), pos, np.array([e.start_yaw for e in eps]), depth, None)
        metres = depth.reshape(len(eps), -1) * camera.max_depth  # depth is normalised to [0, 1]
        depth_mean += metres.mean(1).tolist()
        depth_far += (metres > FAR).mean(1).tolist()
        for e in eps:
            if e.geodesic_distance is not None:
                geo.append(e.geodesic_distance)
                straight = float(np.hypot(e.start_position[0] - e.goal_position[0],
                                          e.start_position[2] - e.goal_position[2]))
                tort.append(e.geodesic_distance / max(straight, 1e-6))
            if expert:
                try:
                    p = demonstrate(e, scenes, env_cfg, render=False).positions
                    path.append(float(np.linalg.norm(np.diff(p[:, [0, 2]], axis=0), axis=1).sum()))
                except EpisodeError:
                    path.append(float("nan"))
    raw = {"geodesic": geo, "tortuosity": tort, "expert_path": path, "start_depth": depth_mean}
    stats = {k: _summary(v) for k, v in raw.items()}
    stats["start_depth_far_share"] = _summary(depth_far)
    return stats, raw


def _free_space(scene_ids, scenes, rng) -> tuple[dict, np.ndarray]:
    per, samples = {}, []
    for sid in scene_ids:
        g = scenes.get(sid).grid
        c = _clearance(g)
        per[sid] = {"area_m2": round(g.navigable_area(g.largest_island()), 2), "islands": int(len(g.island_ids)),
                    "clearance_median": round(float(np.median(c)), 4) if len(c) else 0.0,
                    "near_wall_share": round(float((c < NEAR_WALL).mean()), 4) if len(c) else 1.0}
        if len(c):
            samples.append(rng.choice(c, min(len(c), _CELLS_PER_SCENE), replace=False))
    vals = list(per.values())
    agg = {"scenes": len(per), "area_m2": _summary([v["area_m2"] for v in vals]),
           "clearance_median": _summary([v["clearance_median"] for v in vals]),
           "near_wall_share": _summary([v["near_wall_share"] for v in vals]), "per_scene": per}
    return agg, np.concatenate(samples) if samples else np.zeros(0)


def _compare(a, b) -> dict:
    from scipy import stats

    a = np.asarray([v for v in a if np.isfinite(v)], np.float64)
    b = np.asarray([v for v in b if np.isfinite(v)], np.float64)
    if not len(a) or not len(b):
        return {}
    return {"w1": round(float(stats.wasserstein_distance(a, b)), 4), "ks": round(float(stats.ks_2samp(a, b).statistic), 4)}


def distribution_shift(splits: dict[str, list[Episode]], scenes, *, reference: str = "train", max_episodes: int = 200,
                       seed: int = 0, expert: bool = True, env_cfg=None, camera=None) -> dict:
    """{"splits": {split: stats}, "shift": {split: {quantity: {w1, ks}}}, "reference": reference} for the
    given splits (see the module doc). `scenes`: a SceneLibrary that loads every split's scenes; `env_cfg`
    (nav_common.sim.env.EnvConfig) sets the expert's dynamics, `camera` (CameraSpec) the depth camera (both
    default to the env's defaults). Deterministic in `seed`."""

    env_cfg = env_cfg or EnvConfig()
    camera = camera or env_cfg.camera
    out: dict = {"reference": reference, "max_episodes": max_episodes, "splits": {}, "shift": {}}
    raws = {}
    for k, (name, eps) in enumerate(splits.items()):
        rng = np.random.default_rng(np.random.SeedSequence([seed, k]))
        if len(eps) > max_episodes:
            eps = [eps[i] for i in sorted(rng.choice(len(eps), max_episodes, replace=False))]
        stats, raw = _split_stats(eps, scenes, env_cfg, camera, rng, expert)
        scene_ids = list(dict.fromkeys(e.scene_id for e in splits[name]))
        stats["free_space"], raw["clearance"] = _free_space(scene_ids, scenes, rng)
        stats["episodes"], stats["scenes"] = len(splits[name]), len(scene_ids)
        out["splits"][name], raws[name] = stats, raw
    if reference in raws:
        for name, raw in raws.items():
            if name != reference:
                out["shift"][name] = {q: _compare(raws[reference][q], raw[q]) for q in raw}
    return out


def dataset_shift(dataset: str | Path, scene_dir=None, splits=("train", "seen_pairs", "unseen_pairs", "unseen_scenes"),
                  **kw) -> dict:
    """distribution_shift of a dataset folder's splits (those present); scene_dir defaults to the build's."""

    root = Path(dataset)
    if scene_dir is None and (root / "dataset.json").is_file():
        scene_dir = json.loads((root / "dataset.json").read_text()).get("scene_dir")
    present = {s: read_split(root, s) for s in splits if split_path(root, s).is_file()}
    return distribution_shift(present, SceneLibrary(scene_dir), **kw)


def shift_lines(rep: dict) -> list[str]:
    """One line per split (its means) and per compared split (W1 / KS against the reference): report text."""
    lines = []
    for name, s in rep["splits"].items():
        f = s["free_space"]
        m = lambda q, s=s: s[q].get("mean", float("nan"))  # noqa: E731
        lines.append(f"{name}: {s['episodes']} episodes over {s['scenes']} scenes; geodesic {m('geodesic'):.2f} m, "
                     f"tortuosity {m('tortuosity'):.2f}, expert path {m('expert_path'):.2f} m, start depth "
                     f"{m('start_depth'):.2f} m; per scene {f['area_m2'].get('mean', 0):.0f} m² navigable, clearance "
                     f"median {f['clearance_median'].get('mean', 0):.2f} m")
    for name, q in rep["shift"].items():
        parts = [f"{k} W1 {v['w1']:.3g} KS {v['ks']:.2f}" for k, v in q.items() if v]
        lines.append(f"shift {rep['reference']} -> {name}: " + "; ".join(parts))
    return lines
