"""Scene sets from files: command-line scene arguments -> scene ids, and the scene files a dataset records.

    resolve_scene_args(["a.glb", "scenes/", "gibson/*.glb", "TEEsavR23oF"], scene_dir, config)  -> scene ids

An argument is a scene file (.glb .gltf .obj .ply, or a .navmesh alone), a folder (every scene file in it,
recursively; a .navmesh beside a mesh of the same stem is that mesh's navigability, not a scene of its own), a
glob, a habitat `*.scene_dataset_config.json` (all its stages), or a bare scene id that such a config resolves
(HM3D/MP3D style: "TEEsavR23oF", "00800-TEEsavR23oF" or the stage's relative path). Ids are paths relative to
`scene_dir` when the file lies under it (habitat's convention: the dataset is portable, consumers pass the same
scene dir), else absolute paths (resolvable from anywhere on this machine).

A built dataset records every scene's files and SHA-256 (`scene_records`); `verify_scenes` refuses a scene whose
mesh or navmesh changed since: its episodes and stored fields were measured on the old geometry.
"""
from __future__ import annotations

import glob
import json
from pathlib import Path

from nav_common.files import sha256_file
from nav_common.errors import DatasetError, SceneError
from nav_common.sim.scenes import MESH_SUFFIXES, resolve_scene_file

SCENE_SUFFIXES = MESH_SUFFIXES + (".navmesh",)
CONFIG_SUFFIX = ".scene_dataset_config.json"


