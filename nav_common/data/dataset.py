"""PointNav episode files in habitat's exact schema, and cached expert demonstrations.

Layout (habitat's): `{root}/{split}/{split}.json.gz` = {"episodes": [...]}; with per-scene content the top file
holds {"episodes": []} and `{root}/{split}/content/{scene}.json.gz` hold the episodes. Each episode has exactly
habitat's keys: episode_id, scene_id, start_position [x,y,z] (Y up), start_rotation [x,y,z,w],
goals [{position, radius}], info {geodesic_distance, ...}, shortest_paths, start_room.

Bytes are deterministic (the same episodes give the same file): floats rounded to 6 decimals (micrometres:
far below the 5 cm grid), keys sorted, compact separators, gzip with mtime 0 and no file name.
Fields the Episode dataclass does not model (start_room, extra info keys, shortest_paths, more goals) are kept
in Episode.extra and written back, so a foreign file round-trips.
"""
from __future__ import annotations

import dataclasses
import gzip
import hashlib
import io
import json
import os
import re
import zlib
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from nav_common.sim.episode import Episode, yaw_to_quat
from nav_common.errors import DatasetError

DECIMALS = 6
EPISODE_KEYS = ("episode_id", "scene_id", "start_position", "start_rotation", "info", "goals", "shortest_paths",
                "start_room")
_REQUIRED = ("episode_id", "scene_id", "start_position", "start_rotation", "goals")
_MODELLED = set(EPISODE_KEYS) - {"shortest_paths", "start_room"}  # the rest goes to Episode.extra


