"""PointNav episode files in habitat's exact schema (expert demonstrations: nav_common.data.demos).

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
import io
import json
import re
import zlib
from pathlib import Path
from typing import Iterable


from nav_common.sim.episode import Episode
from nav_common.errors import DatasetError
from nav_common.files import atomic_write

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
    return Path(scene_id.partition("?")[0]).stem  # file ids may carry loading options: "a.glb?up=z"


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


def write_split(root: str | Path, split: str, episodes: list[Episode], per_scene: bool = False) -> Path:
    """Write `{root}/{split}/{split}.json.gz` (and `content/{scene}.json.gz` with per_scene); returns the top file."""
    top = split_path(root, split)
    content = top.parent / "content"
    if content.is_dir():  # stale per-scene files of an earlier build would otherwise be read back
        for old in content.glob("*.json.gz"):
            old.unlink()
    if not per_scene:
        atomic_write(top, dumps(episodes))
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
        atomic_write(content / f"{n}.json.gz", dumps(by_scene[sid]))
    atomic_write(top, dumps([]))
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
