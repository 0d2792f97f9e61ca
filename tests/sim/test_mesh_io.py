"""load_mesh / export_glb on habitat's real test scenes (shared/data/habitat) and small generated files."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from nav_common.errors import SceneError
from nav_common.sim.mesh_io import export_glb, load_mesh
from tests.conftest import assert_one_line

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "habitat"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared habitat data folder {DATA} is absent")


def _assert_face_colors(mesh: trimesh.Trimesh) -> np.ndarray:
    fc = np.asarray(mesh.visual.face_colors)
    assert mesh.visual.kind == "face"
    assert fc.shape == (len(mesh.faces), 4) and fc.dtype == np.uint8
    assert (fc[:, 3] > 0).all()
    return fc


@needs_data
def test_simple_room_is_z_up_and_becomes_y_up():
    mesh = load_mesh(DATA / "simple_room.glb", up_axis="z")
    assert len(mesh.faces) == 84
    ext = mesh.extents
    # ~10.5 x 10.8 m floor in X/Z, height (slab bottom to the 2 m box top) along Y.
    assert ext[0] == pytest.approx(10.53, abs=0.05)
    assert ext[2] == pytest.approx(10.85, abs=0.05)
    assert 1.5 < ext[1] < 3.0
    # The floor slab's top is the largest up-facing surface, at y ~ 0.145.
    up = mesh.face_normals[:, 1] > 0.99
    heights = mesh.triangles_center[up, 1]
    main = heights[np.argmax(mesh.area_faces[up])]
    assert main == pytest.approx(0.145, abs=0.01)
    fc = _assert_face_colors(mesh)
    # Materials give (204, 204, 204); the material-less table top gets normal-based shades.
    assert ((fc[:, :3] == 204).all(axis=1)).sum() == 72
    assert len(np.unique(fc, axis=0)) > 2


@needs_data
def test_simple_room_read_as_y_up_would_stand_on_its_side():
    mesh = load_mesh(DATA / "simple_room.glb", up_axis="y")
    assert mesh.extents[1] > 10.0  # proves the file really is Z-up


@needs_data
def test_stage_floor1_is_y_up():
    mesh = load_mesh(DATA / "stage_floor1.glb")
    lo, hi = mesh.bounds
    assert hi[0] - lo[0] == pytest.approx(20.0, abs=0.05)
    assert hi[2] - lo[2] == pytest.approx(20.0, abs=0.05)
    assert lo[1] == pytest.approx(-0.79, abs=0.01) and hi[1] == pytest.approx(1.08, abs=0.01)
    fc = _assert_face_colors(mesh)
    assert (fc == [108, 204, 135, 255]).all()  # its PBR base colour


def _same_triangles(a: trimesh.Trimesh, b: trimesh.Trimesh) -> None:
    assert len(a.faces) == len(b.faces)
    np.testing.assert_allclose(a.triangles, b.triangles, atol=1e-5)
    np.testing.assert_array_equal(a.visual.face_colors, b.visual.face_colors)


@needs_data
@pytest.mark.parametrize("name,up", [("simple_room.glb", "z"), ("stage_floor1.glb", "y")])
def test_glb_round_trip_real_scenes(tmp_path, name, up):
    mesh = load_mesh(DATA / name, up_axis=up)
    out = export_glb(mesh, tmp_path / "copy.glb")
    _same_triangles(mesh, load_mesh(out))
    # Plain trimesh (other tools) sees the same geometry, Y-up.
    plain = trimesh.load(out, force="mesh")
    np.testing.assert_allclose(plain.bounds, mesh.bounds, atol=1e-5)
    assert len(plain.faces) == len(mesh.faces)


def test_glb_round_trip_procedural_face_colors(tmp_path):
    box = trimesh.creation.box(extents=(4.0, 2.5, 3.0))
    rng = np.random.default_rng(0)
    fc = np.concatenate([rng.integers(0, 256, (len(box.faces), 3)), np.full((len(box.faces), 1), 255)], 1)
    box.visual.face_colors = fc.astype(np.uint8)
    back = load_mesh(export_glb(box, tmp_path / "box.glb"))
    _same_triangles(box, back)
    assert back.is_watertight


def test_texture_sampled_at_uv_centroid(tmp_path):
    img = Image.new("RGB", (2, 1))
    img.putpixel((0, 0), (255, 0, 0))
    img.putpixel((1, 0), (0, 0, 255))
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [2, 0, 0], [3, 0, 0], [2, 0, 1]], float)
    f = np.array([[0, 2, 1], [3, 5, 4]])
    uv = np.array([[0.1, 0.5], [0.2, 0.5], [0.1, 0.6], [0.9, 0.5], [0.8, 0.5], [0.9, 0.6]])
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=img, baseColorFactor=[255, 255, 255, 255])
    m = trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=uv, material=mat), process=False)
    path = tmp_path / "tex.glb"
    m.export(path)
    fc = _assert_face_colors(load_mesh(path))
    assert tuple(fc[0, :3]) == (255, 0, 0) and tuple(fc[1, :3]) == (0, 0, 255)
    # glTF multiplies the texture by baseColorFactor.
    mat.baseColorFactor = [128, 255, 255, 255]
    m.export(path)
    assert tuple(load_mesh(path).visual.face_colors[0, :3]) == (128, 0, 0)


def test_obj_and_ply_load_with_colors(tmp_path):
    box = trimesh.creation.box()
    box.export(tmp_path / "box.obj")
    obj = load_mesh(tmp_path / "box.obj")
    assert len(obj.faces) == 12
    fc = _assert_face_colors(obj)
    assert len(np.unique(fc, axis=0)) >= 3  # untextured: shaded by normal, sides differ
    box.visual.face_colors = [10, 200, 30, 255]
    box.export(tmp_path / "box.ply")
    ply = load_mesh(tmp_path / "box.ply", up_axis="z")
    assert (_assert_face_colors(ply)[:, :3] == [10, 200, 30]).all()
    np.testing.assert_allclose(ply.extents, [1, 1, 1])


def test_missing_file(tmp_path):
    with pytest.raises(SceneError) as exc:
        load_mesh(tmp_path / "nope.glb")
    assert_one_line(exc, "nope.glb", "does not exist")


def test_unknown_extension(tmp_path):
    p = tmp_path / "scene.fbx"
    p.write_bytes(b"Kaydara FBX Binary")
    with pytest.raises(SceneError) as exc:
        load_mesh(p)
    assert_one_line(exc, "scene.fbx", ".fbx", ".glb")


@needs_data
def test_navmesh_given_to_load_mesh():
    with pytest.raises(SceneError) as exc:
        load_mesh(DATA / "van-gogh-room.navmesh")
    assert_one_line(exc, "read_navmesh")


@needs_data
def test_unparsable_glb(tmp_path):
    p = tmp_path / "cut.glb"
    p.write_bytes((DATA / "stage_floor1.glb").read_bytes()[:3000])
    with pytest.raises(SceneError) as exc:
        load_mesh(p)
    assert_one_line(exc, "cut.glb", "could not be parsed")


def test_empty_mesh(tmp_path):
    p = tmp_path / "points.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(SceneError) as exc:
        load_mesh(p)
    assert_one_line(exc, "points.ply", "no triangles")


def test_bad_up_axis_and_bad_export(tmp_path):
    with pytest.raises(SceneError):
        load_mesh(tmp_path / "x.glb", up_axis="x")
    with pytest.raises(SceneError) as exc:
        export_glb(trimesh.Trimesh(), tmp_path / "empty.glb")
    assert_one_line(exc, "no triangles")
    with pytest.raises(SceneError) as exc:
        export_glb(trimesh.creation.box(), tmp_path / "missing_dir" / "b.glb")
    assert_one_line(exc, "does not exist")