def _r(v: float) -> float:
    return round(float(v), DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0: one spelling per value


def _rvec(v) -> list[float]:
    return [_r(x) for x in v]


def _round_tree(x):
    """Round every float inside nested lists/dicts (shortest paths, extra info) the same way."""
    if isinstance(x, float):
        return _r(x)
    if isinstance(x, dict):
        return {k: _round_tree(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round_tree(v) for v in x]
    return x


def round_episode(ep: Episode) -> Episode:
    """The episode as it will read back from disk (generated episodes are stored rounded so that
    in-memory and on-disk datasets are identical)."""
    return dataclasses.replace(
        ep, start_position=_rvec(ep.start_position), start_rotation=_rvec(ep.start_rotation),
        goal_position=_rvec(ep.goal_position), goal_radius=None if ep.goal_radius is None else _r(ep.goal_radius),
        geodesic_distance=None if ep.geodesic_distance is None else _r(ep.geodesic_distance),
        shortest_path=None if ep.shortest_path is None else [_rvec(p) for p in ep.shortest_path],
        extra=_round_tree(ep.extra))


def scene_name(scene_id: str) -> str:
    """File-name stem for a scene's content file: habitat's basename for paths ("gibson/Pablo.glb" ->
    "Pablo"), a sanitised id for procedural scenes ("proc://train/3?seed=0" -> "train_3_seed_0")."""
    if scene_id.startswith("proc://"):
        return re.sub(r"[^A-Za-z0-9.-]+", "_", scene_id[len("proc://"):]).strip("_")
    return Path(scene_id).stem


def split_path(root: str | Path, split: str) -> Path:
    return Path(root) / split / f"{split}.json.gz"


# -- episode <-> habitat dict -----------------------------------------------------------------------------
def episode_to_json(ep: Episode) -> dict:
    extra = dict(ep.extra)
    info = {"geodesic_distance": None if ep.geodesic_distance is None else _r(ep.geodesic_distance),
            **extra.pop("info", {})}
    kept = extra.pop("goals", None) or [{}]  # the first goal is always the Episode's own (it may have been edited)
    goals = [dict(kept[0], position=ep.goal_position, radius=ep.goal_radius)] + list(kept[1:])
    goals = [dict(g, position=_rvec(g["position"]), radius=None if g.get("radius") is None else _r(g["radius"]))
             for g in goals]
    sp = extra.pop("shortest_paths", None)
    if sp is None and ep.shortest_path is not None:  # positions only: habitat's points without action/rotation
        sp = [[{"action": None, "position": p, "rotation": None} for p in ep.shortest_path]]
    d = {"episode_id": str(ep.episode_id), "scene_id": ep.scene_id, "start_position": _rvec(ep.start_position),
         "start_rotation": _rvec(ep.start_rotation), "info": _round_tree(info), "goals": goals,
         "shortest_paths": _round_tree(sp), "start_room": extra.pop("start_room", None)}
    d.update(_round_tree(extra))
    return d


def _vec(d: dict, key: str, n: int, where: str) -> list[float]:
    v = d.get(key)
    if not (isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in v)):
        raise DatasetError(f"{where}: {key!r} must be a list of {n} numbers, got {str(v)[:60]}")
    return [float(x) for x in v]


def episode_from_json(d, where: str) -> Episode:
    if not isinstance(d, dict):
        raise DatasetError(f"{where}: an episode must be a JSON object, got {type(d).__name__}")
    missing = [k for k in _REQUIRED if k not in d]
    if missing:
        raise DatasetError(f"{where}: missing key{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}")
    goals = d["goals"]
    if not (isinstance(goals, list) and goals and all(isinstance(g, dict) and "position" in g for g in goals)):
        raise DatasetError(f"{where}: 'goals' must be a non-empty list of {{position, radius}} objects")
    goal = _vec(goals[0], "position", 3, where)
    for g in goals[1:]:
        _vec(g, "position", 3, where)
    info = d.get("info") or {}
    if not isinstance(info, dict):
        raise DatasetError(f"{where}: 'info' must be an object")
    geo = info.get("geodesic_distance")
    radius = goals[0].get("radius")
    if not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in (geo, radius)):
        raise DatasetError(f"{where}: geodesic_distance and goal radius must be numbers or null")
    extra = {k: v for k, v in d.items() if k not in _MODELLED and not (k in ("shortest_paths", "start_room")
                                                                          and v is None)}
    info_extra = {k: v for k, v in info.items() if k != "geodesic_distance"}
    if info_extra:
        extra["info"] = info_extra
    if len(goals) > 1 or any(set(g) - {"position", "radius"} for g in goals):
        extra["goals"] = goals  # PointNav uses the first goal; the rest is kept to write back
    path = None
    sp = d.get("shortest_paths")
    if sp:  # habitat: a list of paths, each a list of {position, rotation, action}
        try:
            path = [[float(x) for x in pt["position"]] for pt in sp[0]]
        except (TypeError, KeyError, IndexError, ValueError):
            raise DatasetError(f"{where}: 'shortest_paths' must be lists of {{position, rotation, action}}") from None
        if len(sp) == 1 and all(isinstance(pt, dict) and pt.get("action") is None and pt.get("rotation") is None
                                and set(pt) <= {"action", "position", "rotation"} for pt in sp[0]):
            extra.pop("shortest_paths")  # positions only: Episode.shortest_path says it all
    return Episode(str(d["episode_id"]), str(d["scene_id"]), _vec(d, "start_position", 3, where),
                   _vec(d, "start_rotation", 4, where), goal, None if radius is None else float(radius),
                   None if geo is None else float(geo), path, extra)


# -- files ----------------------------------------------------------------------------------------------
def dumps(episodes: Iterable[Episode]) -> bytes:
    """Deterministic gzip bytes of {"episodes": [...]}."""
    try:
        text = json.dumps({"episodes": [episode_to_json(e) for e in episodes]}, sort_keys=True,
                          separators=(",", ":"), allow_nan=False)
    except ValueError as e:  # NaN / inf: not valid JSON, habitat could not read it
        raise DatasetError(f"cannot write episodes: {e} (a geodesic distance or position is NaN or infinite)") from None
    buf = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=buf, mtime=0, compresslevel=9) as f:
        f.write(text.encode())
    return buf.getvalue()


