"""Scenes and episodes that are wrong, through the Python API (load_scene -> navgrid -> episode -> env): each is
the one SceneError / EpisodeError the rest of the API gives (never numpy's ValueError or a NaN cast), and a
mesh whose only floor is a ceiling is a SceneWarning. Real files (OBJ written by trimesh), real Embree grids."""
import math
import warnings

import numpy as np
import pytest
import trimesh

from tests.conftest import box_room
from nav_common.errors import EpisodeError, SceneError, SceneWarning
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode, check_episode_numbers, yaw_to_quat
from nav_common.sim.navgrid import build_navgrid
from nav_common.sim.scenes import load_scene

WALL = ([[0, 0, 0], [4, 0, 0], [4, 2.5, 0], [0, 2.5, 0]], [[0, 1, 2], [0, 2, 3]])
WALL2 = ([[0, 0, 0], [0, 2.5, 0], [0, 2.5, 4], [0, 0, 4]], [[0, 1, 2], [0, 2, 3]])
CEILING_DOWN = ([[0, 2.5, 0], [4, 2.5, 0], [4, 2.5, 4], [0, 2.5, 4]], [[0, 1, 2], [0, 2, 3]])  # normal -Y
CEILING_UP = ([[0, 2.5, 0], [0, 2.5, 4], [4, 2.5, 4], [4, 2.5, 0]], [[0, 1, 2], [0, 2, 3]])  # normal +Y


def mesh_file(tmp_path, name, *quads):
    V, F = [], []
    for v, f in quads:
        F += [[a + len(V) for a in t] for t in f]
        V += v
    path = tmp_path / f"{name}.obj"
    trimesh.Trimesh(np.array(V, float), np.array(F), process=False).export(path)
    return str(path)


def test_walls_only_is_a_scene_error(tmp_path):
    with pytest.raises(SceneError, match="no horizontal surface at all"):
        load_scene(mesh_file(tmp_path, "walls", WALL, WALL2), up_axis="y")


def test_degenerate_faces_only_is_a_scene_error(tmp_path):
    flat = ([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], [[0, 1, 2], [1, 2, 3]])  # collinear: zero area
    with pytest.raises(SceneError, match="zero area"):
        load_scene(mesh_file(tmp_path, "degenerate", flat), up_axis="y")


@pytest.mark.parametrize("ceiling", [CEILING_DOWN, CEILING_UP], ids=["wound-down", "wound-up"])
def test_a_ceiling_as_the_only_horizontal_face_warns(tmp_path, ceiling):
    with pytest.warns(SceneWarning, match="probably a ceiling"):
        load_scene(mesh_file(tmp_path, "ceiling", WALL, WALL2, ceiling), up_axis="y")


def test_a_real_room_with_a_ceiling_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)
        build_navgrid(box_room(4.0, 3.0))


def run_episode(lib, **fields):
    base = dict(episode_id="e0", scene_id="room", start_position=[0.0, 0.0, 0.0], start_rotation=yaw_to_quat(0.0),
                goal_position=[2.0, 0.0, 1.0])
    ep = Episode(**{**base, **fields})
    env = PointNavBatchEnv(EnvConfig(), 1, lambda b: ep, lib, auto_reset=False)
    return env.reset()


@pytest.mark.parametrize("fields, needle", [
    ({"start_position": [math.nan, 0.0, 0.0]}, "start_position .* is not finite"),
    ({"start_position": [0.0, 0.0, math.inf]}, "start_position .* is not finite"),
    ({"goal_position": [1.0, math.nan, 0.0]}, "goal_position .* is not finite"),
    ({"start_rotation": [0.0, math.nan, 0.0, 1.0]}, "start_rotation .* is not finite"),
    ({"start_rotation": [0.0, 0.0, 0.0, 0.0]}, "start_rotation .* \\(zero quaternion\\)"),
    ({"start_position": [0.0, 0.0]}, "start_position has 2 numbers, needs 3"),
    ({"goal_radius": math.nan}, "goal_radius nan must be a finite number > 0"),
    ({"goal_radius": -1.0}, "goal_radius -1.0 must be"),
    ({"goal_position": "here"}, "goal_position 'here' is not a list of 3 numbers"),
])
def test_bad_episode_numbers_are_one_episode_error(room, fields, needle):
    with pytest.raises(EpisodeError, match=f"episode e0: {needle}"):
        run_episode(room, **fields)


def test_a_good_episode_still_runs(room):
    obs = run_episode(room)
    assert np.isfinite(obs["pointgoal_with_gps_compass"]).all()


def test_snap_of_a_non_finite_point_is_an_episode_error(room):
    grid = room.get("room").grid
    with pytest.raises(EpisodeError, match="not a finite"):
        grid.snap(np.array([math.nan, 0.0, 0.0]), what="goal")
    check_episode_numbers(Episode("ok", "room", [0, 0, 0], [0, 0, 0, 1], [1, 0, 1]))  # no error
