"""Exact PointNav semantics of the batched env: geometry, sliding, caps, success, SPL, depth."""
import numpy as np
import pytest

from tests.conftest import box_room, scene_library
from nav_common.sim.env import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT, EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode, yaw_to_quat
from nav_common.errors import EpisodeError, SceneError
from nav_common.sim.metrics import soft_spl, spl
from nav_common.sim.navgrid import build_navgrid
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import load_scene


def _env(lib, start, yaw, goal, cfg=None, scene="room"):
    ep = Episode("e0", scene, list(start), yaw_to_quat(yaw), list(goal))
    env = PointNavBatchEnv(cfg or EnvConfig(), 1, lambda b: ep, lib, auto_reset=False)
    obs = env.reset()
    return env, obs


def test_action_geometry(room):
    env, obs = _env(room, (0, 0, 1), 0.0, (0, 0, -1.5))
    env.step([MOVE_FORWARD])
    assert env.pos[0] == pytest.approx([0, 0, 0.75], abs=1e-5)  # yaw 0 looks along -Z
    env.step([TURN_LEFT])
    assert env.yaw[0] == pytest.approx(np.radians(10))
    env.step([TURN_RIGHT])
    env.step([TURN_RIGHT])
    assert env.yaw[0] == pytest.approx(np.radians(-10))
    env.step([MOVE_FORWARD])  # yaw -10 deg: forward is (sin 10, 0, -cos 10)
    assert env.pos[0] == pytest.approx([0.25 * np.sin(np.radians(10)), 0, 0.75 - 0.25 * np.cos(np.radians(10))], abs=1e-5)
    assert env.path_length[0] == pytest.approx(0.5)  # turns add nothing


def test_pointgoal_is_rho_minus_phi(room):
    # Goal 2 m ahead and 1 m to the left (-X when facing -Z): rho = sqrt(5), -phi = +atan2(1, 2).
    _, obs = _env(room, (0.5, 0, 1), 0.0, (-0.5, 0, -1))
    rho, mphi = obs["pointgoal_with_gps_compass"][0]
    assert rho == pytest.approx(np.sqrt(5), abs=1e-5) and mphi == pytest.approx(np.arctan2(1, 2), abs=1e-5)


def test_sliding_along_wall_and_collision_flag(room):
    # 45 deg towards the -Z wall (inner face z = -2, agent radius 0.1 -> centre stops at z = -1.9).
    yaw = np.radians(-45)  # forward = (sin45, 0, -cos45)
    env, _ = _env(room, (0, 0, -1.85), yaw, (0, 0, 1.5))
    _, _, _, _, infos = env.step([MOVE_FORWARD])
    dx, dz = env.pos[0, 0], env.pos[0, 2] + 1.85
    assert infos[0]["collided"] is True
    assert env.pos[0, 2] == pytest.approx(-1.9, abs=0.02)  # pressed onto the wall
    assert dx > 0.15  # and slid along it
    assert np.hypot(dx, dz) < 0.25
    env2, _ = _env(room, (0, 0, -1.85), yaw, (0, 0, 1.5), EnvConfig(sliding=False))
    env2.step([MOVE_FORWARD])
    moved = env2.pos[0] - np.array([0, 0, -1.85])
    assert moved[0] == pytest.approx(-moved[2], abs=1e-6)  # no sliding: only along the heading
    assert np.hypot(moved[0], moved[2]) < 0.08
    env3, _ = _env(room, (0, 0, 0), yaw, (0, 0, 1.5))
    _, _, _, _, infos = env3.step([MOVE_FORWARD])
    assert infos[0]["collided"] is False


def test_step_cap_truncates_at_500(room):
    env, _ = _env(room, (0, 0, 0), 0.0, (2, 0, 1))
    for _ in range(499):
        _, _, te, tr, _ = env.step([TURN_LEFT])
        assert not te[0] and not tr[0]
    _, _, te, tr, infos = env.step([TURN_LEFT])
    assert tr[0] and not te[0]
    assert infos[0]["metrics"]["steps"] == 500 and infos[0]["metrics"]["success"] == 0.0
    assert "depth" in infos[0]["final_observation"]