def _atomic_write(path: Path, data: bytes) -> None:
    """Readers (the trainer, a concurrent check) never see a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_split(root: str | Path, split: str, episodes: list[Episode], per_scene: bool = False) -> Path:
    """Write `{root}/{split}/{split}.json.gz` (and `content/{scene}.json.gz` with per_scene); returns the top file."""
    top = split_path(root, split)
    content = top.parent / "content"
    if content.is_dir():  # stale per-scene files of an earlier build would otherwise be read back
        for old in content.glob("*.json.gz"):
            old.unlink()
    if not per_scene:
        _atomic_write(top, dumps(episodes))
        return top
    by_scene: dict[str, list[Episode]] = {}
    for ep in episodes:
        by_scene.setdefault(ep.scene_id, []).append(ep)
    names = {}
    for sid in by_scene:
        n = scene_name(sid)
        if n in names:
            raise DatasetError(f"{top}: scenes {names[n]!r} and {sid!r} would share content file {n}.json.gz")
        names[n] = sid
        _atomic_write(content / f"{n}.json.gz", dumps(by_scene[sid]))
    _atomic_write(top, dumps([]))
    return top


def _load_json(path: Path) -> dict:
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise DatasetError(f"{path}: cannot read: {e.strerror or e}") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as e:
            raise DatasetError(f"{path}: corrupt gzip data ({e})") from None
    elif path.suffix == ".gz":
        raise DatasetError(f"{path}: not a gzip file (habitat episode files are gzipped JSON)")
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict) or "episodes" not in data:
        raise DatasetError(f"{path}: not a habitat episode file (no top-level \"episodes\" list)")
    if not isinstance(data["episodes"], list):
        raise DatasetError(f"{path}: \"episodes\" must be a list")
    return data


def read_episodes_file(path: str | Path) -> list[Episode]:
    """One json(.gz) file; a top file with no episodes and a sibling content/ folder reads the content files."""
    path = Path(path)
    data = _load_json(path)
    eps = [episode_from_json(d, f"{path}: episode #{i}") for i, d in enumerate(data["episodes"])]
    content = path.parent / "content"
    if not eps and content.is_dir():
        for f in sorted(content.glob("*.json.gz")):  # habitat reads content files by scene name
            eps += [episode_from_json(d, f"{f}: episode #{i}") for i, d in enumerate(_load_json(f)["episodes"])]
    return eps


def read_split(path_or_root: str | Path, split: str | None = None) -> list[Episode]:
    """A split by file, by split folder (`root/train`) or by root and split name."""
    p = Path(path_or_root)
    if split is not None:
        p = split_path(p, split)
    elif p.is_dir():
        p = p / f"{p.name}.json.gz"
    if not p.is_file():
        raise DatasetError(f"{p}: no such episode file")
    return read_episodes_file(p)


# -- demonstrations -------------------------------------------------------------------------------------
def shortest_path_points(ep: Episode, actions: np.ndarray, positions: np.ndarray, turn_deg: float) -> list[dict]:
    """habitat's ShortestPathPoint list: the state before each expert action, and the action (STOP last)."""
    yaw, pts = ep.start_yaw, []
    for a, p in zip(actions.tolist(), positions):
        pts.append({"action": int(a), "position": _rvec(p), "rotation": _rvec(yaw_to_quat(yaw))})
        yaw += np.radians(turn_deg) * (1 if a == 2 else -1 if a == 3 else 0)  # TURN_LEFT=2, TURN_RIGHT=3
    return pts


def _cache_key(episodes: list[Episode], env_cfg) -> str:
    h = hashlib.sha256(dumps(episodes))
    h.update(json.dumps(dataclasses.asdict(env_cfg), sort_keys=True, default=str).encode())
    return h.hexdigest()


