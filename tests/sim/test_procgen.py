"""Procedural scenes: determinism, Gibson-like statistics, connectivity, doors, meshes and scene ids."""
import numpy as np
import pytest
from scipy import ndimage

from nav_common.errors import SceneError
from nav_common.sim.procgen import (SceneParams, build_mesh, default_scene_set, generate_layout, generate_scene,
                                open_room_scene, parse_scene_id, scene_id)

N_STATS = 20


@pytest.fixture(scope="module")
def layouts():
    return [generate_layout(SceneParams("train", 0, i)) for i in range(N_STATS)]


def _arrays(mesh):
    return (np.asarray(mesh.vertices).tobytes(), np.asarray(mesh.faces).tobytes(),
            np.asarray(mesh.visual.face_colors).tobytes())


@pytest.mark.parametrize("params", [SceneParams("train", 0, 3), SceneParams("val", 5, 2, size=1.3, clutter=1.7)])
def test_same_params_give_byte_identical_scenes(params):
    assert _arrays(generate_scene(params)) == _arrays(generate_scene(params))
    assert _arrays(generate_scene(scene_id(params))) == _arrays(generate_scene(params))


def test_index_family_and_seed_change_the_scene():
    base = _arrays(generate_scene(SceneParams("train", 0, 0)))
    for other in (SceneParams("train", 0, 1), SceneParams("val", 0, 0), SceneParams("train", 1, 0)):
        assert _arrays(generate_scene(other))[0] != base[0], other


def test_clutter_changes_furniture_only():
    empty, full = generate_layout(SceneParams("train", 0, 4, clutter=0.0)), generate_layout(SceneParams("train", 0, 4))
    assert empty.furniture == [] and len(full.furniture) > 0
    assert (empty.rooms, empty.walls, empty.doors) == (full.rooms, full.walls, full.doors)
    assert empty.free_area_estimate() > full.free_area_estimate()


def test_default_scene_set_is_gibson_sized_and_disjoint():
    s = default_scene_set()
    train, val = s.scene_ids("train"), s.scene_ids("val")
    assert len(train) == len(set(train)) == 72 and len(val) == len(set(val)) == 14
    assert not set(train) & set(val)
    assert train[3] == "proc://train/3?seed=0" and val[0] == "proc://val/0?seed=0"
    assert all(parse_scene_id(i).family == "train" for i in train)
    assert default_scene_set(seed=1).scene_ids("train") != train
    with pytest.raises(SceneError):
        s.scene_ids("test")


def test_layout_statistics_are_gibson_like(layouts):
    assert all(2 <= len(L.rooms) <= 8 for L in layouts)
    areas = [L.free_area_estimate() for L in layouts]
    assert all(30.0 <= a <= 150.0 for a in areas), areas
    assert all(2.4 <= L.ceiling_height <= 3.0 and 0.1 <= L.wall_thickness <= 0.15 for L in layouts)
    assert any(L.corridor for L in layouts)
    assert any(len(L.doors) >= len(L.rooms) for L in layouts)  # some plans have loops
    kinds = {f.kind for L in layouts for f in L.furniture}
    assert {"bed", "table", "shelf", "plant", "coffee_table"} <= kinds
    assert any(f.shape == "cylinder" for L in layouts for f in L.furniture)
    assert any(f.height < 0.5 for L in layouts for f in L.furniture)  # low "table tops" the agent cannot climb


def test_doors_are_doorway_sized_and_clear_of_furniture(layouts):
    for L in layouts:
        assert len(L.doors) >= len(L.rooms) - 1
        for d in L.doors:
            assert 0.8 - 1e-9 <= d.width <= 1.2 + 1e-9 and d.height >= 2.0
            zx0, zz0, zx1, zz1 = d.clear_zone(L.wall_thickness)
            for f in L.furniture:
                assert f.x1 <= zx0 or f.x0 >= zx1 or f.z1 <= zz0 or f.z0 >= zz1, (d, f)
            # the opening is free: no floor-standing wall covers the door centre
            assert not any(w.y0 <= 0 and w.x0 < d.x < w.x1 and w.z0 < d.z < w.z1 for w in L.walls)


def test_every_room_is_reachable(layouts):
    for L in layouts:
        grid, free = L.free_mask(cell=0.1, clearance=0.1)  # agent radius 0.1 m
        labels, _ = ndimage.label(free)
        X, Z = grid.centers()
        start = np.argwhere(free & L.rooms[0].contains(X, Z))[0]
        comp = labels == labels[tuple(start)]
        for i, room in enumerate(L.rooms):
            assert (comp & room.contains(X, Z)).any(), (L.params, i)
        assert comp.sum() >= 0.98 * free.sum()  # no sizeable islands behind furniture


def test_furniture_stays_inside_its_room(layouts):
    for L in layouts:
        for f in L.furniture:
            cx, cz = f.center
            room = L.rooms[L.room_at(cx, cz)]
            assert room.x0 <= f.x0 and f.x1 <= room.x1 and room.z0 <= f.z0 and f.z1 <= room.z1