def _is_scene(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in SCENE_SUFFIXES


def _folder_scenes(folder: Path) -> list[Path]:
    files = sorted(p for p in folder.rglob("*") if _is_scene(p))
    meshes = {p.with_suffix("") for p in files if p.suffix.lower() != ".navmesh"}
    # x.navmesh beside x.glb is x.glb's navigability; a navmesh alone is a scene (walls extruded around it)
    return [p for p in files if p.suffix.lower() != ".navmesh" or p.with_suffix("") not in meshes]


def read_scene_dataset_config(path: str | Path) -> dict[str, Path]:
    """habitat's scene dataset config: {scene id: stage file} for every stage its `stages.paths` globs match.
    Each stage answers to its file stem without '.basis' (HM3D's "TEEsavR23oF"), its folder name
    ("00800-TEEsavR23oF") and its path relative to the config."""
    path = Path(path)
    try:
        cfg = json.loads(path.read_text())
        globs = cfg.get("stages", {}).get("paths", {})
    except (OSError, ValueError, AttributeError) as e:
        raise SceneError(f"{path}: not a habitat scene dataset config ({type(e).__name__}: {e})") from None
    if not isinstance(globs, dict):
        raise SceneError(f"{path}: 'stages.paths' must map a file suffix to globs")
    out: dict[str, Path] = {}
    for suffix, pats in globs.items():
        if suffix.lower() not in MESH_SUFFIXES:
            continue  # .json stage configs name their render asset; not read here
        for pat in pats if isinstance(pats, list) else [pats]:
            for f in sorted(glob.glob(str(path.parent / pat), recursive=True)):
                f = Path(f)
                if f.is_dir():
                    continue
                stem = f.name[: -len(f.suffix)].removesuffix(".basis")
                for key in (stem, f.parent.name, f.relative_to(path.parent).as_posix()):
                    out.setdefault(key, f)
    if not out:
        raise SceneError(f"{path}: its stages.paths match no .glb/.gltf/.obj/.ply file under {path.parent}")
    return out


def _config_in(scene_dir) -> Path | None:
    if scene_dir is None:
        return None
    found = sorted(Path(scene_dir).glob(f"*{CONFIG_SUFFIX}"))
    return found[0] if found else None


def scene_id_for(path: Path, scene_dir) -> str:
    path = path.resolve()
    if scene_dir is not None:
        try:
            return path.relative_to(Path(scene_dir).resolve()).as_posix()
        except ValueError:
            pass
    return str(path)


def resolve_scene_args(items: list[str], scene_dir=None, config=None, what: str = "--train-scenes") -> list[str]:
    """Scene ids, in argument order (a folder or glob in sorted order), each once."""
    cfg_path = Path(config) if config else _config_in(scene_dir)
    stages = None
    paths: list[Path] = []
    for item in items:
        p = Path(item)
        cands = [p] + ([Path(scene_dir) / p] if scene_dir is not None and not p.is_absolute() else [])
        hit = next((c for c in cands if c.exists()), None)
        if hit is not None and hit.is_dir():
            found = _folder_scenes(hit)
            if not found:
                raise SceneError(f"{what} {item}: the folder holds no {'/'.join(SCENE_SUFFIXES)} file")
            paths += found
        elif hit is not None and hit.name.endswith(CONFIG_SUFFIX):
            paths += sorted(set(read_scene_dataset_config(hit).values()))
        elif hit is not None:
            if hit.suffix.lower() not in SCENE_SUFFIXES:
                raise SceneError(f"{what} {item}: not a scene file (expected {'/'.join(SCENE_SUFFIXES)}, a folder, "
                                 f"a glob or a {CONFIG_SUFFIX})")
            paths.append(hit)
        elif any(ch in item for ch in "*?["):
            found = sorted({Path(f) for c in cands for f in glob.glob(str(c), recursive=True) if _is_scene(Path(f))})
            if not found:
                raise SceneError(f"{what} {item}: the glob matches no scene file")
            paths += found
        else:
            if cfg_path is not None and stages is None:
                stages = read_scene_dataset_config(cfg_path)
            if stages is not None and item in stages:
                paths.append(stages[item])
                continue
            bare = "/" not in item and p.suffix.lower() not in SCENE_SUFFIXES
            hint = f"; {cfg_path.name} has no scene {item!r}" if cfg_path and bare else (
                "; bare scene ids need a habitat *.scene_dataset_config.json (--scene-dataset or in --scene-dir)"
                if bare else "")
            raise SceneError(f"{what} {item}: no such file or folder{' under --scene-dir ' + str(scene_dir) if scene_dir else ''}{hint}")
    out: dict[str, None] = {}
    for f in paths:
        out.setdefault(scene_id_for(f, scene_dir), None)
    return list(out)


# -- recorded scene files ---------------------------------------------------------------------------------
def _files_of(scene_id: str, scene_dir) -> list[Path]:
    """The files a scene's geometry comes from: the mesh and, when there is one, its sibling navmesh."""
    path = resolve_scene_file(scene_id, scene_dir)
    side = path.with_suffix(".navmesh")
    return [path] + ([side] if path.suffix.lower() != ".navmesh" and side.is_file() else [])


def scene_records(scene_ids, scene_dir=None) -> dict[str, dict]:
    """{scene id: {file name: sha256}} for every file-backed scene (procedural ids are their own definition)."""
    out = {}
    for sid in scene_ids:
        if sid.startswith("proc://"):
            continue
        out[sid] = {f.name: sha256_file(f) for f in _files_of(sid, scene_dir)}
    return out


def verify_scenes(records: dict, scene_dir=None, where: str = "dataset") -> None:
    """DatasetError (one line) for a recorded scene whose files are missing or changed."""
    for sid, files in records.items():
        try:
            now = {f.name: sha256_file(f) for f in _files_of(sid, scene_dir)}
        except SceneError as e:
            raise DatasetError(f"{where}: {e} (the dataset was built on it)") from None
        for name, digest in files.items():
            if now.get(name) != digest:
                state = "is gone" if name not in now else "changed"
                raise DatasetError(f"{where}: scene file {name} of {sid!r} {state} since the dataset was built "
                                   "(its episodes and fields were measured on the old one): restore it or rebuild "
                                   "with nav-dataset build")
        extra = set(now) - set(files)
        if extra:
            raise DatasetError(f"{where}: {sorted(extra)[0]} appeared beside {sid!r} since the dataset was built "
                               "(it changes navigability): remove it or rebuild with nav-dataset build")
