"""Expert demonstrations stored as trajectories (poses), their observations rendered on demand.

At the paper's sizes BC holds 4 x 2000 expert trajectories (twice that with train_aug) of ~80 steps: rendered
up front as float32 64x64 depth that is ~10 GB of RAM (~20 GB). The env is deterministic, so a trajectory is
stored as what determines it - its episode, the expert's actions and the agent's pose (position, yaw: the
env's own float64 values) before each action and after the last - and its observations are rendered when a
minibatch needs them, with the env's Renderer and the env's pointgoal formula. The bytes equal the ones the
env gave the expert (tests/data/test_demos.py checks it with np.array_equal); a minibatch costs a few Embree calls.

Disk cache: `{out_dir}/{scene}.npz` per scene, arrays only (no pickle), keyed by the episodes and the env's
dynamics (not the camera: one cache serves every resolution); ~33 bytes per step.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from nav_common.data.dataset import _rvec, dumps, scene_name
from nav_common.files import atomic_write
from nav_common.errors import DatasetError
from nav_common.sim.episode import Episode, yaw_to_quat
from nav_common.sim.env import STOP, pointgoal
from nav_common.sim.render import Renderer

_FORMAT = b"navfleet-demos-v2"  # part of the cache key: caches of the older (observations) format are rebuilt


@dataclass
class Trajectories:
    """N expert trajectories, steps concatenated: trajectory i has steps offsets[i]:offsets[i+1] and, because
    each also keeps its final pose, pose rows offsets[i]+i : offsets[i+1]+i+1."""
    episodes: list[Episode]
    offsets: np.ndarray  # int64 [N + 1]
    actions: np.ndarray  # int64 [S]
    positions: np.ndarray  # float64 [S + N, 3]
    yaws: np.ndarray  # float64 [S + N]
    metrics: dict[str, np.ndarray]  # float64 [N] per numeric episode metric (success, spl, ...)

    def __len__(self) -> int:
        return len(self.episodes)

    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    def actions_of(self, i: int) -> np.ndarray:
        return self.actions[self.offsets[i]: self.offsets[i + 1]]

    def poses_of(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(positions [L+1, 3], yaws [L+1]) of trajectory i."""
        rows = slice(int(self.offsets[i]) + i, int(self.offsets[i + 1]) + i + 1)
        return self.positions[rows], self.yaws[rows]

    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.offsets, self.actions, self.positions, self.yaws, *self.metrics.values()))

    @staticmethod
    def from_parts(episodes: list[Episode], parts: list[tuple]) -> "Trajectories":
        """parts[i] = (actions [L], positions [L+1, 3], yaws [L+1], metrics dict) of episodes[i]."""
        lengths = np.array([len(p[0]) for p in parts], np.int64)
        keys = sorted(k for k in (parts[0][3] if parts else {})
                      if all(isinstance(p[3].get(k), (int, float, np.number)) for p in parts))
        cat = lambda xs, dt, shape: np.concatenate(xs).astype(dt) if xs else np.zeros(shape, dt)  # noqa: E731
        return Trajectories(list(episodes), np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
                            cat([p[0] for p in parts], np.int64, (0,)), cat([p[1] for p in parts], np.float64, (0, 3)),
                            cat([p[2] for p in parts], np.float64, (0,)),
                            {k: np.array([float(p[3][k]) for p in parts]) for k in keys})

    def part(self, i: int) -> tuple:
        pos, yaw = self.poses_of(i)
        return self.actions_of(i), pos, yaw, {k: float(v[i]) for k, v in self.metrics.items()}

    @staticmethod
    def concat(sets: list["Trajectories"]) -> "Trajectories":
        return Trajectories.from_parts([e for t in sets for e in t.episodes],
                                       [t.part(i) for t in sets for i in range(len(t))])


# -- hindsight relabelling (GCSL) ----------------------------------------------------------------------------
_HINDSIGHT_STREAM = 0x68696E64  # "hind": the cuts' own stream beside the noisy demos' [seed, crc32(episode id)]


