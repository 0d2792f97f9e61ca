"""Scene mesh import/export: one Y-up ``trimesh.Trimesh`` with per-face RGBA colours.

Every loaded mesh carries ``visual.face_colors`` so the RGB sensor can render it without
materials: glTF/OBJ base colours, vertex colours and textures (sampled at each face's UV
centroid) are baked per face; faces with no colour source get a grey shade from their normal.
Careless files are caught here: non-finite vertices (SceneError), a wrong or unknown up axis
(``up_axis="auto"`` and a warning), parts far from the rest of the scene (``find_stray_parts``).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from trimesh.visual.color import ColorVisuals

from nav_common.errors import SceneError, SceneWarning
from nav_common.sim.settings import UP_AXES  # noqa: F401  (re-exported)

SUPPORTED_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply")
# A face is horizontal for the up-axis vote when its normal is within ~26 degrees of the axis.
_HORIZONTAL_COS = 0.9
# The given axis "looks wrong" when the other one holds this many times more horizontal area.
_WRONG_AXIS_RATIO = 1.5
# Parts of a scene separated from the rest by this much empty space (m, along X or Z) are "stray".
STRAY_GAP = 10.0

# File Z-up -> habitat Y-up: (x, y, z) -> (x, z, -y), a -90 degree turn about X (det +1).
_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_LIGHT = np.array([0.35, 0.85, 0.4]) / np.linalg.norm([0.35, 0.85, 0.4])


def load_mesh(path: str | Path, up_axis: str = "auto") -> trimesh.Trimesh:
    """Load a glb/gltf/obj/ply scene as a single Y-up mesh with per-face colours.

    ``up_axis`` is the file's up axis: "y" (glTF convention, e.g. stage_floor1.glb), "z" (e.g.
    habitat's simple_room.glb, MP3D) or "auto" (``detect_up_axis``; a SceneWarning when it is a
    close call). A given axis that the geometry contradicts gives a SceneWarning. The axis used is
    in ``mesh.metadata["up_axis"]``. Node transforms are applied before concatenation.
    """
    p = Path(path)
    if up_axis not in UP_AXES:
        raise SceneError(f"up_axis must be one of {', '.join(UP_AXES)}, got {up_axis!r}")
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
    f = np.concatenate(faces)
    require_finite(v, f, p.name)
    up_axis = _choose_up_axis(v, f, up_axis, p.name)
    if up_axis == "z":
        v = v @ _Z_UP_TO_Y_UP.T
    rgba = np.concatenate(colors)
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.remove_unreferenced_vertices()  # a NaN vertex no face uses must not poison the bounds
    # Fallback shade is computed in the Y-up frame so floors look alike whatever the file's axis.
    missing = rgba[:, 3] == 0
    if missing.any():
        rgba[missing] = normal_shade(mesh.face_normals[missing])
    mesh.visual = ColorVisuals(mesh, face_colors=rgba)
    mesh.merge_vertices()  # weld UV/normal seams so closed parts are watertight; faces keep colours
    mesh.metadata["source"] = str(p)
    mesh.metadata["up_axis"] = up_axis
    return mesh


def require_finite(vertices: np.ndarray, faces: np.ndarray, name: str) -> None:
    """SceneError naming the file when a face uses a NaN or infinite vertex.

    Such faces are not dropped: a missing wall triangle would silently become a doorway, so a
    re-export is the only sound fix. Vertices no face uses are harmless and ignored.
    """
    v = np.asarray(vertices, np.float64)
    bad = ~np.isfinite(v).all(axis=1)
    if not bad.any():
        return
    f = np.asarray(faces, np.int64)
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    n_bad, n_faces = int((bad & used).sum()), int(bad[f].any(axis=1).sum())
    if n_bad:
        what = f"{n_bad} vertex is" if n_bad == 1 else f"{n_bad} vertices are"
        raise SceneError(f"{name}: {what} NaN or infinite (used by {n_faces} triangles); the exporter wrote broken "
                         "geometry: re-export the scene (or delete those triangles in a mesh editor)")


def up_axis_scores(vertices: np.ndarray, faces: np.ndarray) -> dict[str, float]:
    """Horizontal surface area (m²) each candidate up axis ("y", "z") would give the scene.

    Per axis: the larger of the up-facing and the down-facing area of faces within ~26 degrees of
    it. Floors (and ceilings) are the largest surfaces facing one way; a wall read as a floor has
    only its own height times length. Taking the larger side keeps the vote independent of the
    winding (flipped meshes) and of missing ceilings.
    """
    tri = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    ok = area2 > 0
    n, area = n[ok] / area2[ok, None], area2[ok] / 2.0
    out = {}
    for name, k in (("y", 1), ("z", 2)):
        up = float(area[n[:, k] >= _HORIZONTAL_COS].sum())
        down = float(area[n[:, k] <= -_HORIZONTAL_COS].sum())
        out[name] = max(up, down)
    return out


def detect_up_axis(vertices: np.ndarray, faces: np.ndarray) -> tuple[str, bool, dict[str, float]]:
    """(axis, confident, scores): the axis with the most horizontal area (``up_axis_scores``) when it
    leads by 1.5x; otherwise the axis along which the scene is thinnest (floor plans are wider than
    one storey is tall), not confident. A lone box room is the same shape lying on any side, so no
    rule can be sure of it: that is what the warning is for.
    """
    s = up_axis_scores(vertices, faces)
    best = "z" if s["z"] > s["y"] else "y"
    other = "z" if best == "y" else "y"
    if s[best] >= _WRONG_AXIS_RATIO * s[other]:
        return best, True, s
    v = np.asarray(vertices, np.float64)[np.unique(np.asarray(faces, np.int64))]
    ext = v.max(axis=0) - v.min(axis=0)
    return ("z" if ext[2] < ext[1] else "y"), False, s


def _choose_up_axis(v: np.ndarray, f: np.ndarray, up_axis: str, name: str) -> str:
    best, confident, s = detect_up_axis(v, f)
    if up_axis == "auto":
        if not confident:
            warnings.warn(f"{name}: up axis unclear ({s['y']:.1f} m² horizontal along Y, {s['z']:.1f} m² along Z); "
                          f"using {best!r}, the thinner extent: pass up_axis='y' or 'z' (--up-axis) if the scene "
                          "stands on its side", SceneWarning, stacklevel=3)
        return best
    if up_axis != best and confident:
        warnings.warn(f"{name}: up_axis={up_axis!r} looks wrong: {s[best]:.1f} m² of floor-like surface faces "
                      f"along {best.upper()} against {s[up_axis]:.1f} m² along {up_axis.upper()}; "
                      f"pass up_axis={best!r} or 'auto' (--up-axis)", SceneWarning, stacklevel=3)
    return up_axis


@dataclass(frozen=True)
class StrayParts:
    """Faces separated from the scene's main part by at least ``gap`` metres of empty space on X or Z."""

    faces: np.ndarray  # indices of the stray faces
    area: float  # their surface area (m²)
    center: np.ndarray  # their area-weighted centre (x, y, z)
    main_lo: np.ndarray  # bounds of the part kept
    main_hi: np.ndarray

    def describe(self) -> str:
        c = np.round(self.center, 1).tolist()
        lo, hi = np.round(self.main_lo, 1), np.round(self.main_hi, 1)
        n = len(self.faces)
        what = f"{n} triangles ({self.area:.2g} m²) around {c} lie" if n > 1 else \
            f"1 triangle ({self.area:.2g} m²) around {c} lies"
        return f"{what} far from the rest (x {lo[0]}..{hi[0]}, z {lo[2]}..{hi[2]})"