def _save_demos(path: Path, key: str, demos: list[dict], rendered: bool) -> None:
    """Arrays only (no pickle): episodes concatenated along time, `offsets` marks their boundaries."""
    lengths = np.array([len(d["actions"]) for d in demos], np.int64)
    arrays = {"key": np.array(key), "rendered": np.array(rendered),
              "episode_ids": np.array([d["episode_id"] for d in demos], dtype=str),
              "offsets": np.concatenate([[0], np.cumsum(lengths)]),
              "actions": np.concatenate([d["actions"] for d in demos]).astype(np.int64),
              "positions": np.concatenate([d["positions"] for d in demos]).astype(np.float64)}  # L+1 rows each
    for k in sorted(demos[0]["obs"]):
        arrays[f"obs_{k}"] = np.concatenate([d["obs"][k] for d in demos])
    for k in sorted(demos[0]["metrics"]):
        if all(isinstance(d["metrics"].get(k), (int, float, np.number)) for d in demos):
            arrays[f"metric_{k}"] = np.array([float(d["metrics"][k]) for d in demos])
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _atomic_write(path, buf.getvalue())


def _load_demos(path: Path, key: str, render: bool, scene_id: str) -> list[dict] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or (render and not bool(z["rendered"])):
                return None
            off, ids = z["offsets"], z["episode_ids"]
            obs = {k[4:]: z[k] for k in z.files if k.startswith("obs_")}
            met = {k[7:]: z[k] for k in z.files if k.startswith("metric_")}
            acts, pos = z["actions"], z["positions"]
    except (OSError, KeyError, ValueError, zlib.error):
        return None  # unreadable or older cache: rebuild it
    return [{"episode_id": str(ids[i]), "scene_id": scene_id, "actions": acts[off[i]:off[i + 1]],
             "positions": pos[off[i] + i:off[i + 1] + i + 1], "obs": {k: v[off[i]:off[i + 1]] for k, v in obs.items()},
             "metrics": {k: float(v[i]) for k, v in met.items()}} for i in range(len(ids))]


def build_demonstrations(episodes: list[Episode], scenes, env_cfg, out_dir: str | Path | None = None,
                         render: bool = True, progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Run the shortest-path expert on each episode -> [{episode_id, scene_id, obs, actions, positions,
    metrics}] in input order (obs = {} unless render). With out_dir, each scene's demonstrations are cached
    in `{out_dir}/{scene}.npz`, keyed by the episodes and env config, and reused when they match."""
    from nav_common.sim.expert import demonstrate  # imported late: the expert needs the env, the I/O does not

    by_scene: dict[str, list[int]] = {}
    for i, ep in enumerate(episodes):
        by_scene.setdefault(ep.scene_id, []).append(i)
    out: list[dict | None] = [None] * len(episodes)
    done = 0
    for sid, idx in by_scene.items():
        eps = [episodes[i] for i in idx]
        path = Path(out_dir) / f"{scene_name(sid)}.npz" if out_dir is not None else None
        key = _cache_key(eps, env_cfg)
        demos = _load_demos(path, key, render, sid) if path is not None and path.is_file() else None
        if demos is None:
            demos = []
            for ep in eps:
                d = demonstrate(ep, scenes, env_cfg, render=render)
                demos.append({"episode_id": ep.episode_id, "scene_id": sid, "actions": np.asarray(d.actions, np.int64),
                              "positions": np.asarray(d.positions, np.float64), "obs": dict(d.obs) if render else {},
                              "metrics": dict(d.metrics)})
                done += 1
                if progress:
                    progress(done, len(episodes))
            if path is not None and demos:
                _save_demos(path, key, demos, render)
        else:
            done += len(eps)
            if progress:
                progress(done, len(episodes))
        for i, d in zip(idx, demos):
            out[i] = d
    return out  # type: ignore[return-value]


def attach_shortest_paths(episodes: list[Episode], scenes, env_cfg, progress=None) -> list[Episode]:
    """Episodes with habitat's `shortest_paths` (the expert's actions and states) filled in."""
    demos = build_demonstrations(episodes, scenes, env_cfg, render=False, progress=progress)
    out = []
    for ep, d in zip(episodes, demos):
        pts = shortest_path_points(ep, d["actions"], d["positions"], env_cfg.turn_angle)
        out.append(dataclasses.replace(ep, shortest_path=[p["position"] for p in pts],
                                       extra={**ep.extra, "shortest_paths": [pts]}))
    return out
