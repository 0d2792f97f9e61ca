"""Episode datasets: the paper's splits, habitat's json.gz schema, determinism, and the nav-dataset CLI."""
import gzip
import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy import ndimage

from nav_common.cli.dataset import main
from nav_common.data.dataset import dumps, episode_from_json, read_split, round_episode, scene_name, write_split
from nav_common.data.demos import attach_shortest_paths, build_demonstrations
from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import Episode, EpisodeRules
from nav_common.errors import DatasetError, SceneError
from nav_common.sim.geodesic import DistanceField
from nav_common.sim.procgen import default_scene_set
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_common.data.splits import SPLITS, SplitSizes, build_splits, check_splits

SIZES = ["--train", "16", "--seen", "4", "--unseen", "6", "--aug", "12", "--unseen-scenes", "6"]
HABITAT_KEYS = {"episode_id", "scene_id", "start_position", "start_rotation", "info", "goals", "shortest_paths",
                "start_room"}


@pytest.fixture(scope="module")
def lib():
    return SceneLibrary()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "small"
    assert main(["build", "--out", str(out), "--preset", "small", *SIZES]) == 0
    return out


@pytest.fixture(scope="module")
def splits(built):
    return {s: read_split(built, s) for s in SPLITS}


def _pair(e):
    return (e.scene_id, *e.start_position, *e.goal_position)


def test_split_sizes_disjoint_and_seen_subset(splits):
    n = {s: len(v) for s, v in splits.items()}
    assert n == {"train": 32, "seen_pairs": 8, "unseen_pairs": 12, "train_aug": 24, "unseen_scenes": 6}
    scenes = default_scene_set(0)
    assert {e.scene_id for e in splits["train"]} == set(scenes.train[:2])
    assert {e.scene_id for e in splits["unseen_scenes"]} == set(scenes.val[:2])
    assert sorted(e.scene_id for e in splits["unseen_scenes"]).count(scenes.val[0]) == 3  # 6 spread over 2
    for s in ("train", "seen_pairs", "unseen_pairs", "train_aug"):  # 2 training scenes, equal share each
        assert len({e.scene_id for e in splits[s]}) == 2
    train = {_pair(e): e for e in splits["train"]}
    for e in splits["seen_pairs"]:
        assert train[_pair(e)] == e  # the very same episode, id included
    groups = [splits[s] for s in ("train", "unseen_pairs", "train_aug")]
    for a in range(3):
        for b in range(a + 1, 3):
            for x in groups[a]:
                for y in groups[b]:
                    assert not (x.scene_id == y.scene_id
                                and np.linalg.norm(np.subtract(x.start_position, y.start_position)) <= 0.1
                                and np.linalg.norm(np.subtract(x.goal_position, y.goal_position)) <= 0.1)
    assert check_splits(splits) == []


def test_habitat_rules_hold_and_ratio_filter_works(splits, lib):
    rules = EpisodeRules()
    ratios = []
    eps = {_pair(e): e for s in SPLITS for e in splits[s]}.values()
    for e in eps:
        grid = lib.get(e.scene_id).grid
        s, g = np.array(e.start_position), np.array(e.goal_position)
        assert grid.is_navigable(s[0], s[2]) and grid.is_navigable(g[0], g[2])
        assert 1.0 <= e.geodesic_distance <= 30.0 and abs(s[1] - g[1]) <= 0.5
        assert grid.island_radius(int(grid.island_at(g[0], g[2]))) >= rules.min_island_radius
        assert DistanceField(grid, g).distance(s) == pytest.approx(e.geodesic_distance, abs=1e-3)
        ratios.append(e.geodesic_distance / np.hypot(*(s - g)[[0, 2]]))
    # Unfiltered pairs under the same rules except the ratio filter, in the same scene.
    grid, rng, raw = lib.get(splits["train"][0].scene_id).grid, np.random.default_rng(0), []
    while len(raw) < 150:
        goal = grid.sample_point(rng, grid.largest_island())
        f = DistanceField(grid, goal)
        for _ in range(10):
            st = grid.sample_point(rng, grid.largest_island())
            d = f.distance(st)
            if 1 <= d <= 30 and abs(st[1] - goal[1]) <= 0.5:
                raw.append(d / np.hypot(*(st - goal)[[0, 2]]))
    easy, easy_raw = np.mean(np.array(ratios) < 1.1), np.mean(np.array(raw) < 1.1)
    assert easy_raw > 0.25 and easy < 0.2 and easy < 0.5 * easy_raw, (easy, easy_raw)


