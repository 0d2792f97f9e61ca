"""Habitat's own episode files as a dataset's split (`nav-dataset build --split-from unseen_scenes=val.json.gz`).

The episodes are taken as they are (ids, positions, rotations, radii, stored geodesics all kept), so a user with
Gibson evaluates on the paper's exact set. What is not trusted silently:
  - each stored geodesic is re-measured on this simulator's navigability grid (the F=2 field nav-dataset records
    geodesics with), and the disagreement is reported (median / p95 / max absolute and relative difference, how
    many lie beyond nav-dataset check's tolerance, the worst few);
  - an episode whose scene cannot be found or loaded is dropped, counted and listed per scene.
The goal fields measured here go to the dataset's field store like those of sampled episodes.
"""
from __future__ import annotations

import numpy as np

from nav_common.data.dataset import read_episodes_file
from nav_common.errors import DatasetError, EpisodeError, SceneError
from nav_common.sim.episode import Episode
from nav_common.sim.geodesic import DistanceField, GoalField, goal_key
from nav_common.data.fields import SceneFieldWriter

REL_TOL, ABS_TOL = 0.02, 0.05  # nav-dataset check's geodesic tolerance: 2 % or 5 cm
WORST = 5


def take_split(path, split: str, scenes, fields_dir=None, skip_fields=frozenset(),
               tick=lambda n: None) -> tuple[list[Episode], dict]:
    """(kept episodes, report) of one habitat episode file for `split`. `scenes`: a SceneLibrary; fields of
    scenes in `skip_fields` (already written by this build) are not stored again."""

    episodes = read_episodes_file(path)
    if not episodes:
        raise DatasetError(f"{path}: no episodes (--split-from {split}=FILE needs a habitat episode file with some)")
    by_scene: dict[str, list[Episode]] = {}
    for ep in episodes:
        by_scene.setdefault(ep.scene_id, []).append(ep)
    kept_ids: set[int] = set()
    missing: dict[str, dict] = {}
    rows = []  # (episode id, scene, stored, measured)
    for sid, eps in by_scene.items():
        try:
            grid = scenes.get(sid).grid
        except SceneError as e:
            missing[sid] = {"episodes": len(eps), "why": str(e)}
            tick(len(eps))
            continue
        writer = SceneFieldWriter(fields_dir, sid, grid) if fields_dir is not None and sid not in skip_fields else None
        fields: dict[tuple, DistanceField | None] = {}
        try:
            for ep in eps:
                key = goal_key(sid, ep.goal_position)
                if key not in fields:
                    try:
                        fields[key] = DistanceField(grid, np.asarray(ep.goal_position, np.float64))
                    except EpisodeError:
                        fields[key] = None  # goal off the navigable area: measured as unreachable
                    if writer is not None and fields[key] is not None:
                        writer.add(ep.goal_position, GoalField.from_distance_field(fields[key]))
                f = fields[key]
                measured = float("inf")
                if f is not None:
                    try:
                        measured = f.distance(grid.snap(np.asarray(ep.start_position, np.float64), what="start"))
                    except EpisodeError:
                        pass
                rows.append((ep.episode_id, sid, ep.geodesic_distance, measured))
                kept_ids.add(id(ep))
                tick(1)
        except BaseException:
            if writer is not None:
                writer.abort()
            raise
        if writer is not None:
            writer.close()
    kept = [e for e in episodes if id(e) in kept_ids]
    if not kept:
        names = ", ".join(sorted(missing)[:3]) + (" ..." if len(missing) > 3 else "")
        raise DatasetError(f"{path}: none of its {len(episodes)} episodes has a loadable scene (missing: {names}): "
                           "pass --scene-dir with the folder holding its scenes")
    return kept, {"file": str(path), "episodes": len(episodes), "kept": len(kept),
                  "missing_scenes": {s: missing[s] for s in sorted(missing)},
                  "missing_episodes": sum(m["episodes"] for m in missing.values()),
                  "geodesic": geodesic_disagreement(rows)}


def geodesic_disagreement(rows) -> dict:
    """Stored vs re-measured geodesics: [(episode id, scene, stored or None, measured)] -> summary."""
    both = [(i, s, g, m) for i, s, g, m in rows if g is not None and np.isfinite(m)]
    out = {"measured": len(rows), "unreachable": sum(not np.isfinite(m) for *_, m in rows),
           "no_stored_value": sum(g is None for _, _, g, _ in rows)}
    if both:
        stored = np.array([g for *_, g, _ in both])
        meas = np.array([m for *_, m in both])
        d = np.abs(meas - stored)
        rel = d / np.maximum(stored, 1e-9)
        order = np.argsort(-d)[:WORST]
        out.update(abs_diff_median=round(float(np.median(d)), 4), abs_diff_p95=round(float(np.percentile(d, 95)), 4),
                   abs_diff_max=round(float(d.max()), 4), rel_diff_median=round(float(np.median(rel)), 5),
                   mean_stored=round(float(stored.mean()), 4), mean_measured=round(float(meas.mean()), 4),
                   beyond_tolerance=int((d > np.maximum(ABS_TOL, REL_TOL * stored)).sum()),
                   worst=[{"episode_id": both[k][0], "scene_id": both[k][1], "stored": round(float(stored[k]), 4),
                           "measured": round(float(meas[k]), 4)} for k in order])
    return out


def summary_line(split: str, rep: dict) -> str:
    g = rep["geodesic"]
    s = f"{split}: {rep['kept']} of {rep['episodes']} episodes from {rep['file']}"
    if rep["missing_episodes"]:
        s += (f"; {rep['missing_episodes']} dropped, their scene missing: "
              + ", ".join(f"{k} ({v['episodes']})" for k, v in rep["missing_scenes"].items()))
    if "abs_diff_median" in g:
        s += (f"; geodesic re-measured: median |diff| {g['abs_diff_median']:.3f} m, p95 {g['abs_diff_p95']:.3f} m, "
              f"max {g['abs_diff_max']:.3f} m, {g['beyond_tolerance']} beyond 2 %/5 cm")
    if g["unreachable"]:
        s += f", {g['unreachable']} unreachable here"
    return s
