"""Hostile and careless scene files (built with trimesh, written to real files): each gives a clear one-line
error or the right scene. NaN vertices, a stray triangle, the wrong up axis, flipped or downward faces,
points inside walls, float32 vs decimal copies of one geometry, and the CLIs on all of them."""
import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
import trimesh
from tests.conftest import assert_one_line, box_room

from nav_common.data.dataset import scene_name
from nav_common.data.splits import check_episodes
from nav_common.errors import EpisodeError, SceneError, SceneWarning
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode
from nav_common.sim.geodesic import DistanceField
from nav_common.sim.mesh_io import load_mesh
from nav_common.sim.navgrid import SNAP_TOLERANCE, build_navgrid
from nav_common.sim.scenes import SceneAsset, SceneLibrary, load_scene

T = trimesh.transformations.translation_matrix
FURNISHED = {"boxes": [(1.55, -0.825, 0.85, 0.375, 0.5), (0.325, -0.6, 0.9, 0.475, 0.8), (0.3, 0.7, 3.05, 0.15, 0.5)]}


def _write(mesh: trimesh.Trimesh, path) -> str:
    mesh.export(path)
    return str(path)


def _quiet_load(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)  # a clean scene loads without any warning
        return load_scene(str(path), **kw)


def _same_grid(a, b) -> None:
    assert a.spec == b.spec
    assert (a.navigable == b.navigable).all()
    assert np.array_equal(a.height, b.height, equal_nan=True)


# -- non-finite vertices ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad,ext", [(np.nan, "obj"), (np.inf, "glb"), (-np.inf, "ply")])
def test_non_finite_vertex_is_a_one_line_error_naming_file_and_count(tmp_path, bad, ext):
    room = box_room()
    v = room.vertices.copy()
    v[[0, 9], 1] = bad
    path = _write(trimesh.Trimesh(v, room.faces, process=False), tmp_path / f"broken.{ext}")
    with pytest.raises(SceneError) as e:
        load_scene(path)
    assert_one_line(e, "broken." + ext, "2 vertices are NaN or infinite", "re-export")


def test_non_finite_vertex_no_face_uses_is_ignored(tmp_path):
    room = box_room()
    v = np.vstack([room.vertices, [[np.nan, 0.0, 0.0]]])
    path = _write(trimesh.Trimesh(v, room.faces, process=False), tmp_path / "spare.ply")
    _same_grid(_quiet_load(path).grid, build_navgrid(room))


def test_build_navgrid_refuses_non_finite_meshes_too():
    room = box_room()
    v = room.vertices.copy()
    v[3] = np.nan
    with pytest.raises(SceneError) as e:
        build_navgrid(trimesh.Trimesh(v, room.faces, process=False))
    assert_one_line(e, "1 vertex is NaN or infinite (used by")


# -- a stray triangle far from the scene ------------------------------------------------------------------------
def _with_stray(at) -> trimesh.Trimesh:
    x, y, z = at
    stray = trimesh.Trimesh([[x, y, z], [x + 0.5, y, z], [x, y, z + 0.5]], [[0, 2, 1]])
    return trimesh.util.concatenate([box_room(), stray])


def test_stray_triangle_bounds_the_grid_names_extent_cause_and_way_out(tmp_path):
    path = _write(_with_stray((1000.0, 0.0, 1000.0)), tmp_path / "stray.glb")
    with pytest.raises(SceneError) as e:  # was a 20,000 x 20,000 grid and a MemoryError
        load_scene(path)
    assert_one_line(e, "stray.glb", "1004 × 1003 m", "5 cm cells", "403 M cells", "limit 20 M",
                    "1 triangle ", "[1000.2, 0.0, 1000.2]", "--drop-stray")
    with pytest.warns(SceneWarning, match="dropped stray geometry: 1 triangle"):
        grid = load_scene(path, drop_stray=True).grid
    _same_grid(grid, build_navgrid(box_room()))