def test_same_args_same_bytes_other_seed_other_bytes(built, tmp_path, lib):
    again = tmp_path / "again"
    assert main(["build", "--out", str(again), "--preset", "small", *SIZES]) == 0
    files = sorted(p.relative_to(built) for p in built.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for f in files:
        assert (built / f).read_bytes() == (again / f).read_bytes(), f
    one = dict(num_train_scenes=1, num_val_scenes=0, train=6, seen_pairs=2, unseen_pairs=3, train_aug=3, unseen_scenes=0)
    a = build_splits(default_scene_set(0), SplitSizes(**one), seed=0, scenes=lib)
    b = build_splits(default_scene_set(0), SplitSizes(**one), seed=1, scenes=lib)
    assert dumps(a["train"]) != dumps(b["train"])
    # The 1-scene ablation is the first scene of the 2-scene build; other sizes do not shift train.
    c = build_splits(default_scene_set(0), SplitSizes(**{**one, "unseen_pairs": 5, "train_aug": 1}), seed=0, scenes=lib)
    assert dumps(a["train"]) == dumps(c["train"]) == dumps(read_split(built, "train")[:6])


def test_habitat_schema_round_trip(splits, tmp_path, shared_data):
    eps = splits["train"] + splits["unseen_scenes"]
    top = write_split(tmp_path, "val", eps)
    assert top == tmp_path / "val" / "val.json.gz"
    assert read_split(tmp_path, "val") == eps
    raw = json.loads(gzip.decompress(top.read_bytes()))
    real = json.loads(gzip.decompress((shared_data / "pointgoal_gibson_v2_val_mini_Pablo.json.gz").read_bytes()))
    assert set(raw) == {"episodes"} and set(raw["episodes"][0]) == set(real["episodes"][0]) == HABITAT_KEYS
    d = raw["episodes"][0]
    assert set(d["info"]) == {"geodesic_distance"} and set(d["goals"][0]) == {"position", "radius"}
    assert len(d["start_position"]) == 3 and len(d["start_rotation"]) == 4
    # habitat's per-scene layout: an empty top file, one content file per scene
    write_split(tmp_path, "val", eps, per_scene=True)
    assert json.loads(gzip.decompress(top.read_bytes())) == {"episodes": []}
    assert sorted(p.name for p in (tmp_path / "val" / "content").iterdir()) == sorted(
        f"{scene_name(s)}.json.gz" for s in {e.scene_id for e in eps})
    key = lambda e: (e.scene_id, int(e.episode_id))  # noqa: E731
    assert sorted(read_split(tmp_path / "val"), key=key) == sorted(eps, key=key)


def test_real_habitat_files_load_and_round_trip(shared_data, tmp_path, capsys):
    pablo = read_split(shared_data / "pointgoal_gibson_v2_val_mini_Pablo.json.gz")
    ch19 = read_split(shared_data / "challenge2019_gibson.val_mini.json.gz")
    assert len(pablo) == len(ch19) == 30
    assert pablo[0].scene_id == "gibson/Pablo.glb" and pablo[0].goal_radius == 0.2
    assert all(e.goal_radius is None for e in ch19) and ch19[0].extra["info"] == {"difficulty": "easy"}
    assert {e.scene_id.rsplit("/", 1)[-1] for e in ch19} == {"Greigsville.glb", "Mosquito.glb", "Pablo.glb"}
    for eps in (pablo, ch19):
        write_split(tmp_path, "x", eps)
        assert read_split(tmp_path, "x") == [round_episode(e) for e in eps]  # 6 decimals on disk
    with pytest.raises(SceneError, match="not found"):
        SceneLibrary().get(pablo[0].scene_id)
    capsys.readouterr()
    assert main(["check", str(shared_data / "pointgoal_gibson_v2_val_mini_Pablo.json.gz")]) == 1
    err = capsys.readouterr().err
    assert "scene not available: 30 episodes" in err and "Traceback" not in err


def test_check_passes_fresh_build_and_catches_tampering(built, tmp_path, lib, capsys):
    capsys.readouterr()
    assert main(["check", str(built)]) == 0
    bad = tmp_path / "bad"
    shutil.copytree(built, bad)

    def edit(split, fn):
        p = bad / split / f"{split}.json.gz"
        data = json.loads(gzip.decompress(p.read_bytes()))
        fn(data["episodes"])
        p.write_bytes(gzip.compress(json.dumps(data).encode()))

    def geodesic(eps):
        eps[0]["info"]["geodesic_distance"] += 2.0

    sid = json.loads(gzip.decompress((bad / "unseen_pairs/unseen_pairs.json.gz").read_bytes()))["episodes"][0]["scene_id"]
    grid = lib.get(sid).grid
    far = ndimage.distance_transform_edt(~grid.navigable) * grid.spec.cell
    i, j = np.unravel_index(np.argmax(far), far.shape)  # deep inside an obstacle or outside the walls
    X, Z = grid.spec.centers()

    def into_wall(eps):
        eps[0]["start_position"] = [float(X[i, j]), 0.0, float(Z[i, j])]

    edit("train", geodesic)
    edit("unseen_pairs", into_wall)
    train0 = json.loads(gzip.decompress((built / "train/train.json.gz").read_bytes()))["episodes"][5]
    edit("train_aug", lambda eps: eps.append(dict(train0, episode_id="999")))
    capsys.readouterr()
    assert main(["check", str(bad)]) == 1
    err = capsys.readouterr().err
    for kind in ("geodesic mismatch", "start off navigable area", "pair in two splits",
                 "split size differs from manifest"):
        assert f"problem: {kind}" in err, err
    assert all(line.startswith("problem: ") for line in err.strip().splitlines() if "━" not in line)


def gz(data: bytes) -> bytes:
    """gzip with a fixed header time: parameters must be the same bytes in every pytest-xdist worker's collection
    (gzip's default header stamps the current second, and two workers collecting a second apart disagree)."""
    return gzip.compress(data, mtime=0)


@pytest.mark.parametrize("content,problem", [
    (b"not gzip at all", "not a gzip file"),
    (gz(b"{broken"), "not valid JSON"),
    (gz(b'{"data": []}'), 'no top-level "episodes"'),
    (gz(b'{"episodes": [{"episode_id": "0", "scene_id": "a.glb", "start_position": [0, 0, 0]}]}'),
     "missing keys 'start_rotation', 'goals'"),
    (gz(b'{"episodes": [{"episode_id": "0", "scene_id": "a.glb", "start_position": [0, 0], '
        b'"start_rotation": [0, 0, 0, 1], "goals": [{"position": [1, 0, 1]}]}]}'), "list of 3 numbers"),
], ids=["not-gzip", "not-json", "no-episodes", "missing-keys", "bad-vector"])
def test_corrupt_file_one_line_error(tmp_path, capsys, content, problem):
    p = tmp_path / "train" / "train.json.gz"
    p.parent.mkdir()
    p.write_bytes(content)
    with pytest.raises(DatasetError, match=problem) as e:
        read_split(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)
    capsys.readouterr()
    assert main(["check", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and problem in err and str(p) in err


def test_cli_process_error_is_one_line(tmp_path):
    (tmp_path / "x.json.gz").write_bytes(b"\x1f\x8bgarbage")
    r = subprocess.run([sys.executable, "-m", "nav_common.cli.dataset", "check", str(tmp_path / "x.json.gz")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "corrupt gzip" in r.stderr, r.stderr
    assert main(["build", "--out", str(tmp_path), "--seen", "5", "--train", "2"]) == 2  # seen must be <= train


def test_demonstrations_cached_and_shortest_paths(splits, lib, tmp_path, monkeypatch):
    eps = splits["train"][:2] + splits["unseen_scenes"][:1]
    cfg = EnvConfig(camera=CameraSpec(16, 16))
    demos = build_demonstrations(eps, lib, cfg, out_dir=tmp_path)
    assert [d["episode_id"] for d in demos] == [e.episode_id for e in eps]
    for d in demos:
        n = len(d["actions"])
        assert d["actions"][-1] == 0 and d["obs"]["depth"].shape == (n, 16, 16, 1) and d["positions"].shape == (n + 1, 3)
        assert d["metrics"]["success"] == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({f"{scene_name(e.scene_id)}.npz" for e in eps})
    np.load(next(tmp_path.iterdir()), allow_pickle=False)["actions"]  # arrays only

    def no_expert(*a, **k):
        raise AssertionError("the cache should have answered")

    monkeypatch.setattr("nav_common.sim.expert.demonstrate", no_expert)
    for render in (True, False):  # the cache holds trajectories; observations are rendered from them
        again = build_demonstrations(eps, lib, cfg, out_dir=tmp_path, render=render)
        for a, b in zip(demos, again):
            assert np.array_equal(a["actions"], b["actions"]) and np.array_equal(a["positions"], b["positions"])
            assert np.array_equal(a["obs"]["depth"], b["obs"]["depth"]) if render else b["obs"] == {}
    monkeypatch.undo()
    with_sp = attach_shortest_paths(eps[:1], lib, cfg)
    pts = with_sp[0].extra["shortest_paths"][0]
    assert [p["action"] for p in pts] == demos[0]["actions"].tolist() and len(pts[0]["rotation"]) == 4
    write_split(tmp_path, "sp", with_sp)
    assert read_split(tmp_path, "sp") == with_sp


def test_show_writes_pngs(built, tmp_path):
    out = tmp_path / "png"
    assert main(["show", str(built), "--out", str(out), "--episodes", "2", "--resolution", "32", "--rgb"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert len(names) == 3 and names[0].startswith("map_")
    for p in out.iterdir():
        img = cv2.imread(str(p))
        assert img is not None and img.shape[0] > 50 and img.std() > 10


def test_episode_from_json_keeps_unknown_fields():
    d = {"episode_id": 7, "scene_id": "s.glb", "start_position": [0, 0, 0], "start_rotation": [0, 0, 0, 1],
         "goals": [{"position": [1, 0, 1], "radius": None}], "info": {"geodesic_distance": 1.5, "difficulty": "hard"},
         "start_room": "kitchen", "object_category": "chair"}
    e = episode_from_json(d, "t")
    assert e == Episode("7", "s.glb", [0.0] * 3, [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 1.0], None, 1.5, None,
                        {"start_room": "kitchen", "object_category": "chair", "info": {"difficulty": "hard"}})
    back = json.loads(gzip.decompress(dumps([e])))["episodes"][0]
    assert back == {**d, "episode_id": "7", "shortest_paths": None, "start_position": [0.0] * 3,
                    "start_rotation": [0.0, 0.0, 0.0, 1.0]}
