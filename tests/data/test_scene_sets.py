"""nav-dataset build on scene files (habitat's test scenes), habitat's own episode files as a split, and the
study's use of any built folder."""
from __future__ import annotations

import gzip
import json
import shutil

import numpy as np
import pytest

from tests.conftest import HABITAT_DATA, box_room
from nav_common.cli.dataset import main
from nav_common.data.dataset import dumps, read_episodes_file, read_split
from nav_common.data.fields import open_field_store
from nav_common.data.scene_files import resolve_scene_args, scene_records
from nav_common.errors import DatasetError
from nav_common.sim.episode import sample_episode
from nav_common.sim.scenes import SceneLibrary, file_scene_options, with_options

TINY = ["--train", "3", "--seen", "1", "--unseen", "1", "--aug", "1", "--max-geodesic", "6"]


@pytest.fixture(scope="module")
def mesh_ds(tmp_path_factory):
    """2 training scenes (two navmeshes) and 1 validation mesh (simple_room.glb, Z-up), tiny sizes."""
    shared_data = HABITAT_DATA
    if not shared_data.is_dir():
        pytest.skip(f"shared habitat data not found at {shared_data}")
    out = tmp_path_factory.mktemp("mesh") / "ds"
    assert main(["build", "--out", str(out), "--scene-dir", str(shared_data),
                 "--train-scenes", "van-gogh-room.navmesh", str(shared_data / "skokloster-castle.navmesh"),
                 "--val-scenes", "simple_room.glb", *TINY, "--unseen-scenes", "2"]) == 0
    return out


def _leftovers(parent):
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def test_mesh_dataset_records_its_scenes_and_passes_check(mesh_ds, shared_data, capsys):
    m = json.loads((mesh_ds / "dataset.json").read_text())
    assert m["scenes"] == {"train": ["van-gogh-room.navmesh", "skokloster-castle.navmesh"], "val": ["simple_room.glb"]}
    assert m["scene_dir"] == str(shared_data.resolve())
    assert set(m["scene_files"]) == {"van-gogh-room.navmesh", "skokloster-castle.navmesh", "simple_room.glb"}
    assert all(len(d) == 64 for files in m["scene_files"].values() for d in files.values())
    train = read_split(mesh_ds, "train")
    assert [e.scene_id for e in train] == ["van-gogh-room.navmesh"] * 3 + ["skokloster-castle.navmesh"] * 3
    assert {e.scene_id for e in read_split(mesh_ds, "unseen_scenes")} == {"simple_room.glb"}
    assert all(1.0 <= e.geodesic_distance <= 6.0 for e in train)  # --max-geodesic holds
    assert _leftovers(mesh_ds.parent) == []  # built in a hidden sibling, renamed: nothing left beside it
    capsys.readouterr()
    assert main(["check", str(mesh_ds)]) == 0  # scene dir from the manifest; geodesics re-measured
    store = open_field_store(mesh_ds)
    lib = SceneLibrary(shared_data)
    for e in train:
        assert store.get(e.scene_id, lib.get(e.scene_id).grid, e.goal_position) is not None


