"""What the evaluator leaves behind: a JSON per (checkpoint, split), a line per (checkpoint, split) in the run's
eval.jsonl, top-down PNGs of some episodes, and a rich table.

Idempotent on purpose: the watcher may redo a checkpoint whose evaluation was cut short by a crash, so the JSON
is replaced atomically and a line whose (checkpoint, split, settings tag) is already in eval.jsonl is not added
again. A torn last line (a crash mid-append) is ignored when reading and completed by the next append.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from nav_common.files import atomic_write, read_jsonl
from nav_common.errors import EpisodeError

SUMMARY_METRICS = ("success", "spl", "soft_spl", "distance_to_goal", "path_length", "collisions", "steps")


def result_path(out_dir: Path, name: str, split: str) -> Path:
    return Path(out_dir) / "eval" / f"{name}-{split}.json"


def write_result(out_dir: Path, name: str, split: str, header: dict, rows: list[dict], agg: dict) -> Path:
    rows = [{k: v for k, v in r.items() if k != "path"} for r in rows]
    body = {**header, "split": split, "aggregate": agg, "episodes": rows}
    p = result_path(out_dir, name, split)
    atomic_write(p, (json.dumps(body, indent=1) + "\n").encode())
    return p


def jsonl_line(header: dict, split: str, agg: dict, result_file: Path) -> dict:
    """The eval.jsonl record: step, split, checkpoint, episodes and every metric's mean with its 95 % CI."""
    line = {"step": header["step"], "env_steps": header.get("env_steps"), "split": split,
            "checkpoint": header["checkpoint"], "episodes": agg["episodes"]}
    for m in SUMMARY_METRICS:
        line[m], line[m + "_ci"] = agg[m], agg[m + "_ci"]
    line.update(tag=header["tag"], greedy=header["settings"]["greedy"], seed=header["settings"]["seed"],
                result=str(result_file))
    return line


def append_jsonl(path: Path, line: dict) -> bool:
    """Append `line` unless a line with the same checkpoint, split and tag is there; True if appended."""
    path = Path(path)
    key = (line["checkpoint"], line["split"], line["tag"])
    if any((d.get("checkpoint"), d.get("split"), d.get("tag")) == key for d in read_jsonl(path)):
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+b") as f:
        f.seek(0, os.SEEK_END)
        if f.tell():
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")  # close a torn line so the new record starts on its own line
        f.write((json.dumps(line) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())
    return True


class TensorBoardCurves:
    """Eval curves per split in TensorBoard: `{out}/tb/eval` beside the learner's `{out}/tb` (its own event files,
    so two processes never share one), x = env steps (the update when a checkpoint has none)."""

    def __init__(self):
        self._writers: dict[Path, object] = {}

    def add(self, out_dir: Path, line: dict) -> None:
        from torch.utils.tensorboard import SummaryWriter  # lazy: only with a log dir

        folder = Path(out_dir) / "tb" / "eval"
        if folder not in self._writers:
            self._writers[folder] = SummaryWriter(str(folder))
        w, step = self._writers[folder], line.get("env_steps") or line["step"]
        for m in SUMMARY_METRICS:
            w.add_scalar(f"eval/{line['split']}/{m}", line[m], step)
        w.flush()

    def close(self) -> None:
        for w in self._writers.values():
            w.close()


# ---- pictures ------------------------------------------------------------------------------------------------------
AGENT = (40, 40, 230)  # BGR red: the agent's path (= topdown.AGENT_PATH, in its legend); the shortest path is green


def draw_rows(rows: list[dict], episodes, scenes, folder: Path, split: str, px: float = 40.0) -> list[Path]:
    """One PNG per row that has a "path": the map around the episode, shortest path (green) and agent (red)."""
    import cv2  # lazy: result_path/read_rows users (nav-study's supervisor) load no OpenCV or simulator
    import numpy as np

    from nav_common.sim import topdown as td
    from nav_common.sim.geodesic import DistanceField

    written = []
    for r in rows:
        if "path" not in r:
            continue
        ep = episodes[r["index"]]
        grid = scenes.get(ep.scene_id).grid
        try:
            geo = DistanceField(grid, np.asarray(ep.goal_position)).path(np.asarray(ep.start_position))
        except EpisodeError:
            geo = None
        img = td.draw_episode(td.map_image(grid, px), grid, ep, px, geodesic_path=geo)
        td.draw_path(img, grid, r["path"], AGENT, px, 2)
        pts = [ep.start_position, ep.goal_position, *r["path"], *([] if geo is None else geo)]
        # titled() wraps a long title; the split is in the file name
        title = f"#{r['index']} {'success' if r['success'] else 'fail'} SPL {r['spl']:.2f} {r['steps']} st"
        p = folder / f"{split}-{r['index']:04d}.png"
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), td.with_legend(td.titled(td.crop_around(img, grid, pts, px), title), px))
        written.append(p)
    return written


def table(lines: list[dict], console) -> None:
    from rich.table import Table

    t = Table(title="nav-eval (mean [95 % CI])")
    for c in ("checkpoint", "step", "split", "episodes", "success", "SPL", "SoftSPL", "dist (m)", "collisions",
              "steps"):
        t.add_column(c, justify="left" if c in ("checkpoint", "split") else "right")
    ci = lambda d, m: f"{d[m]:.3f} [{d[m + '_ci'][0]:.3f}, {d[m + '_ci'][1]:.3f}]"  # noqa: E731
    for d in lines:
        t.add_row(Path(d["checkpoint"]).name, str(d["step"]), d["split"], str(d["episodes"]), ci(d, "success"),
                  ci(d, "spl"), ci(d, "soft_spl"), f"{d['distance_to_goal']:.2f}", f"{d['collisions']:.1f}",
                  f"{d['steps']:.1f}")
    console.print(t)