def hindsight_relabel(tr: Trajectories, seed: int) -> Trajectories:
    """Each trajectory cut at a step k drawn uniformly from 1..L-1 (L actions), deterministically from (seed,
    episode id): actions[:k] then STOP, poses 0..k plus pose k again (STOP does not move), and the episode's goal
    moved to pose k, so every kept action is a step towards the goal the agent did reach (GCSL: a sub-optimal
    demo becomes a demo of the prefix it walked). L == 1 (STOP only) is kept as it is. The episode's geodesic
    distance and shortest path describe the old goal and are cleared (nothing in BC reads them: DemoObservations
    reads only scene_id and goal_position); the metrics stay the original ones (they describe the demo)."""
    if seed < 0:
        raise ValueError(f"hindsight_relabel: the seed must be >= 0, got {seed}")
    episodes, parts = [], []
    for i, ep in enumerate(tr.episodes):
        actions, pos, yaw, metrics = tr.part(i)
        if len(actions) > 1:
            rng = np.random.default_rng([seed, zlib.crc32(ep.episode_id.encode()), _HINDSIGHT_STREAM])
            k = int(rng.integers(1, len(actions)))  # 1..L-1: at least one action kept, and a new end
            actions = np.append(actions[:k], STOP)
            pos, yaw = np.concatenate([pos[: k + 1], pos[k: k + 1]]), np.concatenate([yaw[: k + 1], yaw[k: k + 1]])
            extra = {key: v for key, v in ep.extra.items() if key != "shortest_paths"}
            ep = dataclasses.replace(ep, goal_position=pos[k].tolist(), geodesic_distance=None, shortest_path=None,
                                     extra=extra)
        episodes.append(ep)
        parts.append((actions, pos, yaw, metrics))
    return Trajectories.from_parts(episodes, parts)


def hindsight_stats(original: Trajectories, relabelled: Trajectories) -> dict[str, float]:
    """How many trajectories hindsight_relabel cut and the mean kept share k / L of their actions."""
    L, cut = original.lengths(), original.lengths() > 1
    kept = (relabelled.lengths()[cut] - 1) / L[cut]  # a cut trajectory has k + 1 actions
    return {"relabelled": int(cut.sum()), "kept_fraction": float(kept.mean()) if cut.any() else 1.0}


