"""The shortest-path expert: 100 % success and SPL >= 0.98 on generated episodes of several scenes."""
import numpy as np
import pytest

from nav_common.sim.env import TURN_LEFT, TURN_RIGHT, EnvConfig
from nav_common.sim.episode import sample_episode
from nav_common.sim.expert import demonstrate
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary


@pytest.fixture(scope="module")
def library():
    return SceneLibrary()


@pytest.mark.parametrize("scene_id", ["proc://train/1?seed=0", "proc://train/2?seed=0", "proc://train/5?seed=0",
                                      "proc://val/0?seed=0", "proc://val/3?seed=0"])
def test_expert_bar(library, scene_id):
    grid = library.get(scene_id).grid
    rng = np.random.default_rng(7)
    results = []
    for i in range(12):
        ep = sample_episode(grid, scene_id, rng, str(i), island=grid.largest_island())
        demo = demonstrate(ep, library, EnvConfig(), render=False)
        results.append(demo.metrics)
        acts = demo.actions
        # No thrashing: a left turn is never immediately undone by a right turn (or vice versa).
        assert not np.any((acts[:-1] == TURN_LEFT) & (acts[1:] == TURN_RIGHT))
        assert not np.any((acts[:-1] == TURN_RIGHT) & (acts[1:] == TURN_LEFT))
    assert all(m["success"] == 1.0 for m in results)
    assert np.mean([m["spl"] for m in results]) >= 0.98


def test_demonstration_records_what_the_agent_saw(library):
    scene_id = "proc://train/1?seed=0"
    grid = library.get(scene_id).grid
    ep = sample_episode(grid, scene_id, np.random.default_rng(3), "d", island=grid.largest_island())
    cfg = EnvConfig(camera=CameraSpec(32, 32, rgb=True))
    demo = demonstrate(ep, library, cfg)
    n = len(demo.actions)
    assert demo.actions[-1] == 0 and demo.metrics["success"] == 1.0
    assert demo.obs["depth"].shape == (n, 32, 32, 1) and demo.obs["rgb"].shape == (n, 32, 32, 3)
    assert demo.obs["pointgoal_with_gps_compass"].shape == (n, 2)
    assert demo.positions.shape == (n + 1, 3)
    # The first observation is the episode start: rho equals the straight-line distance to the goal.
    start, goal = np.array(ep.start_position), np.array(ep.goal_position)
    assert demo.obs["pointgoal_with_gps_compass"][0, 0] == pytest.approx(np.hypot(*(goal - start)[[0, 2]]), abs=0.02)
    # Without rendering the same actions come out (dynamics do not depend on the camera).
    assert np.array_equal(demonstrate(ep, library, cfg, render=False).actions, demo.actions)