def test_collision_cap_terminates_at_200(room):
    env, _ = _env(room, (0, 0, -1.85), 0.0, (0, 0, 1.5))  # facing the wall head-on
    start = env.pos[0].copy()
    for t in range(199):
        _, _, te, _, infos = env.step([MOVE_FORWARD])
        # At the wall: every step, the first included, collides; the first gets at most 0.1 m closer, then none.
        assert not te[0] and infos[0]["collided"] is True and env.collisions[0] == t + 1
        assert np.hypot(*(env.pos[0] - start)[[0, 2]]) < (0.1 if t == 0 else 1e-9)
        if t == 0:
            start = env.pos[0].copy()
    _, _, te, tr, infos = env.step([MOVE_FORWARD])
    assert te[0] and not tr[0]
    assert infos[0]["metrics"]["collisions"] == 200 and infos[0]["metrics"]["steps"] == 200


def test_success_only_on_stop_and_strictly_inside_radius(room):
    env, _ = _env(room, (0, 0, 0.1), 0.0, (0, 0, 0))
    _, r, te, _, _ = env.step([TURN_LEFT])  # within 0.2 m but no STOP: not over
    assert not te[0]
    _, r, te, _, infos = env.step([STOP])
    assert te[0] and infos[0]["metrics"]["success"] == 1.0
    assert r[0] == pytest.approx(2.5 - 1e-4, abs=1e-6)
    # Property over many stops around the goal: success iff the geodesic distance is < 0.2.
    rng = np.random.default_rng(0)
    for _ in range(40):
        d = rng.uniform(0.12, 0.28)
        a = rng.uniform(0, 2 * np.pi)
        env, _ = _env(room, (d * np.cos(a), 0, d * np.sin(a)), 0.0, (0, 0, 0))
        _, _, _, _, infos = env.step([STOP])
        m = infos[0]["metrics"]
        assert m["success"] == float(m["distance_to_goal"] < 0.2)
        assert m["distance_to_goal"] == pytest.approx(d, abs=0.01)


def test_reward_is_geodesic_progress_plus_slack(room):
    env, _ = _env(room, (0, 0, 1.5), 0.0, (0, 0, -1.5))
    d0 = env.distance[0]
    _, r, _, _, _ = env.step([MOVE_FORWARD])
    assert r[0] == pytest.approx((d0 - env.distance[0]) - 1e-4, abs=1e-6)
    assert d0 - env.distance[0] == pytest.approx(0.25, abs=0.01)


