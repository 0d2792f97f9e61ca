"""Resolve a scene_id to a renderable mesh and a navigability grid.

scene_id forms:
  proc://FAMILY/INDEX?seed=S[&size=..&clutter=..]   procedural, rebuilt bit-for-bit from the id
  path/to/scene.glb|.gltf|.obj|.ply                  a mesh file; a sibling .navmesh decides navigability
  path/to/scene.navmesh                              navmesh only: walls are extruded around it
Relative paths resolve against `scene_dir` (habitat episode files store paths like
"data/scene_datasets/gibson/Pablo.glb"; only the file name is tried as a fallback).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import trimesh

from nav_common.errors import SceneError
from nav_common.sim.navgrid import AgentSpec, NavGrid, build_navgrid

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply")


@dataclass
class SceneAsset:
    scene_id: str
    mesh: trimesh.Trimesh
    grid: NavGrid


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


def load_scene(scene_id: str, scene_dir: str | Path | None = None, up_axis: str = "y", cell: float = 0.05,
               agent: AgentSpec | None = None) -> SceneAsset:
    if scene_id.startswith("proc://"):
        from nav_common.sim.procgen import generate_scene, parse_scene_id

        mesh = generate_scene(parse_scene_id(scene_id))
        return SceneAsset(scene_id, mesh, build_navgrid(mesh, cell, agent))
    suffix = Path(scene_id).suffix.lower()
    if suffix not in MESH_SUFFIXES + (".navmesh",):
        raise SceneError(f"unknown scene id {scene_id!r}: expected proc://FAMILY/INDEX?seed=S or a "
                         f"{'/'.join(MESH_SUFFIXES + ('.navmesh',))} file")
    path = _resolve(scene_id, scene_dir)
    from nav_common.sim.navmesh import read_navmesh

    if suffix == ".navmesh":
        nm = read_navmesh(path)
        return SceneAsset(scene_id, nm.extrude_walls(), build_navgrid(None, cell, agent, navmesh=nm))
    from nav_common.sim.mesh_io import load_mesh

    mesh = load_mesh(path, up_axis=up_axis)
    sidecar = path.with_suffix(".navmesh")
    nm = read_navmesh(sidecar) if sidecar.is_file() else None
    return SceneAsset(scene_id, mesh, build_navgrid(mesh, cell, agent, navmesh=nm))


class SceneLibrary:
    """Loads each scene once per process (grids take ~0.1-1 s to build)."""

    def __init__(self, scene_dir: str | Path | None = None, up_axis: str = "y", cell: float = 0.05,
                 agent: AgentSpec | None = None):
        self.scene_dir, self.up_axis, self.cell, self.agent = scene_dir, up_axis, cell, agent
        self._assets: dict[str, SceneAsset] = {}

    def get(self, scene_id: str) -> SceneAsset:
        if scene_id not in self._assets:
            self._assets[scene_id] = load_scene(scene_id, self.scene_dir, self.up_axis, self.cell, self.agent)
        return self._assets[scene_id]

    def add(self, asset: SceneAsset) -> None:
        self._assets[asset.scene_id] = asset