def find_stray_parts(mesh: trimesh.Trimesh, gap: float = STRAY_GAP) -> StrayParts | None:
    """Faces cut off from the largest-area cluster by >= gap m of nothing along X or Z, or None.

    Clusters are unions of the faces' X (then Z) intervals, so fragmented scans still count as one
    part: only empty space separates parts, connectivity is not needed.
    """
    tri = np.asarray(mesh.triangles, np.float64)
    area = np.asarray(mesh.area_faces, np.float64)
    keep = np.arange(len(tri))
    for _ in range(4):  # X, Z, and again: cutting on Z can open a gap on X
        before = len(keep)
        for k in (0, 2):
            lo, hi = tri[keep, :, k].min(axis=1), tri[keep, :, k].max(axis=1)
            order = np.argsort(lo, kind="stable")
            reach = np.maximum.accumulate(hi[order])
            starts = np.concatenate([[True], lo[order][1:] > reach[:-1] + gap])
            label = np.empty(len(keep), np.int64)
            label[order] = np.cumsum(starts) - 1
            main = int(np.argmax(np.bincount(label, weights=area[keep])))
            keep = keep[label == main]
        if len(keep) == before:
            break
    if len(keep) == len(tri):
        return None
    stray = np.setdiff1d(np.arange(len(tri)), keep)
    w = area[stray]
    c = tri[stray].mean(axis=1)
    center = (c * w[:, None]).sum(0) / w.sum() if w.sum() > 0 else c.mean(0)
    pts = tri[keep].reshape(-1, 3)
    return StrayParts(stray, float(w.sum()), center, pts.min(0), pts.max(0))


def drop_stray_parts(mesh: trimesh.Trimesh, gap: float = STRAY_GAP) -> trimesh.Trimesh:
    """``mesh`` without its stray parts (``find_stray_parts``), with a SceneWarning naming what went."""
    stray = find_stray_parts(mesh, gap)
    if stray is None:
        return mesh
    name = Path(str(mesh.metadata.get("source", "mesh"))).name
    warnings.warn(f"{name}: dropped stray geometry: {stray.describe()}", SceneWarning, stacklevel=2)
    keep = np.ones(len(mesh.faces), bool)
    keep[stray.faces] = False
    out = mesh.submesh([np.flatnonzero(keep)], append=True, repair=False)
    out.metadata.update(mesh.metadata)
    return out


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