def test_spl_and_softspl_hand_computed(room):
    assert spl(True, 5.0, 10.0) == 0.5 and spl(False, 5.0, 5.0) == 0.0 and spl(True, 5.0, 4.0) == 1.0
    assert soft_spl(1.0, 4.0, 8.0) == pytest.approx(0.75 * 0.5)
    assert soft_spl(5.0, 4.0, 4.0) == 0.0
    # Straight run 3 m towards the goal, 11 forward steps, then STOP 0.25 m short: a failure.
    env, _ = _env(room, (0, 0, 1.5), 0.0, (0, 0, -1.5))
    l = env.start_distance[0]
    assert l == pytest.approx(3.0, abs=0.02)
    for _ in range(11):
        env.step([MOVE_FORWARD])
    _, _, _, _, infos = env.step([STOP])
    m = infos[0]["metrics"]
    assert m["path_length"] == pytest.approx(2.75) and m["success"] == 0.0 and m["spl"] == 0.0
    assert m["soft_spl"] == pytest.approx((1 - m["distance_to_goal"] / l) * l / max(2.75, l))
    # A detour: 9 turns (90 deg), 2 steps sideways, 9 turns back, 12 steps down, 9 turns, 2 back, STOP.
    env, _ = _env(room, (0, 0, 1.5), 0.0, (0, 0, -1.5))
    l = env.start_distance[0]
    plan = [TURN_RIGHT] * 9 + [MOVE_FORWARD] * 2 + [TURN_LEFT] * 9 + [MOVE_FORWARD] * 12 + [TURN_LEFT] * 9 + [MOVE_FORWARD] * 2 + [STOP]
    for a in plan:
        _, _, _, _, infos = env.step([a])
    m = infos[0]["metrics"]
    assert m["path_length"] == pytest.approx(4.0, abs=1e-6)
    assert m["success"] == 1.0 and m["spl"] == pytest.approx(l / 4.0)
    assert m["steps"] == len(plan) and m["collisions"] == 0
    # SPL's l: by default the simulator's geodesic at reset (current habitat-lab's SPL reads DistanceToGoal
    # then), even when the episode records another value; spl_distance="episode" takes the recorded one.
    ep = Episode("e1", "room", [0, 0, 1.5], yaw_to_quat(0.0), [0, 0, -1.5], geodesic_distance=3.125)
    for mode, l in (("sim", None), ("episode", 3.125)):
        env = PointNavBatchEnv(EnvConfig(spl_distance=mode), 1, lambda b: ep, room, auto_reset=False)
        env.reset()
        l = env.distance[0] if l is None else l
        for _ in range(12):
            env.step([MOVE_FORWARD])
        _, _, _, _, infos = env.step([STOP])
        m = infos[0]["metrics"]
        assert m["geodesic_distance"] == l and m["success"] == 1.0
        assert m["spl"] == pytest.approx(l / max(3.0, l))
        assert m["geodesic_distance"] == (pytest.approx(3.0, abs=0.02) if mode == "sim" else 3.125)
    assert EnvConfig().spl_distance == "sim"


def test_depth_matches_analytic_wall_distance(room):
    cam = CameraSpec(32, 32)
    # Facing the -Z wall (inner face z = -2) from z = 0.5: every pixel on it has planar depth 2.5 m.
    env, obs = _env(room, (0, 0, 0.5), 0.0, (0, 0, 1.5), EnvConfig(camera=cam))
    depth = obs["depth"][0, :, :, 0] * 10.0
    assert depth[8:24, 8:24] == pytest.approx(np.full((16, 16), 2.5), abs=1e-4)
    # Turned 20 deg right (yaw -20): the ray of column x_cam meets the wall at planar depth D / (cos t - x_cam sin t).
    t = np.radians(20)
    env, obs = _env(room, (0, 0, 0.5), -t, (0, 0, 1.5), EnvConfig(camera=cam))
    xc = cam.ray_directions()[:32, 0]
    expect = 2.5 / (np.cos(t) - xc * np.sin(t))
    got = obs["depth"][0, 16, :, 0] * 10.0
    hit_x = expect * (np.sin(t) + xc * np.cos(t))
    on_wall = np.abs(hit_x) < 2.9  # columns whose ray meets the -Z wall before the side walls
    assert on_wall.sum() > 20
    assert got[on_wall] == pytest.approx(expect[on_wall], abs=1e-3)


def test_depth_is_clipped_to_max():
    lib = scene_library(box_room(26.0, 4.0), "long")
    cam = CameraSpec(16, 16)
    env, obs = _env(lib, (-12.5, 0, 0), np.radians(-90), (-11.0, 0, 0), EnvConfig(camera=cam), scene="long")
    assert obs["depth"][0, 8, 8, 0] == 1.0  # the far wall is 25 m away


