"""Demonstrations as trajectories: observations rendered on demand equal the env's, bit for bit; the cache
stores poses, never observations."""
import numpy as np
import pytest

from nav_common.data.demos import DemoObservations, Trajectories, build_trajectories
from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import EpisodeRules, sample_episode
from nav_common.sim.expert import demonstrate
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_learner.bc import iterate_minibatches, pad_trajectories

SCENES = ["proc://train/0?seed=0", "proc://room/0?w=5&d=4"]
CFG = EnvConfig(camera=CameraSpec(24, 20, rgb=True))  # 20 rows x 24 columns: a non-square camera


@pytest.fixture(scope="module")
def lib():
    return SceneLibrary()


@pytest.fixture(scope="module")
def episodes(lib):
    rules = EpisodeRules(max_geodesic=6.0)
    return [sample_episode(lib.get(s).grid, s, np.random.default_rng([k, i]), f"{k}-{i}", rules)
            for k, s in enumerate(SCENES) for i in range(3)]


@pytest.fixture(scope="module")
def upfront(lib, episodes):
    return [demonstrate(ep, lib, CFG) for ep in episodes]


def test_on_demand_observations_equal_the_envs(lib, episodes, upfront):
    trajs = build_trajectories(episodes, lib, CFG)  # dynamics with a 1-pixel camera, rendered at 24x20 afterwards
    assert np.array_equal(trajs.lengths(), [len(d.actions) for d in upfront])
    views = DemoObservations(trajs, lib, CFG)
    for i, d in enumerate(upfront):
        got = views[i]
        assert np.array_equal(got["actions"], d.actions)
        assert set(got["obs"]) == set(d.obs) == {"depth", "rgb", "pointgoal_with_gps_compass"}
        for k in d.obs:
            assert got["obs"][k].dtype == d.obs[k].dtype and np.array_equal(got["obs"][k], d.obs[k]), k
    # A minibatch mixing both scenes, rendered in chunks of 3 frames: the same bytes as padding the env's frames.
    chunked = DemoObservations(trajs, lib, CFG, max_rays=3 * 24 * 20)
    order = [4, 0, 5, 1]
    obs, actions, lengths = chunked.padded(order)
    ref = pad_trajectories([{"obs": upfront[i].obs, "actions": upfront[i].actions} for i in order])
    assert np.array_equal(lengths, ref.lengths.numpy()) and np.array_equal(actions, ref.actions.numpy())
    for k in obs:
        assert np.array_equal(obs[k], ref.obs[k].numpy()), k


def test_minibatches_from_on_demand_source_match_the_list(lib, episodes, upfront):
    views = DemoObservations(build_trajectories(episodes, lib, CFG), lib, CFG)
    listed = [{"obs": d.obs, "actions": d.actions} for d in upfront]
    a = list(iterate_minibatches(views, 4, np.random.default_rng(7)))
    b = list(iterate_minibatches(listed, 4, np.random.default_rng(7)))
    assert len(a) == len(b) == 2
    for x, y in zip(a, b):
        for f in ("actions", "prev_actions", "masks", "valid", "lengths"):
            assert np.array_equal(getattr(x, f).numpy(), getattr(y, f).numpy()), f
        for k in y.obs:
            assert np.array_equal(x.obs[k].numpy(), y.obs[k].numpy()), k


def test_cache_stores_poses_not_observations(lib, episodes, upfront, tmp_path, monkeypatch):
    first = build_trajectories(episodes, lib, CFG, out_dir=tmp_path)
    files = sorted(tmp_path.iterdir())
    assert len(files) == 2
    steps = int(first.lengths().sum())
    with np.load(files[0], allow_pickle=False) as z:
        assert not any(k.startswith("obs") for k in z.files) and {"actions", "positions", "yaws"} <= set(z.files)
    assert sum(f.stat().st_size for f in files) < 4000 + 60 * steps  # ~33 bytes a step, not a frame's ~2.4 kB

    def no_expert(*a, **k):
        raise AssertionError("the cache should have answered")

    monkeypatch.setattr("nav_common.sim.expert.demonstrate", no_expert)
    other_camera = EnvConfig(camera=CameraSpec(8, 8))  # the camera moves nothing: the same cache serves it
    again = build_trajectories(episodes, lib, other_camera, out_dir=tmp_path)
    for i, d in enumerate(upfront):
        assert np.array_equal(again.actions_of(i), d.actions)
        assert np.array_equal(again.poses_of(i)[0], d.positions) and np.array_equal(again.poses_of(i)[1], d.yaws)
    assert again.metrics["success"].tolist() == [1.0] * len(episodes)
    with pytest.raises(AssertionError, match="cache should have answered"):  # other dynamics: the key changes
        build_trajectories(episodes, lib, EnvConfig(forward_step=0.2), out_dir=tmp_path)
    monkeypatch.undo()
    both = Trajectories.concat([first, again])
    assert len(both) == 2 * len(episodes) and both.lengths().sum() == 2 * steps
    assert np.array_equal(both.actions_of(len(episodes) + 1), upfront[1].actions)
    assert np.array_equal(both.poses_of(len(episodes) + 1)[1], upfront[1].yaws)
