"""The dataset's goal-field store: what the build writes is what the env reads, shared, validated, never stale."""
import warnings

import numpy as np
import pytest

from tests.conftest import assert_one_line, box_room, scene_library
from nav_common.cli.dataset import main as dataset_cli
from nav_common.data.dataset import read_split
from nav_common.data.fields import SceneFieldWriter, open_field_store
from nav_common.errors import DatasetError
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode, yaw_to_quat
from nav_common.sim.geodesic import DistanceField, GoalField
from nav_common.sim.navgrid import build_navgrid
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneAsset, SceneLibrary, load_scene
from nav_common.sim import motion

GOALS = [(2.0, 0.0, 1.0), (-2.2, 0.0, -1.3), (0.4, 0.0, 1.6)]


@pytest.fixture(scope="module")
def room():
    return scene_library(box_room(6.0, 4.0, boxes=[(0.0, -0.6, 0.3, 2.8, 1.0)]))  # a block to walk around


def _write(root, lib, scene="room", goals=GOALS):
    grid = lib.get(scene).grid
    w = SceneFieldWriter(root, scene, grid)
    for g in goals:
        w.add(g, GoalField.from_distance_field(DistanceField(grid, np.array(g))))
    w.close()


def _run(lib, store, seed=0, steps=120):
    eps = [Episode(str(k), "room", [-2.5 + 0.2 * k, 0.0, 1.5], yaw_to_quat(0.3 * k), list(g)) for k, g in enumerate(GOALS)]
    rng = np.random.default_rng(seed)
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(8, 8)), 3, lambda b: eps[int(rng.integers(3))], lib, fields=store)
    env.reset()
    trace = []
    for a in np.random.default_rng(seed + 1).choice(4, size=(steps, 3), p=[0.05, 0.65, 0.15, 0.15]):
        _, r, te, tr, _ = env.step(a)
        trace.append((r.copy(), env.distance.copy(), env.pos.copy()))
    return env, trace


def test_env_with_store_runs_no_fast_marching_and_matches_without(room, tmp_path):
    _write(tmp_path, room)
    store = open_field_store(tmp_path)
    assert store is not None and len(store) == len(GOALS)
    env_s, with_store = _run(room, store)
    env_c, computed = _run(room, None)
    assert env_s.fields.computed == 0 and env_c.fields.computed == len(GOALS)
    for (r1, d1, p1), (r2, d2, p2) in zip(with_store, computed):
        assert np.array_equal(r1, r2) and np.array_equal(d1, d2) and np.array_equal(p1, p2)
    # The stored field is a read-only view of the shared map, not a per-process copy.
    f = store.get("room", room.get("room").grid, GOALS[0])
    assert not f.raw.flags.writeable and not f.raw.flags.owndata


def test_stale_or_damaged_store(room, tmp_path):
    other = SceneLibrary()
    mesh = box_room(6.0, 4.0)  # same scene id, another grid: the store must not be trusted for it
    other.add(SceneAsset("room", mesh, build_navgrid(mesh)))
    _write(tmp_path, room)
    store = open_field_store(tmp_path)
    with pytest.warns(UserWarning, match="another navigation grid"):
        assert store.get("room", other.get("room").grid, GOALS[0]) is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once per grid, then quietly bypassed
        env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(4, 4)), 1, lambda b: Episode(
            "0", "room", [-2.5, 0.0, 1.5], yaw_to_quat(0.0), list(GOALS[0])), other, fields=store)
        env.reset()
    assert env.fields.computed == 1
    data = tmp_path / "fields" / "room.u16"
    data.write_bytes(data.read_bytes()[:-2])
    with pytest.raises(DatasetError) as e:
        open_field_store(tmp_path)
    assert_one_line(e, "room.u16", "rebuild")
    (tmp_path / "fields" / "room.npz").write_bytes(b"junk")
    with pytest.raises(DatasetError) as e:
        open_field_store(tmp_path)
    assert_one_line(e, "room.npz", "not a field store")
    assert open_field_store(tmp_path / "nowhere") is None


def test_build_writes_the_fields_its_episodes_were_measured_on(tmp_path):
    out = tmp_path / "ds"
    assert dataset_cli(["build", "--out", str(out), "--preset", "small", "--num-train-scenes", "1", "--num-val-scenes",
                        "0", "--unseen-scenes", "0", "--train", "3", "--seen", "1", "--unseen", "1", "--aug", "1"]) == 0
    store = open_field_store(out)
    eps = [e for s in ("train", "unseen_pairs", "train_aug") for e in read_split(out, s)]
    assert len(store) == len({tuple(e.goal_position) for e in eps}) == 5
    grid = load_scene(eps[0].scene_id).grid
    for e in eps:
        f = store.get(e.scene_id, grid, e.goal_position)
        d = f.distance(np.array(e.start_position))
        euclid = np.hypot(e.start_position[0] - e.goal_position[0], e.start_position[2] - e.goal_position[2])
        # The recorded geodesic is the fine field's; the stored one is its cell average, in millimetres.
        assert d == pytest.approx(e.geodesic_distance, abs=0.01) and d >= euclid
    assert "fields" in (out / "dataset.json").read_text()


def test_batched_moves_equal_navgrid_try_step():
    grid = load_scene("proc://train/2?seed=0").grid
    rng = np.random.default_rng(3)
    p = np.array([grid.sample_point(rng)[[0, 2]] for _ in range(600)])
    yaw = rng.uniform(0, 2 * np.pi, 600)
    d = np.stack([-0.25 * np.sin(yaw), -0.25 * np.cos(yaw)], 1)
    hits = 0
    for _ in range(4):  # walking on presses most agents against walls: the sliding rule is what is compared
        for sliding in (True, False):
            ref = np.array([grid.try_step(a, b, sliding) for a, b in zip(p, d)])
            assert np.array_equal(motion.try_step(grid, p, d, sliding), ref)
        hits += int((np.hypot(*(ref - p).T) < 0.2499).sum())
        p = ref
    assert hits > 500


def test_batched_long_moves_equal_navgrid_try_step():
    # Moves of up to 1.5 m reach past the lookup tables' border: motion's index-clipping path.
    grid = load_scene("proc://train/2?seed=0").grid
    rng = np.random.default_rng(4)
    p = np.array([grid.sample_point(rng)[[0, 2]] for _ in range(300)])
    d = rng.uniform(-1.5, 1.5, size=(300, 2))
    for sliding in (True, False):
        ref = np.array([grid.try_step(a, b, sliding) for a, b in zip(p, d)])
        assert np.array_equal(motion.try_step(grid, p, d, sliding), ref)