def test_bad_inputs_have_clear_errors(room):
    with pytest.raises(EpisodeError, match="off the navigable area"):
        _env(room, (10, 0, 10), 0.0, (0, 0, 0))
    two = scene_library(box_room(6.0, 4.0, boxes=[(0, 0, 0.2, 4.0, 2.5)]), "split")
    with pytest.raises(EpisodeError, match="another island"):
        _env(two, (-2, 0, 0), 0.0, (2, 0, 0), scene="split")
    with pytest.raises(SceneError, match="unknown scene id"):
        load_scene("not-a-scene")
    with pytest.raises(SceneError, match="not found"):
        load_scene("data/scene_datasets/gibson/Pablo.glb")
    import trimesh
    wall_only = trimesh.creation.box((0.1, 2.0, 3.0))
    with pytest.raises(SceneError, match="floor"):
        build_navgrid(wall_only.slice_plane([0, 0, 0], [1, 0, 0]))


def test_batched_env_matches_single_envs(room):
    rng = np.random.default_rng(1)
    starts = [(rng.uniform(-2.5, 2.5), 0, rng.uniform(-1.5, 1.5)) for _ in range(4)]
    eps = [Episode(f"e{i}", "room", list(s), yaw_to_quat(float(i)), [0.0, 0.0, 0.0]) for i, s in enumerate(starts)]
    batch = PointNavBatchEnv(EnvConfig(camera=CameraSpec(16, 16)), 4, lambda b: eps[b], room, auto_reset=False)
    ob = batch.reset()
    singles = [PointNavBatchEnv(EnvConfig(camera=CameraSpec(16, 16)), 1, lambda b, e=e: e, room, auto_reset=False) for e in eps]
    for s in singles:
        s.reset()
    acts = rng.integers(1, 4, size=(30, 4))
    for a in acts:
        ob, rb, *_ = batch.step(a)
        for i, s in enumerate(singles):
            o, r, *_ = s.step(a[i:i + 1])
            assert np.array_equal(o["depth"][0], ob["depth"][i]) and r[0] == rb[i]


def test_depth_of_rays_that_hit_nothing():
    import trimesh

    # A floor and no ceiling: the upper half of the view hits nothing, the lower half the floor.
    floor = trimesh.creation.box((8.0, 0.1, 8.0), trimesh.transformations.translation_matrix([0, -0.05, 0]))
    lib = scene_library(floor, "open")
    readings = {}
    for miss in ("zero", "max"):
        cam = CameraSpec(16, 16, depth_miss=miss)
        _, obs = _env(lib, (0, 0, 0), 0.0, (1.0, 0, 1.0), EnvConfig(camera=cam), scene="open")
        readings[miss] = obs["depth"][0, :, :, 0]
    assert CameraSpec().depth_miss == "zero"  # habitat-sim: 0 for no hit
    hit = readings["max"] < 1.0  # the floor (4 m to its edge, 1.25 m below the camera); the rest is sky
    assert not hit[:8].any() and hit[12:].all()
    assert np.array_equal(readings["zero"][hit], readings["max"][hit])
    assert np.all(readings["zero"][~hit] == 0.0) and np.all(readings["max"][~hit] == 1.0)


def test_render_refills_only_changed_rows_exactly(room):
    # The renderer keeps each row's rays and recomputes only agents that moved or turned: after a walk with
    # turns, wall bumps and resets, the depth equals a fresh renderer's for the same poses, bit for bit.
    from nav_common.sim.render import Renderer

    rng = np.random.default_rng(2)
    eps = [Episode(f"e{i}", "room", [rng.uniform(-2.5, 2.5), 0.0, rng.uniform(-1.5, 1.5)], yaw_to_quat(float(i)),
                   [0.0, 0.0, 0.0]) for i in range(4)]
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(16, 16)), 4, lambda b: eps[b], room)
    env.reset()
    for a in rng.choice(4, size=(60, 4), p=[0.05, 0.55, 0.2, 0.2]):
        obs, *_ = env.step(a)
    depth = np.zeros_like(obs["depth"])
    Renderer(env.cfg.camera, [room.get("room").mesh], max_batch=4).render(env.slot, env.pos, env.yaw, depth)
    assert np.array_equal(depth, obs["depth"])
