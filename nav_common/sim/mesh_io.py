"""Scene mesh import/export: one Y-up ``trimesh.Trimesh`` with per-face RGBA colours.

Every loaded mesh carries ``visual.face_colors`` so the RGB sensor can render it without
materials: glTF/OBJ base colours, vertex colours and textures (sampled at each face's UV
centroid) are baked per face; faces with no colour source get a grey shade from their normal.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from trimesh.visual.color import ColorVisuals

from nav_common.errors import SceneError

SUPPORTED_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply")

# File Z-up -> habitat Y-up: (x, y, z) -> (x, z, -y), a -90 degree turn about X (det +1).
_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_LIGHT = np.array([0.35, 0.85, 0.4]) / np.linalg.norm([0.35, 0.85, 0.4])


def load_mesh(path: str | Path, up_axis: str = "y") -> trimesh.Trimesh:
    """Load a glb/gltf/obj/ply scene as a single Y-up mesh with per-face colours.

    ``up_axis`` is the file's up axis: "y" (glTF convention, e.g. stage_floor1.glb) or "z"
    (e.g. habitat's simple_room.glb, MP3D). Node transforms are applied before concatenation.
    """
    p = Path(path)
    if up_axis not in ("y", "z"):
        raise SceneError(f"up_axis must be 'y' or 'z', got {up_axis!r}")
    if not p.is_file():
        raise SceneError(f"scene file {p} does not exist; check the path "
                         f"(relative paths resolve from {Path.cwd()})")
    ext = p.suffix.lower()
    if ext == ".navmesh":
        raise SceneError(f"{p.name} is a navmesh, not a scene mesh; read it with nav_common.sim.navmesh.read_navmesh "
                         "(NavMesh.extrude_walls gives a renderable mesh)")
    if ext not in SUPPORTED_EXTENSIONS:
        raise SceneError(f"{p.name}: unsupported scene format {ext or '(no extension)'!r}; "
                         f"convert it to one of {', '.join(SUPPORTED_EXTENSIONS)}")
    try:
        scene = trimesh.load_scene(str(p), file_type=ext[1:], process=False)
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, struct.error, ...)
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        raise SceneError(f"{p.name} could not be parsed as {ext[1:]} ({type(exc).__name__}: {reason}); "
                         "the file is damaged or not really that format, re-export it") from exc

    verts, faces, colors, base = [], [], [], 0
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue  # cameras, lights, point clouds and empty primitives carry no surface
        f = np.asarray(geom.faces, np.int64)
        if np.linalg.det(transform[:3, :3]) < 0:
            f = f[:, ::-1]  # mirrored node: keep front faces front (glTF spec)
        verts.append(trimesh.transform_points(geom.vertices, transform))
        faces.append(f + base)
        colors.append(_source_face_colors(geom))
        base += len(geom.vertices)
    if not faces:
        raise SceneError(f"{p.name} contains no triangles (only points, cameras or empty meshes); "
                         "export the scene geometry as a triangle mesh")

    v = np.concatenate(verts)
    if up_axis == "z":
        v = v @ _Z_UP_TO_Y_UP.T
    f = np.concatenate(faces)
    rgba = np.concatenate(colors)
    mesh = trimesh.Trimesh(v, f, process=False)
    # Fallback shade is computed in the Y-up frame so floors look alike whatever the file's axis.
    missing = rgba[:, 3] == 0
    if missing.any():
        rgba[missing] = normal_shade(mesh.face_normals[missing])
    mesh.visual = ColorVisuals(mesh, face_colors=rgba)
    mesh.merge_vertices()  # weld UV/normal seams so closed parts are watertight; faces keep colours
    mesh.metadata["source"] = str(p)
    return mesh


def normal_shade(normals: np.ndarray) -> np.ndarray:
    """Deterministic grey (N,4) uint8 from unit normals: Lambert-like shade plus a faint axis tint,
    so differently oriented untextured faces stay distinguishable to an RGB sensor."""
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    shade = 110.0 + 90.0 * (0.5 + 0.5 * (n @ _LIGHT))
    rgb = shade[:, None] + 12.0 * n  # x tints red, y green, z blue
    out = np.empty((len(n), 4), np.uint8)
    out[:, :3] = np.clip(np.round(rgb), 0, 255)
    out[:, 3] = 255
    return out


def _source_face_colors(geom: trimesh.Trimesh) -> np.ndarray:
    """(F,4) uint8 colours from the geometry's own visuals; alpha 0 marks 'no colour source'.

    glTF rule: colour = baseColorFactor * baseColorTexture(uv) * COLOR_0, each term optional.
    """
    nf = len(geom.faces)
    vis = geom.visual
    if isinstance(vis, ColorVisuals):
        if vis.kind == "face":
            return np.asarray(vis.face_colors, np.uint8).copy()
        if vis.kind == "vertex":
            return _vertex_to_face(np.asarray(vis.vertex_colors), geom.faces)
        return np.zeros((nf, 4), np.uint8)

    rgba = np.ones((nf, 4))
    found = False
    mat = getattr(vis, "material", None)
    if mat is not None and hasattr(mat, "to_pbr") and not hasattr(mat, "baseColorFactor"):
        mat = mat.to_pbr()  # SimpleMaterial (OBJ/MTL): diffuse -> factor, image -> texture
    factor = getattr(mat, "baseColorFactor", None)
    if factor is not None:
        rgba *= np.asarray(factor, np.float64)[:4] / 255.0
        found = True
    image = getattr(mat, "baseColorTexture", None)
    uv = getattr(vis, "uv", None)
    if image is not None and uv is not None and len(uv) == len(geom.vertices):
        centroid = np.asarray(uv, np.float64)[geom.faces].mean(axis=1)
        rgba *= _sample_nearest(image, centroid) / 255.0
        found = True
    vcol = getattr(vis, "vertex_attributes", {}).get("color")  # glTF COLOR_0 beside a material
    if vcol is not None and len(vcol) == len(geom.vertices):
        rgba *= _vertex_to_face(np.asarray(vcol), geom.faces).astype(np.float64) / 255.0
        found = True
    if not found:
        return np.zeros((nf, 4), np.uint8)
    out = np.clip(np.round(rgba * 255.0), 0, 255).astype(np.uint8)
    out[:, 3] = np.maximum(out[:, 3], 1)  # keep 'has colour' distinct from the alpha-0 sentinel
    return out


def _sample_nearest(image, uv: np.ndarray) -> np.ndarray:
    """(N,4) float RGBA of the texel containing each UV (trimesh UVs: origin bottom-left, REPEAT wrap)."""
    img = np.asarray(image.convert("RGBA"), np.float64)
    h, w = img.shape[:2]
    col = np.floor(uv[:, 0] * w).astype(np.int64) % w
    row = np.floor((1.0 - uv[:, 1]) * h).astype(np.int64) % h
    return img[row, col]


def _vertex_to_face(vcol: np.ndarray, faces: np.ndarray) -> np.ndarray:
    c = np.asarray(vcol)
    if c.dtype.kind == "f":  # glTF float colours in [0, 1]
        c = np.clip(np.round(c * 255.0), 0, 255)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((len(c), 1), 255)], axis=1)
    out = np.round(c[:, :4].astype(np.float64)[faces].mean(axis=1)).astype(np.uint8)
    out[:, 3] = np.maximum(out[:, 3], 1)
    return out


def face_colors_of(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F,4) uint8 face colours of any trimesh mesh, with the same fallbacks as ``load_mesh``."""
    rgba = _source_face_colors(mesh)
    missing = rgba[:, 3] == 0
    if missing.any():
        rgba[missing] = normal_shade(mesh.face_normals[missing])
    return rgba


def export_glb(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Write ``mesh`` (Y-up) as a binary glTF that ``load_mesh(path)`` reads back unchanged.

    glTF has no per-face colours, so each face gets its own three vertices carrying the face's
    colour as COLOR_0 (the vertex count triples; geometry and colours survive exactly).
    """
    p = Path(path)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SceneError(f"cannot export {p.name}: the mesh has no triangles")
    if p.suffix.lower() != ".glb":
        raise SceneError(f"export_glb writes binary glTF: name the file *.glb, not {p.name!r}")
    if not p.parent.is_dir():
        raise SceneError(f"cannot export {p.name}: folder {p.parent} does not exist; create it first")
    rgba = face_colors_of(mesh)
    tri = np.asarray(mesh.vertices, np.float64)[mesh.faces].reshape(-1, 3)
    out = trimesh.Trimesh(tri, np.arange(len(tri)).reshape(-1, 3),
                          vertex_colors=np.repeat(rgba, 3, axis=0), process=False)
    p.write_bytes(trimesh.exchange.gltf.export_glb(trimesh.Scene(out)))
    return p