def test_stray_triangle_within_the_limit_is_named_in_a_warning(tmp_path):
    path = _write(_with_stray((60.0, 0.0, 0.0)), tmp_path / "stray.obj")
    with pytest.warns(SceneWarning, match=r"stray.obj: 1 triangle .* widen the grid to 64 × 4 m"):
        grid = load_scene(path).grid
    room = build_navgrid(box_room())  # the triangle faces up: a tiny island of its own beside the room
    assert grid.navigable_area(grid.largest_island()) == pytest.approx(room.navigable_area())


def test_a_really_large_scene_names_the_cell_limit(tmp_path):
    path = _write(box_room(), tmp_path / "room.glb")
    with pytest.raises(SceneError) as e:
        load_scene(path, max_cells=5000)
    assert_one_line(e, "room.glb", "6 × 4 m", "limit 0.005 M", "--max-grid-cells")


# -- the up axis ------------------------------------------------------------------------------------------------
def _as_z_up(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The same scene stored Z-up: Y-up (x, y, z) is file (x, -z, y)."""
    v = mesh.vertices
    return trimesh.Trimesh(np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1), mesh.faces, process=False)


def test_auto_up_axis_reads_y_up_and_z_up_files_alike(tmp_path):
    room = box_room(**FURNISHED)
    y_up = _quiet_load(_write(room, tmp_path / "y.glb"), up_axis="auto")
    z_up = _quiet_load(_write(_as_z_up(room), tmp_path / "z.glb"), up_axis="auto")
    assert (y_up.mesh.metadata["up_axis"], z_up.mesh.metadata["up_axis"]) == ("y", "z")
    _same_grid(y_up.grid, z_up.grid)
    assert SceneLibrary().up_axis == "auto"  # the default everywhere; procedural scenes ignore it


def test_a_given_up_axis_that_looks_wrong_warns(tmp_path):
    path = _write(_as_z_up(box_room(**FURNISHED)), tmp_path / "z.glb")
    with pytest.warns(SceneWarning, match=r"z.glb: up_axis='y' looks wrong: .* along Z .* pass up_axis='z'"):
        side = load_scene(path, up_axis="y").grid
    # Read on its side the room is "navigable" on a wall: the warning is the only sign of it.
    assert side.navigable_area() > 5
    with pytest.raises(SceneError) as e:
        load_scene(path, up_axis="x")
    assert_one_line(e, "up_axis must be one of y, z, auto")


def test_an_ambiguous_scene_warns_and_picks_the_thinner_extent(tmp_path):
    path = _write(trimesh.creation.box((6.0, 2.5, 2.4)), tmp_path / "cuboid.obj")  # 15 m² top vs 14.4 m² side
    with pytest.warns(SceneWarning, match="up axis unclear"):
        mesh = load_mesh(path, up_axis="auto")
    assert mesh.metadata["up_axis"] == "z"  # 2.4 along the file's Z is thinner than 2.5 along Y


# -- winding: faces pointing down -------------------------------------------------------------------------------
def test_inside_out_mesh_is_detected_and_gives_the_same_grid(tmp_path):
    room = box_room(**FURNISHED)
    flipped = room.copy()
    flipped.invert()
    with pytest.warns(SceneWarning, match="wound inside out"):
        grid = load_scene(_write(flipped, tmp_path / "flipped.glb"), up_axis="y").grid
    _same_grid(grid, _quiet_load(_write(room, tmp_path / "room.glb"), up_axis="y").grid)


def test_a_downward_face_seen_from_above_is_not_floor(tmp_path):
    # A canopy (one quad facing down) 1 m up, outside the room where there is no floor below it.
    canopy = trimesh.Trimesh([[4.0, 1.0, -1.0], [6.0, 1.0, -1.0], [6.0, 1.0, 1.0], [4.0, 1.0, 1.0]],
                             [[0, 1, 2], [0, 2, 3]])
    assert (canopy.face_normals[:, 1] < -0.99).all()
    with pytest.warns(SceneWarning, match=r"4.\d m² of surface with headroom faces down"):
        grid = load_scene(_write(trimesh.util.concatenate([box_room(), canopy]), tmp_path / "c.glb"),
                          up_axis="y").grid
    assert not grid.is_navigable(np.array([5.0]), np.array([0.0])).any()
    assert np.isnan(grid.floor_xz(5.0, 0.0))
    assert grid.navigable_area() == pytest.approx(build_navgrid(box_room()).navigable_area())


def test_inside_a_closed_box_is_not_floor():
    # A closed 2 m crate floating 5 mm above the floor (as in habitat's simple_room.glb): its bottom faces
    # down with 2 m of "headroom" inside the crate; |normal_y| made the crate's inside a navigable island.
    crate = trimesh.creation.box((1.5, 2.0, 1.5), T([0.0, 1.005, 0.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)  # a closed solid is not a suspicious down-facing floor
        grid = build_navgrid(trimesh.util.concatenate([box_room(), crate]))
    inside = np.array([0.0, 0.3, -0.3]), np.array([0.0, 0.3, 0.3])
    assert not (grid.island_at(*inside) == grid.largest_island()).any()
    assert (grid.floor_at(*inside) > 2.0).all()  # the cell's floor is the roof (its own island), not y = 0


# -- one snap tolerance -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def walled_room():
    """A room split at z=0 by a 0.1 m wall with a 1 m doorway at x in (2, 3)."""
    wall = trimesh.creation.box((4.9, 2.5, 0.1), T([-0.55, 1.25, 0.0]))
    mesh = trimesh.util.concatenate([box_room(), wall])
    return SceneAsset("walled", mesh, build_navgrid(mesh))


@pytest.fixture(scope="module")
def walled(walled_room):
    return walled_room.grid


def test_goal_inside_a_thin_wall_is_an_error_naming_point_and_distance(walled):
    inside = np.array([-1.0, 0.0, 0.0])  # the wall's middle: 0.15 m + half a cell from any navigable centre
    with pytest.raises(EpisodeError) as e:
        DistanceField(walled, inside)
    assert_one_line(e, "goal (-1.00, 0.00, 0.00) is 0.", "m from the navigable area", f"tolerance {SNAP_TOLERANCE:g} m")
    d = float(str(e.value).split(" is ")[1].split(" m ")[0])
    assert SNAP_TOLERANCE < d < 0.3  # the old default (0.5 m) moved it there silently
    near = np.array([-1.0, 0.0, 0.16])  # 0.11 m from the wall face, inside the band: snapped, a short move
    assert np.linalg.norm(DistanceField(walled, near).goal - near) < SNAP_TOLERANCE


def test_env_and_check_use_the_same_tolerance(walled_room):
    assert EnvConfig().start_snap == SNAP_TOLERANCE
    assert check_episodes.__defaults__[1] == SNAP_TOLERANCE
    lib = SceneLibrary()
    lib.add(walled_room)
    ep = Episode("0", "walled", [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 1.0], 0.2, 3.0)
    env = PointNavBatchEnv(EnvConfig(), 1, lambda b: ep, lib)
    with pytest.raises(EpisodeError, match=r"start \[-1.0, 0.0, 0.0\] is off the navigable area"):
        env.reset()
    probs = check_episodes("train", [ep], lib)
    assert [p.kind for p in probs] == ["start off navigable area"]
    assert "start (-1.00, 0.00, 0.00) is 0." in probs[0].detail and "snap tolerance 0.15 m" in probs[0].detail


# -- the same geometry, float32 or decimal ----------------------------------------------------------------------
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (12.3, 0.0, 7.7), (-23.45, 0.3, 17.15)])
def test_obj_and_glb_of_one_geometry_give_identical_grids(tmp_path, offset):
    room = box_room(6.05, 4.15, **FURNISHED)  # low walls at odd multiples of 2.5 cm: radius ties everywhere
    room.apply_translation(offset)
    obj = _quiet_load(_write(room, tmp_path / "room.obj"), up_axis="y").grid
    glb = _quiet_load(_write(room, tmp_path / "room.glb"), up_axis="y").grid
    _same_grid(obj, glb)
    jitter = room.copy()
    jitter.vertices += np.random.default_rng(0).uniform(-2e-6, 2e-6, jitter.vertices.shape)
    _same_grid(build_navgrid(jitter), glb)


# -- the CLIs ---------------------------------------------------------------------------------------------------
def test_nav_demo_hostile_scenes_are_one_line_errors(tmp_path):
    room = box_room()
    v = room.vertices.copy()
    v[0] = np.nan
    nan = _write(trimesh.Trimesh(v, room.faces, process=False), tmp_path / "nan.obj")
    stray = _write(_with_stray((1000.0, 0.0, 1000.0)), tmp_path / "stray.glb")
    for scene, words in ((nan, "nan.obj: 1 vertex is NaN"), (stray, "--drop-stray")):
        r = subprocess.run([sys.executable, "-m", "nav_common.cli.demo", "--scene", scene, "--out", str(tmp_path / "o"),
                            "--episodes", "1", "--res", "8"], check=False, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_scene_flags_on_every_scene_cli(tmp_path, capsys):
    from nav_common.cli import dataset, demo

    path = _write(_as_z_up(box_room(**FURNISHED)), tmp_path / "z.glb")
    with pytest.warns(SceneWarning) as rec:
        assert dataset.main(["show", "--scene", path, "--up-axis", "y", "--out", str(tmp_path / "s"),
                             "--episodes", "1", "--resolution", "8"]) == 0
    line = warnings.formatwarning(rec[0].message, rec[0].category, rec[0].filename, rec[0].lineno)
    assert line.startswith("nav-dataset: warning: z.glb: up_axis='y' looks wrong") and line.count("\n") == 1
    assert dataset.main(["check", str(tmp_path), "--up-axis", "sideways"]) == 2
    assert "invalid choice: 'sideways'" in capsys.readouterr().err
    with pytest.warns(SceneWarning, match="dropped stray geometry"):
        assert dataset.main(["show", "--scene", _write(_with_stray((1000.0, 0.0, 1000.0)), tmp_path / "s.obj"),
                             "--drop-stray", "--max-grid-cells", "100000", "--out", str(tmp_path / "s"),
                             "--episodes", "1", "--resolution", "8"]) == 0
    for cli in (dataset.parser().parse_args(["show", "--scene", "x", "--out", "o"]),
                dataset.parser().parse_args(["check", "d"])):
        assert (cli.up_axis, cli.drop_stray, cli.max_grid_cells) == ("auto", False, 20_000_000)
    out = tmp_path / "scene.glb"
    assert demo.main(["--scene", path, "--out", str(tmp_path / "d"), "--episodes", "1", "--res", "8",
                      "--export-glb", str(out)]) == 0
    _same_grid(_quiet_load(out).grid, _quiet_load(path).grid)  # exported Y-up, read back by auto


def test_nav_dataset_build_export_glb_gives_the_procedural_scenes_back(tmp_path):
    from nav_common.cli import dataset

    args = ["build", "--out", str(tmp_path / "ds"), "--preset", "small", "--num-train-scenes", "1",
            "--num-val-scenes", "1", "--train", "2", "--seen", "1", "--unseen", "1", "--aug", "1",
            "--unseen-scenes", "1", "--export-glb"]
    assert dataset.main(args) == 0
    manifest = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    ids = manifest["scenes"]["train"] + manifest["scenes"]["val"]
    files = [tmp_path / "ds" / "scenes" / f"{scene_name(sid)}.glb" for sid in ids]
    assert len(ids) == 2 and sorted(files) == sorted((tmp_path / "ds" / "scenes").glob("*.glb"))
    lib = SceneLibrary()
    for f, sid in zip(files, ids):  # the exported file is the procedural scene, grid for grid
        _same_grid(_quiet_load(f).grid, lib.get(sid).grid)