def test_changed_scene_file_is_refused(tmp_path, shared_data, capsys):
    scene = tmp_path / "scenes" / "room.navmesh"
    scene.parent.mkdir()
    shutil.copy(shared_data / "van-gogh-room.navmesh", scene)
    out = tmp_path / "ds"
    assert main(["build", "--out", str(out), "--train-scenes", str(scene.parent), "--unseen-scenes", "0",
                 "--train", "2", "--seen", "1", "--unseen", "1", "--aug", "1"]) == 0
    assert read_split(out, "train")[0].scene_id == str(scene.resolve())  # no --scene-dir: absolute ids
    assert open_field_store(out) is not None
    scene.write_bytes(scene.read_bytes() + b"\0")
    with pytest.raises(DatasetError, match="room.navmesh .* changed since the dataset was built"):
        open_field_store(out)
    capsys.readouterr()
    assert main(["check", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "changed" in err and "rebuild" in err


@pytest.mark.parametrize("case,words", [
    ("not-a-scene", ["notes.txt", "not a scene file"]),
    ("corrupt", ["broken.glb", "cannot be loaded"]),
    ("small-island", ["closet.glb", "no navigable island of radius"]),
])
def test_bad_scene_is_one_line_and_leaves_nothing(tmp_path, shared_data, capsys, case, words):
    out = tmp_path / "out"
    earlier = tmp_path / "earlier"  # a dataset already at --out survives a failed rebuild
    if case != "not-a-scene":  # (that one fails before the build folder is made)
        (tmp_path / ".out.building-999999999").mkdir()  # left by a build killed by a signal: cleared
    if case == "not-a-scene":
        (tmp_path / "notes.txt").write_text("hello")
        scene = tmp_path / "notes.txt"
    elif case == "corrupt":
        scene = tmp_path / "broken.glb"
        scene.write_bytes(b"glTF\x02\0\0\0garbage")
    elif case == "small-island":
        scene = tmp_path / "closet.glb"
        box_room(1.2, 1.2).export(scene)
    else:
        raise AssertionError(case)
    for target in (out, earlier):
        args = ["build", "--out", str(target), "--train-scenes", str(scene), "--unseen-scenes", "0", "--train", "2",
                "--seen", "1", "--unseen", "1", "--aug", "1"]
        if target == earlier:
            (earlier).mkdir()
            (earlier / "dataset.json").write_text("{}")
        capsys.readouterr()
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        for w in words:
            assert w in err, err
    assert not out.exists()  # nothing half-written
    assert sorted(p.name for p in earlier.iterdir()) == ["dataset.json"]
    assert _leftovers(tmp_path) == []


def test_folders_globs_and_navmesh_sidecars(tmp_path, shared_data):
    d = tmp_path / "scenes"
    (d / "sub").mkdir(parents=True)
    for name in ("a.glb", "sub/c.glb"):
        shutil.copy(shared_data / "simple_room.glb", d / name)
    shutil.copy(shared_data / "van-gogh-room.navmesh", d / "a.navmesh")  # a.glb's navigability, not a scene
    shutil.copy(shared_data / "van-gogh-room.navmesh", d / "b.navmesh")  # a navmesh alone is a scene
    assert resolve_scene_args([str(d)], d) == ["a.glb", "b.navmesh", "sub/c.glb"]
    assert resolve_scene_args([str(d / "*.glb"), "b.navmesh", "a.glb"], d) == ["a.glb", "b.navmesh"]
    rec = scene_records(["a.glb", "b.navmesh"], d)
    assert set(rec["a.glb"]) == {"a.glb", "a.navmesh"} and set(rec["b.navmesh"]) == {"b.navmesh"}
    with pytest.raises(Exception, match="nope.glb: no such file"):
        resolve_scene_args(["nope.glb"], d)
    # an explicit up axis travels in the id, so every consumer loads the scene the build measured
    sid = with_options("a.glb", "z")
    assert sid == "a.glb?up=z" and file_scene_options(sid) == ("a.glb", {"up": "z"})
    assert SceneLibrary(d, up_axis="y").get(sid).grid.navigable_area() > 0  # navmesh decides; loads Z-up mesh


def test_habitat_scene_dataset_config_resolves_ids(tmp_path, shared_data):
    root = tmp_path / "hm3d"
    scene = root / "val" / "00800-TEEsavR23oF"
    scene.mkdir(parents=True)
    shutil.copy(shared_data / "simple_room.glb", scene / "TEEsavR23oF.basis.glb")
    (root / "hm3d_basis.scene_dataset_config.json").write_text(json.dumps(
        {"stages": {"paths": {".glb": ["val/*/*.basis.glb"]}}}))
    want = ["val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"]
    assert resolve_scene_args(["TEEsavR23oF"], root) == want
    assert resolve_scene_args(["00800-TEEsavR23oF", "TEEsavR23oF"], root) == want
    assert resolve_scene_args([str(root / "hm3d_basis.scene_dataset_config.json")], root) == want
    with pytest.raises(Exception, match="has no scene 'XYZ'"):
        resolve_scene_args(["XYZ"], root)


def test_split_from_habitat_episode_file(tmp_path, shared_data, capsys):
    """Official episodes taken as they are; geodesics re-measured and the disagreement reported; episodes
    of absent scenes (the file's Gibson scenes) dropped, counted and listed."""
    lib = SceneLibrary(shared_data)
    sid = "data/scene_datasets/habitat-test-scenes/skokloster-castle.navmesh"  # habitat's relative form
    grid = lib.get(sid).grid
    rng = np.random.default_rng(7)
    ours = [sample_episode(grid, sid, rng, f"k{i}") for i in range(3)]
    ours[1].geodesic_distance += 1.0  # a stored value that is wrong by 1 m
    gibson = read_episodes_file(shared_data / "challenge2019_gibson.val_mini.json.gz")
    official = tmp_path / "val.json.gz"
    official.write_bytes(dumps(gibson + ours))
    out = tmp_path / "ds"
    assert main(["build", "--out", str(out), "--scene-dir", str(shared_data), "--train-scenes", "van-gogh-room.navmesh",
                 "--split-from", f"unseen_scenes={official}", "--train", "2", "--seen", "1", "--unseen", "1",
                 "--aug", "1"]) == 0
    printed = capsys.readouterr().out
    assert "30 dropped" in printed and "1 beyond 2 %/5 cm" in printed
    rep = json.loads((out / "dataset.json").read_text())["split_from"]["unseen_scenes"]
    assert rep["episodes"] == 33 and rep["kept"] == 3 and rep["missing_episodes"] == 30
    assert set(rep["missing_scenes"]) == {e.scene_id for e in gibson}
    g = rep["geodesic"]
    assert g["beyond_tolerance"] == 1 and g["worst"][0]["episode_id"] == "k1"
    assert abs(g["worst"][0]["stored"] - g["worst"][0]["measured"]) == pytest.approx(1.0, abs=0.05)
    kept = read_split(out, "unseen_scenes")
    assert dumps(kept) == dumps(read_episodes_file(official)[30:])  # as they are, wrong value included
    store = open_field_store(out)
    assert all(store.get(sid, grid, e.goal_position) is not None for e in kept)
    # none of the file's scenes present: one line, nothing written
    only = tmp_path / "gibson.json.gz"
    only.write_bytes(gzip.compress(json.dumps({"episodes": json.loads(gzip.decompress(dumps(gibson)))["episodes"]}).encode()))
    capsys.readouterr()
    assert main(["build", "--out", str(tmp_path / "none"), "--train-scenes", str(shared_data / "van-gogh-room.navmesh"),
                 "--split-from", f"unseen_scenes={only}", "--train", "2", "--seen", "1", "--unseen", "1", "--aug", "1"]) == 2
    err = capsys.readouterr().err
    assert "none of its 30 episodes has a loadable scene" in err and not (tmp_path / "none").exists()


def test_study_uses_a_built_mesh_dataset(mesh_ds, tmp_path, shared_data):
    """nav-study --dataset: the views name scenes by absolute path (nav-train gets no scene dir) and still find
    the stored fields."""
    from nav_learner.study.data import make_view, use_dataset

    data = use_dataset(mesh_ds)
    view = make_view(data, tmp_path / "views", "all", None, False)
    train = read_split(view, "train")
    assert {e.scene_id for e in train} == {str((shared_data / s).resolve())
                                          for s in ("van-gogh-room.navmesh", "skokloster-castle.navmesh")}
    store, lib = open_field_store(view), SceneLibrary()  # no scene dir
    assert all(store.get(e.scene_id, lib.get(e.scene_id).grid, e.goal_position) is not None for e in train)
    with pytest.raises(DatasetError, match="not a nav-dataset build folder"):
        use_dataset(tmp_path)


def test_split_from_beside_procedural_training_scenes(tmp_path, shared_data):
    """Procedural training scenes, habitat's episodes as unseen scenes: no procedural validation scene is
    sampled, listed or given fields."""
    lib = SceneLibrary(shared_data)
    sid = "van-gogh-room.navmesh"
    grid = lib.get(sid).grid
    rng = np.random.default_rng(3)
    official = tmp_path / "val.json.gz"
    official.write_bytes(dumps([sample_episode(grid, sid, rng, str(i)) for i in range(2)]))
    out = tmp_path / "ds"
    assert main(["build", "--out", str(out), "--scene-dir", str(shared_data), "--scene-size", "0.5",
                 "--num-train-scenes", "1", "--train", "2", "--seen", "1", "--unseen", "1", "--aug", "0",
                 "--split-from", f"unseen_scenes={official}"]) == 0
    m = json.loads((out / "dataset.json").read_text())
    assert m["scenes"] == {"train": ["proc://train/0?seed=0&size=0.5"], "val": [sid]}
    assert sorted(p.stem for p in (out / "fields").glob("*.npz")) == ["train_0_seed_0_size_0.5", "van-gogh-room"]
    assert [e.episode_id for e in read_split(out, "unseen_scenes")] == ["0", "1"]


def test_a_scene_that_cannot_hold_the_pairs_is_one_clear_error(tmp_path):
    """Rules no pair of the room can meet (a geodesic in [1, 1.0001] m), and more distinct pairs than the scene
    holds at the near-duplicate tolerance: each an EpisodeError naming the scene and the rules to change (the
    nav-dataset build turns it into one line that adds which flags to change)."""
    from nav_common.data.splits import PairIndex, distinct_episodes
    from nav_common.errors import EpisodeError
    from nav_common.sim.episode import EpisodeRules
    from nav_common.sim.geodesic import FieldCache
    from nav_common.sim.scenes import load_scene

    scene = tmp_path / "room.glb"
    box_room(4.0, 4.0).export(scene)
    sid = f"{scene}?up=y"
    grid = load_scene(sid).grid
    tight = EpisodeRules(max_geodesic=1.0001, max_tries=20)
    with pytest.raises(EpisodeError, match=r"room\.glb.* after 20 tries \(geodesic 1-1.0001 m") as e:
        list(distinct_episodes(grid, sid, 2, np.random.default_rng(0), tight, PairIndex(), FieldCache()))
    assert "\n" not in str(e.value)
    # A 50 m tolerance makes every pair after the first a near-duplicate of it: the scene "holds" one pair
    # (easy_ratio 0 keeps straight-line pairs too, so each try costs one fast marching, not ~12).
    with pytest.raises(EpisodeError, match=r"room\.glb.*cannot find 3 distinct pairs"):
        list(distinct_episodes(grid, sid, 3, np.random.default_rng(0), EpisodeRules(easy_ratio=0.0),
                               PairIndex(tol=50.0), FieldCache()))
