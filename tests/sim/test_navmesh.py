"""read_navmesh on habitat-sim's real test-scene navmeshes (shared/data/habitat)."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from nav_common.errors import SceneError
from nav_common.sim.grid import GridSpec
from nav_common.sim.navmesh import CEILING_RGBA, FLOOR_RGBA, WALL_RGBA, read_navmesh
from tests.conftest import assert_one_line

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "habitat"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared habitat data folder {DATA} is absent")

# name: (polygons, walkable m², x extent, z extent or None)
EXPECTED = {
    "van-gogh-room": (10, 9.12, 3.80, 3.10),
    "skokloster-castle": (179, 223.0, 15.9, 20.8),
}


@pytest.fixture(scope="module", params=sorted(EXPECTED))
def nav(request):
    return request.param, read_navmesh(DATA / f"{request.param}.navmesh")


def test_counts_area_extent(nav):
    name, nm = nav
    n_poly, area, ex, ez = EXPECTED[name]
    assert len(nm.polygons) == n_poly
    assert all(p.dtype == np.float32 and p.ndim == 2 and p.shape[1] == 3 and 3 <= len(p) <= 6
               for p in nm.polygons)
    assert nm.area() == pytest.approx(area, rel=0.01)
    lo, hi = nm.bounds()
    assert hi[0] - lo[0] == pytest.approx(ex, abs=0.05)
    assert hi[2] - lo[2] == pytest.approx(ez, abs=0.05)
    assert hi[1] - lo[1] < 1.5  # Y is up: floors are nearly flat
    assert nm.detail_triangles.ndim == 3 and nm.detail_triangles.shape[1:] == (3, 3)
    assert nm.detail_poly.shape == (len(nm.detail_triangles),)
    assert set(np.unique(nm.detail_poly)) == set(range(n_poly))  # every polygon has detail triangles
    assert (nm.poly_flags == 1).all()  # habitat's POLYFLAGS_WALK
    assert nm.agent["walkable_height"] == pytest.approx(1.5)
    assert nm.agent["walkable_radius"] == pytest.approx(0.1)
    assert nm.agent["walkable_climb"] == pytest.approx(0.2)


def test_polygon_area_matches_detail_area(nav):
    _, nm = nav
    poly_area = 0.0
    for p in nm.polygons:
        x, z = p[:, 0].astype(float), p[:, 2].astype(float)
        poly_area += 0.5 * abs(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1)))
    assert poly_area == pytest.approx(nm.area(), rel=1e-4)


def test_rasterize_coverage_and_heights(nav):
    _, nm = nav
    lo, hi = nm.bounds()
    spec = GridSpec.covering(lo[0], lo[2], hi[0], hi[2], 0.05)
    mask, height = nm.rasterize(spec)
    assert mask.shape == spec.shape and height.shape == spec.shape and height.dtype == np.float32
    assert mask.sum() * spec.cell ** 2 == pytest.approx(nm.area(), rel=0.03)
    assert np.isfinite(height[mask]).all() and np.isnan(height[~mask]).all()
    assert (height[mask] >= lo[1] - 1e-4).all() and (height[mask] <= hi[1] + 1e-4).all()
    # Each polygon's centroid cell is navigable, at a height within that polygon's detail surface
    # (detail vertices can sit above the polygon's own corners, e.g. on uneven floors).
    for k, p in enumerate(nm.polygons):
        c = p.mean(axis=0)
        i, j = spec.to_cell(c[0], c[2])
        assert mask[i, j]
        ys = nm.detail_triangles[nm.detail_poly == k][..., 1]
        assert ys.min() - 1e-3 <= height[i, j] <= ys.max() + 1e-3


def test_rasterize_big_grid():
    nm = read_navmesh(DATA / "skokloster-castle.navmesh")
    lo, hi = nm.bounds()
    spec = GridSpec(float(lo[0]), float(lo[2]), 0.055, (400, 400))
    mask, _ = nm.rasterize(spec)
    assert mask.sum() * spec.cell ** 2 == pytest.approx(nm.area(), rel=0.03)


def test_extrude_walls(nav):
    _, nm = nav
    room = nm.extrude_walls(wall_height=2.5)
    assert room.is_watertight and room.is_winding_consistent
    assert room.volume < 0  # normals face into the room, where the camera is
    lo, hi = nm.bounds()
    assert (room.bounds[0] <= lo + 1e-5).all() and (room.bounds[1] >= hi - 1e-5).all()
    assert room.bounds[1][1] == pytest.approx(hi[1] + 2.5, abs=1e-4)
    fc = np.asarray(room.visual.face_colors)
    kinds = {tuple(c) for c in np.unique(fc, axis=0)}
    assert kinds == {FLOOR_RGBA, WALL_RGBA, CEILING_RGBA}
    walls = (fc == WALL_RGBA).all(axis=1)
    assert np.abs(room.face_normals[walls, 1]).max() < 1e-6  # walls are vertical
    # Walls run exactly along the polygon edges with no neighbour (Detour neis == 0).
    e = nm.boundary_edges
    outline = np.linalg.norm((e[:, 1] - e[:, 0])[:, [0, 2]], axis=1).sum()
    assert room.area_faces[walls].sum() == pytest.approx(outline * 2.5, rel=1e-3)
    # Floor area in the mesh equals the navmesh's walkable area.
    floor = (fc == FLOOR_RGBA).all(axis=1)
    assert (room.face_normals[floor, 1] > 0).all()  # up-facing (some detail slivers are steep steps)
    assert (room.face_normals[(fc == CEILING_RGBA).all(axis=1), 1] < 0).all()
    assert room.area_faces[floor].sum() == pytest.approx(nm.area(), rel=0.02)


def _copy(tmp_path: Path, data: bytes, name: str = "bad.navmesh") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_missing_file(tmp_path):
    with pytest.raises(SceneError) as exc:
        read_navmesh(tmp_path / "gone.navmesh")
    assert_one_line(exc, "gone.navmesh", "does not exist")


@pytest.mark.parametrize("cut", [20, 48 + 50, 1000, 28191])
def test_truncated(tmp_path, cut):
    data = (DATA / "skokloster-castle.navmesh").read_bytes()[:cut]
    with pytest.raises(SceneError) as exc:
        read_navmesh(_copy(tmp_path, data))
    assert_one_line(exc, "bad.navmesh", "truncated")


def test_glb_is_not_a_navmesh():
    with pytest.raises(SceneError) as exc:
        read_navmesh(DATA / "simple_room.glb")
    assert_one_line(exc, "simple_room.glb", "not a habitat navmesh", "MSET", "load_mesh")


def test_wrong_version_and_tile_magic(tmp_path):
    data = bytearray((DATA / "van-gogh-room.navmesh").read_bytes())
    v2 = data.copy()
    struct.pack_into("<i", v2, 4, 2)
    with pytest.raises(SceneError) as exc:
        read_navmesh(_copy(tmp_path, bytes(v2)))
    assert_one_line(exc, "version 2")
    bad_tile = data.copy()
    bad_tile[48:52] = b"abcd"
    with pytest.raises(SceneError) as exc:
        read_navmesh(_copy(tmp_path, bytes(bad_tile)))
    assert_one_line(exc, "DNAV")
    old_detour = data.copy()
    struct.pack_into("<i", old_detour, 52, 6)
    with pytest.raises(SceneError) as exc:
        read_navmesh(_copy(tmp_path, bytes(old_detour)))
    assert_one_line(exc, "Detour version 6")
