"""Agents' paths as the mechanism analysis reads them (nav_learner.study.coverage): one JSON line per episode with
its scene_id, episode_id, success and "xz_cm", the agent's horizontal positions (x, z) in integer centimetres.

- Training rollouts (nav-actor --record-paths DIR): PathRecorder wraps a worker's PointNavBatchEnv and keeps
  every ENDED episode's position at every step, start included (turns and collisions repeat a point), plus the
  policy version it ended under; the worker appends them to DIR/<worker id>.jsonl once per rollout (flush).
- Evaluation (nav-eval --paths): every episode's path (consecutive repeats dropped) beside its result file,
  eval/<name>-<split>.paths.jsonl.gz (paths_path), with the row's index.

The recorder only reads the env's pose after each step and wraps its episode source (which the env calls, right
before an env's next episode begins, while its pose is still where the last one ended: the final pose of an
episode ended by STOP, the collision cap or the step limit alike); the source is called exactly as without it, so
no random stream moves.
"""
from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from nav_common.files import atomic_write


def to_cm(points) -> list[list[int]]:
    """[[x, z], ...] in integer cm of positions [[x, y, z], ...] or [[x, z], ...] in metres."""
    a = np.asarray(points, np.float64)
    if a.size == 0:
        return []
    xz = a[:, ::2] if a.shape[1] == 3 else a
    return np.rint(xz * 100.0).astype(np.int64).tolist()


class PathRecorder:
    """A PointNavBatchEnv as collect_rollout sees it (step, reset, num_envs; anything else is the env's), recording
    the path of every episode that ends. `lines` holds the ended episodes' JSON lines until flush()."""

    def __init__(self, env, file: str | Path | None = None):
        self.env, self.file, self.num_envs = env, None if file is None else Path(file), env.num_envs
        self._source = env.source
        env.source = self._next_episode
        self._open: list[list | None] = [None] * env.num_envs  # the running episode's points per env
        self._final: list[list | None] = [None] * env.num_envs  # its last point, taken when its successor begins
        self.lines: list[str] = []
        self.version: int | None = None  # the policy version, written with each episode (the worker sets it)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _xz(self) -> list[list[int]]:
        return to_cm(self.env.pos)

    def _next_episode(self, b: int):
        if self._open[b] is not None:  # env b's episode just ended: its pose is still the final one
            self._final[b] = to_cm(self.env.pos[b:b + 1])[0]
        return self._source(b)

    def reset(self):
        obs = self.env.reset()
        xz = self._xz()
        self._open = [[xz[b]] if self.env.active[b] else None for b in range(self.num_envs)]
        self._final = [None] * self.num_envs
        return obs

    def step(self, actions):
        out = self.env.step(actions)
        infos, xz, active = out[4], self._xz(), self.env.active
        for b in range(self.num_envs):
            path = self._open[b]
            if path is None:
                continue
            m = infos[b].get("metrics")
            if m is None:
                path.append(xz[b])
                continue
            path.append(self._final[b] if self._final[b] is not None else xz[b])  # auto_reset off: pos is final
            self.lines.append(json.dumps({"scene_id": m["scene_id"], "episode_id": m["episode_id"],
                                          "success": int(m["success"] > 0), "steps": int(m["steps"]),
                                          "collisions": int(m["collisions"]),
                                          "version": self.version, "xz_cm": path}, separators=(",", ":")) + "\n")
            self._final[b] = None
            self._open[b] = [xz[b]] if active[b] else None  # the next episode's start (auto_reset)
        return out

    def flush(self) -> int:
        """Append the ended episodes' lines to the file (one write); returns how many."""
        n = len(self.lines)
        if n and self.file is not None:
            self.file.parent.mkdir(parents=True, exist_ok=True)
            with open(self.file, "a") as f:
                f.write("".join(self.lines))
        self.lines = []
        return n


def paths_path(result_file: str | Path) -> Path:
    """Where nav-eval --paths puts the paths of a result file eval/<name>-<split>.json."""
    p = Path(result_file)
    return p.with_name(p.stem + ".paths.jsonl.gz")


def write_eval_paths(result_file: str | Path, rows: list[dict]) -> Path:
    """The rows' paths (rows with "path": run_episodes' record) as gzipped JSON lines beside `result_file`."""
    lines = [json.dumps({"index": r["index"], "scene_id": r["scene_id"], "episode_id": r["episode_id"],
                         "success": int(r["success"] > 0), "xz_cm": to_cm(r["path"])}, separators=(",", ":"))
             for r in rows if "path" in r]
    p = paths_path(result_file)
    atomic_write(p, gzip.compress(("\n".join(lines) + "\n").encode(), mtime=0))
    return p


def read_paths(file: str | Path) -> list[dict]:
    """The lines of a paths file (.jsonl or .jsonl.gz); a torn last line (a killed writer) is skipped."""
    p = Path(file)
    opener = gzip.open if p.suffix == ".gz" else open
    out = []
    with opener(p, "rt") as f:
        for line in f:
            try:
                d = json.loads(line)
            except ValueError:
                continue
            if isinstance(d, dict) and isinstance(d.get("xz_cm"), list):
                out.append(d)
    return out