# -- observations, exactly as the env makes them -------------------------------------------------------------
class DemoObservations:
    """The trajectories' observations, rendered on demand. A sequence of {"obs": {key: [L, ...]}, "actions": [L]}
    (what nav_learner.bc trains on); `padded(indices)` renders a whole minibatch straight into its padded
    [T, N, ...] arrays in chunks of at most `max_rays` rays per Embree call."""

    def __init__(self, trajectories: Trajectories, scenes, env_cfg, max_rays: int = 1 << 18):
        self.trajectories, self.scenes, self.camera = trajectories, scenes, env_cfg.camera
        self.chunk = max(1, max_rays // (self.camera.height * self.camera.width))
        self._renderers: dict[str, Renderer] = {}

    def __len__(self) -> int:
        return len(self.trajectories)

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i %= len(self)
        obs, actions, lengths = self.padded([i])
        return {"obs": {k: v[:, 0] for k, v in obs.items()}, "actions": actions[:, 0]}

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def _renderer(self, scene_id: str) -> Renderer:
        # One scene per Renderer, at offset 0 as in the one-env env that `demonstrate` runs: the same float32 ray
        # origins, hence the same bytes (a Renderer of several scenes shifts scene k by k * spacing).
        if scene_id not in self._renderers:
            self._renderers[scene_id] = Renderer(self.camera, [self.scenes.get(scene_id).mesh], max_batch=self.chunk)
        return self._renderers[scene_id]

    def padded(self, indices) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """-> obs {key: [T, N, ...]} zero-padded, actions int64 [T, N] (0 on padding), lengths int64 [N]
        for trajectories `indices` (T = the longest)."""
        tr, cam = self.trajectories, self.camera
        idx = [int(i) for i in indices]
        lengths = np.array([tr.offsets[i + 1] - tr.offsets[i] for i in idx], np.int64)
        T, N = int(lengths.max()), len(idx)
        depth = np.zeros((T, N, cam.height, cam.width, 1), np.float32)
        rgb = np.zeros((T, N, cam.height, cam.width, 3), np.uint8) if cam.rgb else None
        pg = np.zeros((T, N, 2), np.float32)
        actions = np.zeros((T, N), np.int64)
        by_scene: dict[str, list[int]] = {}
        for n, i in enumerate(idx):
            by_scene.setdefault(tr.episodes[i].scene_id, []).append(n)
        for sid, cols in by_scene.items():
            t_idx = np.concatenate([np.arange(lengths[n]) for n in cols])
            n_idx = np.concatenate([np.full(lengths[n], n) for n in cols])
            pos = np.concatenate([tr.poses_of(idx[n])[0][:-1] for n in cols])  # the pose before each action
            yaw = np.concatenate([tr.poses_of(idx[n])[1][:-1] for n in cols])
            goals = np.concatenate([np.tile(np.asarray(tr.episodes[idx[n]].goal_position, np.float64), (lengths[n], 1))
                                    for n in cols])
            pg[t_idx, n_idx] = pointgoal(pos, np.sin(yaw), np.cos(yaw), goals)
            actions[t_idx, n_idx] = np.concatenate([tr.actions_of(idx[n]) for n in cols])
            ren = self._renderer(sid)
            d_buf = np.empty((self.chunk, cam.height, cam.width, 1), np.float32)
            c_buf = np.empty((self.chunk, cam.height, cam.width, 3), np.uint8) if rgb is not None else None
            for s in range(0, len(t_idx), self.chunk):
                e = min(s + self.chunk, len(t_idx))
                ren.render(np.zeros(e - s, np.int64), pos[s:e], yaw[s:e], d_buf[: e - s],
                           None if c_buf is None else c_buf[: e - s])
                depth[t_idx[s:e], n_idx[s:e]] = d_buf[: e - s]
                if rgb is not None:
                    rgb[t_idx[s:e], n_idx[s:e]] = c_buf[: e - s]
        obs = {"depth": depth, "pointgoal_with_gps_compass": pg}
        if rgb is not None:
            obs["rgb"] = rgb
        return obs, actions, lengths


# -- building and caching trajectories ---------------------------------------------------------------------
def _cache_key(episodes: list[Episode], env_cfg) -> str:
    h = hashlib.sha256(_FORMAT)
    h.update(dumps(episodes))
    dynamics = {k: v for k, v in dataclasses.asdict(env_cfg).items() if k != "camera"}  # the camera moves nothing
    h.update(json.dumps(dynamics, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _save(path: Path, key: str, tr: Trajectories) -> None:
    arrays = {"key": np.array(key), "episode_ids": np.array([e.episode_id for e in tr.episodes], dtype=str),
              "offsets": tr.offsets, "actions": tr.actions.astype(np.int8), "positions": tr.positions,
              "yaws": tr.yaws, **{f"metric_{k}": v for k, v in tr.metrics.items()}}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    try:
        atomic_write(path, buf.getvalue())
    except OSError as e:
        raise DatasetError(f"{path}: cannot write the demonstration cache ({e.strerror or e}); "
                           "point the cache at a writable folder") from None


def _load(path: Path, key: str, episodes: list[Episode]) -> Trajectories | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            return Trajectories(list(episodes), z["offsets"].astype(np.int64), z["actions"].astype(np.int64),
                                z["positions"], z["yaws"], {k[7:]: z[k] for k in z.files if k.startswith("metric_")})
    except (OSError, KeyError, ValueError, zlib.error):
        return None  # unreadable or older cache: rebuild it


def build_trajectories(episodes: list[Episode], scenes, env_cfg, out_dir: str | Path | None = None,
                       progress: Callable[[int, int], None] | None = None, fields=None) -> Trajectories:
    """The shortest-path expert on each episode (dynamics only: a 1-pixel camera), in input order. With
    out_dir, each scene's trajectories are cached in `{out_dir}/{scene}.npz` and reused when they match.
    `fields`: the dataset's goal-field store (no fast marching for the goals it holds)."""
    from nav_common.sim.expert import demonstrate  # lazy: looked up per call (the demo-cache tests patch it)

    by_scene: dict[str, list[int]] = {}
    for i, ep in enumerate(episodes):
        by_scene.setdefault(ep.scene_id, []).append(i)
    parts: list[tuple | None] = [None] * len(episodes)
    done = 0
    for sid, idx in by_scene.items():
        eps = [episodes[i] for i in idx]
        path = Path(out_dir) / f"{scene_name(sid)}.npz" if out_dir is not None else None
        key = _cache_key(eps, env_cfg)
        tr = _load(path, key, eps) if path is not None and path.is_file() else None
        if tr is None:
            scene_parts = []
            for ep in eps:
                d = demonstrate(ep, scenes, env_cfg, render=False, fields=fields)
                scene_parts.append((d.actions, d.positions, d.yaws, d.metrics))
                done += 1
                if progress:
                    progress(done, len(episodes))
            tr = Trajectories.from_parts(eps, scene_parts)
            if path is not None:
                _save(path, key, tr)
        else:
            done += len(eps)
            if progress:
                progress(done, len(episodes))
        for j, i in enumerate(idx):
            parts[i] = tr.part(j)
    return Trajectories.from_parts(episodes, parts)  # type: ignore[arg-type]


def build_demonstrations(episodes: list[Episode], scenes, env_cfg, out_dir: str | Path | None = None,
                         render: bool = True, progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """[{episode_id, scene_id, actions, positions, yaws, obs, metrics}] in input order (obs = {} unless render;
    rendered here, so keep it to small sets: training uses DemoObservations)."""
    tr = build_trajectories(episodes, scenes, env_cfg, out_dir, progress)
    views = DemoObservations(tr, scenes, env_cfg) if render else None
    out = []
    for i, ep in enumerate(episodes):
        actions, pos, yaw, metrics = tr.part(i)
        out.append({"episode_id": ep.episode_id, "scene_id": ep.scene_id, "actions": actions, "positions": pos,
                    "yaws": yaw, "obs": views[i]["obs"] if views is not None else {}, "metrics": metrics})
    return out


def shortest_path_points(ep: Episode, actions: np.ndarray, positions: np.ndarray, turn_deg: float) -> list[dict]:
    """habitat's ShortestPathPoint list: the state before each expert action, and the action (STOP last)."""
    yaw, pts = ep.start_yaw, []
    for a, p in zip(actions.tolist(), positions):
        pts.append({"action": int(a), "position": _rvec(p), "rotation": _rvec(yaw_to_quat(yaw))})
        yaw += np.radians(turn_deg) * (1 if a == 2 else -1 if a == 3 else 0)  # TURN_LEFT=2, TURN_RIGHT=3
    return pts


def attach_shortest_paths(episodes: list[Episode], scenes, env_cfg, progress=None) -> list[Episode]:
    """Episodes with habitat's `shortest_paths` (the expert's actions and states) filled in."""
    tr = build_trajectories(episodes, scenes, env_cfg, progress=progress)
    out = []
    for i, ep in enumerate(episodes):
        pts = shortest_path_points(ep, tr.actions_of(i), tr.poses_of(i)[0], env_cfg.turn_angle)
        out.append(dataclasses.replace(ep, shortest_path=[p["position"] for p in pts],
                                       extra={**ep.extra, "shortest_paths": [pts]}))
    return out