def test_mesh_is_modest_coloured_and_spans_floor_to_ceiling(layouts):
    L = layouts[0]
    mesh = build_mesh(L)
    assert 500 < len(mesh.faces) < 8000
    colors = np.asarray(mesh.visual.face_colors)
    assert colors.dtype == np.uint8 and colors.shape == (len(mesh.faces), 4)
    assert len(np.unique(colors[:, :3], axis=0)) > 50
    lo, hi = mesh.bounds
    assert lo[1] == pytest.approx(-0.1) and hi[1] == pytest.approx(L.ceiling_height + 0.1)
    floor = np.isclose(mesh.triangles[:, :, 1], 0.0).all(1) & (mesh.face_normals[:, 1] > 0.99)
    assert mesh.area_faces[floor].sum() >= sum(r.area for r in L.rooms) - 1e-6


def _ray_hits(mesh, origin, n=400, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tri, ray = mesh.ray.intersects_id(np.repeat(origin[None], n, 0), d, multiple_hits=False)[:2]
    return d, tri, ray


def test_open_room_faces_point_into_the_room():
    mesh = open_room_scene(4.0, 4.0, 2.5)
    assert _arrays(mesh) == _arrays(generate_scene("proc://room/0?w=4&d=4"))
    d, tri, ray = _ray_hits(mesh, np.array([0.3, 1.25, -0.2]))
    assert len(ray) == len(d)  # closed room: every ray hits something
    assert (np.einsum("ij,ij->i", mesh.face_normals[tri], d[ray]) < 0).all()
    L = generate_layout("proc://room/0?w=4&d=4")
    assert L.free_area_estimate() == pytest.approx((4.0 - L.wall_thickness) ** 2, rel=0.03)


def test_room_with_an_inner_wall_is_crossed_only_through_its_doorway():
    from nav_common.sim.geodesic import DistanceField
    from nav_common.sim.scenes import load_scene

    sid = "proc://room/3?w=6&d=4&wall=1"
    L = generate_layout(sid)
    assert len(L.rooms) == 2 and len(L.doors) == 1 and generate_layout(sid) == L
    door = L.doors[0]
    assert door.x == 0.0 and abs(door.z) <= 2.0 - 0.35 - door.width / 2
    assert len({generate_layout(f"proc://room/{i}?w=6&d=4&wall=1").doors[0].z for i in range(6)}) > 1
    # Across the wall on the side away from the door: the shortest path detours through the doorway.
    far = -np.sign(door.z) * 1.5
    geo = DistanceField(load_scene(sid).grid, np.array([1.5, 0.0, far])).distance(np.array([-1.5, 0.0, far]))
    assert 3.0 * 1.3 < geo < np.hypot(1.5, door.z - far) * 2 + 0.2


def test_scene_faces_seen_from_free_space_face_the_viewer(layouts):
    L = layouts[1]
    mesh = build_mesh(L)
    grid, free = L.free_mask(cell=0.1, clearance=0.3)
    X, Z = grid.centers()
    i, j = np.argwhere(free)[len(np.argwhere(free)) // 2]
    d, tri, ray = _ray_hits(mesh, np.array([X[i, j], 1.25, Z[i, j]]))
    assert len(ray) == len(d)  # no leaks out of the apartment
    assert (np.einsum("ij,ij->i", mesh.face_normals[tri], d[ray]) < 0).mean() > 0.99


@pytest.mark.parametrize("sid", ["proc://train/3?seed=0", "proc://val/13?seed=7", "proc://train/0?seed=2&size=1.5",
                                 "proc://train/1?seed=0&clutter=0", "proc://room/0?w=4&d=4",
                                 "proc://room/2?w=6.5&d=3&h=3", "proc://room/3?w=6&d=4&wall=1"])
def test_scene_id_round_trip(sid):
    assert scene_id(parse_scene_id(sid)) == sid


def test_scene_id_omits_defaults():
    assert scene_id(SceneParams("val", 3, 5)) == "proc://val/5?seed=3"
    assert scene_id(SceneParams("train", 0, 1, size=0.75)) == "proc://train/1?seed=0&size=0.75"
    p = parse_scene_id("proc://train/7?seed=1&clutter=2")
    assert (p.family, p.seed, p.index, p.size, p.clutter) == ("train", 1, 7, 1.0, 2.0)


@pytest.mark.parametrize("sid,words", [
    ("gibson/foo.glb", "proc://"), ("proc://kitchen/3?seed=0", "unknown family"),
    ("proc://train/-1?seed=0", "non-negative"), ("proc://train/x?seed=0", "integer scene index"),
    ("proc://train/3?seed=0&size=abc", "not a number"), ("proc://train/3?colour=1", "unknown or repeated"),
    ("proc://train/3?seed=-2", "non-negative"), ("proc://train/3?size=0", "size"),
    ("proc://room/0?w=0.2&d=4", "open room"), ("proc://room/0?w=1.5&d=4&wall=1", "room walls"),
    ("proc://room/0?w=6&d=4&wall=0.5", "not an integer"),
])
def test_bad_ids_raise_scene_error_with_a_clear_message(sid, words):
    with pytest.raises(SceneError) as e:
        parse_scene_id(sid)
    msg = str(e.value)
    assert words in msg and repr(sid) in msg and "\n" not in msg
    with pytest.raises(SceneError):
        generate_scene(sid)
