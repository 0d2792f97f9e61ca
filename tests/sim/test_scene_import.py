"""Real habitat test scenes through the whole simulator: import, navigability, episodes, rendering."""
import numpy as np
import pytest

from nav_common.sim.env import MOVE_FORWARD, EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import sample_episode
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary, load_scene


def _run(lib, scene_id, steps=20):
    grid = lib.get(scene_id).grid
    ep = sample_episode(grid, scene_id, np.random.default_rng(0), "0", island=grid.largest_island())
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(32, 32, rgb=True)), 1, lambda b: ep, lib)
    first = env.reset()
    for _ in range(steps):
        obs, r, *_ = env.step([MOVE_FORWARD])
        assert np.isfinite(r).all()
    return first


def test_simple_room_glb_is_z_up_and_navigable(shared_data):
    scene = load_scene("simple_room.glb", shared_data, up_axis="z")
    g = scene.grid
    # A 10.5 x 10.8 m floor slab holding a 2 m cube and a table: ~108 m² navigable on the floor.
    assert 95 < g.navigable_area(g.largest_island()) < 114
    assert abs(np.nanmedian(g.height[g.islands == g.largest_island()]) - 0.145) < 0.02
    assert len(g.island_ids) >= 2  # the cube's top is a separate island, unreachable from the floor


def test_stage_floor1_uneven_floor(shared_data):
    g = load_scene("stage_floor1.glb", shared_data).grid
    h = g.height[g.navigable]
    assert h.min() < -0.5 and h.max() > 0.8  # heights -0.79 .. 1.08 follow the uneven floor
    assert g.navigable_area(g.largest_island()) > 350


@pytest.mark.parametrize("name,area", [("van-gogh-room.navmesh", 9.1), ("skokloster-castle.navmesh", 222.8)])
def test_navmesh_decides_navigability(shared_data, name, area):
    g = load_scene(name, shared_data).grid
    assert g.navigable_area() == pytest.approx(area, rel=0.03)


@pytest.mark.parametrize("scene_id,up", [("simple_room.glb", "z"), ("stage_floor1.glb", "y"), ("skokloster-castle.navmesh", "y")])
def test_episodes_and_rendering_on_real_scenes(shared_data, scene_id, up):
    lib = SceneLibrary(shared_data, up_axis=up)
    obs = _run(lib, scene_id)
    d = obs["depth"][0]
    assert d.std() > 0.01 and 0 <= d.min() and d.max() <= 1
    assert obs["rgb"][0].reshape(-1, 3).std(0).sum() > 0


@pytest.mark.parametrize("name,up", [("simple_room.glb", "z"), ("stage_floor1.glb", "y")])
def test_auto_up_axis_on_real_scenes(shared_data, name, up):
    import warnings

    from nav_common.errors import SceneWarning

    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)  # confident, and the right axis: no warning
        auto = load_scene(name, shared_data, up_axis="auto")
    assert auto.mesh.metadata["up_axis"] == up
    given = load_scene(name, shared_data, up_axis=up).grid
    assert (auto.grid.navigable == given.navigable).all()


def test_simple_room_cube_inside_is_not_floor(shared_data):
    # The 2 m cube floats 5 mm above the floor; its bottom faces down with 2 m inside it. Counting that as
    # floor (|normal_y|) made the cube's inside a navigable island at floor height.
    g = load_scene("simple_room.glb", shared_data, up_axis="z").grid
    inside = g.floor_at(np.array([2.35]), np.array([1.4]))
    assert inside[0] > 2.0  # the cube's top (its own island), never y = 0.15 inside it
