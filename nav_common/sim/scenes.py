"""Resolve a scene_id to a renderable mesh and a navigability grid.

scene_id forms:
  proc://FAMILY/INDEX?seed=S[&size=..&clutter=..]   procedural, rebuilt bit-for-bit from the id
  path/to/scene.glb|.gltf|.obj|.ply                  a mesh file; a sibling .navmesh decides navigability
  path/to/scene.navmesh                              navmesh only: walls are extruded around it
  path/to/scene.glb?up=z[&stray=drop]                a mesh file with its loading options fixed by the id
                                                     (nav-dataset build --up-axis/--drop-stray writes these, so
                                                     every consumer loads the scene the build measured)
Relative paths resolve against `scene_dir` (habitat episode files store paths like
"data/scene_datasets/gibson/Pablo.glb"; only the file name is tried as a fallback).

Mesh files are read with `up_axis` ("auto" by default: mesh_io.detect_up_axis; procedural scenes and
navmeshes are Y-up by construction and ignore it). Geometry far from the rest of a file (a stray
triangle) gives a SceneWarning, or a SceneError when it makes the grid exceed `max_cells`;
`drop_stray=True` removes it.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import trimesh

from nav_common.errors import SceneError, SceneWarning
from nav_common.sim.navgrid import MAX_GRID_CELLS, AgentSpec, NavGrid, build_navgrid
from nav_common.sim.navmesh import read_navmesh
from nav_common.sim.mesh_io import drop_stray_parts, find_stray_parts, load_mesh
from nav_common.sim.procgen import generate_scene, parse_scene_id

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply")


@dataclass
class SceneAsset:
    scene_id: str
    mesh: trimesh.Trimesh
    grid: NavGrid


_OPTIONS = {"up": ("y", "z"), "stray": ("drop",)}


def file_scene_options(scene_id: str) -> tuple[str, dict[str, str]]:
    """(path part, {option: value}) of a file scene id; "a.glb?up=z&stray=drop" -> ("a.glb", {up: z, stray: drop})."""
    path, sep, query = scene_id.partition("?")
    opts: dict[str, str] = {}
    for part in query.split("&") if sep else ():
        k, _, v = part.partition("=")
        if k not in _OPTIONS or v not in _OPTIONS[k] or k in opts:
            raise SceneError(f"bad scene id {scene_id!r}: unknown or repeated option {part!r} "
                             "(file scene ids take ?up=y|z and &stray=drop)")
        opts[k] = v
    return path, opts


def with_options(scene_id: str, up_axis: str = "auto", drop_stray: bool = False) -> str:
    """The file scene id that loads with these options whatever the consumer's defaults ("auto", keep strays)."""
    q = ([f"up={up_axis}"] if up_axis != "auto" else []) + (["stray=drop"] if drop_stray else [])
    return scene_id + ("?" + "&".join(q) if q else "")


def resolve_scene_file(scene_id: str, scene_dir: str | Path | None = None) -> Path:
    """The file a (non-procedural) scene id names; SceneError when it is not found."""
    return _resolve(file_scene_options(scene_id)[0], scene_dir)


def _resolve(scene_id: str, scene_dir: str | Path | None) -> Path:
    p = Path(scene_id)
    candidates = [p] if p.is_absolute() else []
    if scene_dir is not None and not p.is_absolute():
        candidates += [Path(scene_dir) / p, Path(scene_dir) / p.name]
    if not p.is_absolute():
        candidates.append(p)
    for c in candidates:
        if c.is_file():
            return c
    where = f" under scene_dir {scene_dir}" if scene_dir else " (set scene_dir to the folder holding scene files)"
    raise SceneError(f"scene file {scene_id!r} not found{where}")


def load_scene(scene_id: str, scene_dir: str | Path | None = None, up_axis: str = "auto", cell: float = 0.05,
               agent: AgentSpec | None = None, drop_stray: bool = False,
               max_cells: int = MAX_GRID_CELLS) -> SceneAsset:
    if scene_id.startswith("proc://"):
        mesh = generate_scene(parse_scene_id(scene_id))
        return SceneAsset(scene_id, mesh, build_navgrid(mesh, cell, agent, max_cells=max_cells))
    file_id, opts = file_scene_options(scene_id)
    up_axis, drop_stray = opts.get("up", up_axis), drop_stray or "stray" in opts
    suffix = Path(file_id).suffix.lower()
    if suffix not in MESH_SUFFIXES + (".navmesh",):
        raise SceneError(f"unknown scene id {scene_id!r}: expected proc://FAMILY/INDEX?seed=S or a "
                         f"{'/'.join(MESH_SUFFIXES + ('.navmesh',))} file")
    path = _resolve(file_id, scene_dir)

    if suffix == ".navmesh":
        nm = read_navmesh(path)
        return SceneAsset(scene_id, nm.extrude_walls(), build_navgrid(None, cell, agent, navmesh=nm,
                                                                      max_cells=max_cells))

    mesh = load_mesh(path, up_axis=up_axis)
    if drop_stray:
        mesh = drop_stray_parts(mesh)
    else:
        stray = find_stray_parts(mesh)
        if stray is not None and _cells(mesh, cell) <= max_cells:  # too many cells: build_navgrid says so
            warnings.warn(f"{path.name}: {stray.describe()}; they widen the grid to "
                          f"{mesh.extents[0]:.0f} × {mesh.extents[2]:.0f} m: drop them with drop_stray=True "
                          "(--drop-stray)", SceneWarning, stacklevel=2)
    sidecar = path.with_suffix(".navmesh")
    nm = read_navmesh(sidecar) if sidecar.is_file() else None
    return SceneAsset(scene_id, mesh, build_navgrid(mesh, cell, agent, navmesh=nm, max_cells=max_cells))


def _cells(mesh: trimesh.Trimesh, cell: float) -> float:
    ext = mesh.extents
    return (ext[0] / cell + 5) * (ext[2] / cell + 5)


class SceneLibrary:
    """Loads each scene once per process (grids take ~0.1-1 s to build), all with the same loading options."""

    def __init__(self, scene_dir: str | Path | None = None, up_axis: str = "auto", cell: float = 0.05,
                 agent: AgentSpec | None = None, drop_stray: bool = False, max_cells: int = MAX_GRID_CELLS):
        self.scene_dir, self.up_axis, self.cell, self.agent = scene_dir, up_axis, cell, agent
        self.drop_stray, self.max_cells = drop_stray, max_cells
        self._assets: dict[str, SceneAsset] = {}

    def get(self, scene_id: str) -> SceneAsset:
        if scene_id not in self._assets:
            self._assets[scene_id] = load_scene(scene_id, self.scene_dir, self.up_axis, self.cell, self.agent,
                                                self.drop_stray, self.max_cells)
        return self._assets[scene_id]

    def add(self, asset: SceneAsset) -> None:
        self._assets[asset.scene_id] = asset
