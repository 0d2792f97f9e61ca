"""The compiled hot path (nav_common.sim.kernels) equals the code it replaced, bit for bit."""
import numpy as np
import pytest

from nav_common.sim import kernels, motion
from nav_common.sim.render import _MISS
from nav_common.sim.scenes import load_scene


def sample_counts(grid, d):
    return np.array(motion.sample_counts(grid, d), np.int64)


@pytest.mark.parametrize("sliding", [True, False])
def test_compiled_moves_equal_numpy_and_navgrid_try_step(sliding):
    grid = load_scene("proc://train/2?seed=0").grid
    rng = np.random.default_rng(5)
    p = np.array([grid.sample_point(rng)[[0, 2]] for _ in range(400)])
    yaw = rng.uniform(0, 2 * np.pi, 400)
    d = np.stack([-0.25 * np.sin(yaw), -0.25 * np.cos(yaw)], 1)
    hits = 0
    for _ in range(4):  # walking on presses most agents against walls: the sliding rule is what is compared
        ref = np.array([grid.try_step(a, b, sliding) for a, b in zip(p, d)])
        fast = motion.try_step_compiled(grid, p, d, sample_counts(grid, d), sliding)
        assert np.array_equal(fast, ref) and np.array_equal(fast, motion.try_step(grid, p, d, sliding))
        hits += int((np.hypot(*(ref - p).T) < 0.2499).sum())
        p = ref
    assert hits > 300
    # long moves (past the numpy tables' border)
    d = rng.uniform(-1.5, 1.5, size=(400, 2))
    ref = np.array([grid.try_step(a, b, sliding) for a, b in zip(p, d)])
    fast = motion.try_step_compiled(grid, p, d, sample_counts(grid, d), sliding)
    assert np.array_equal(fast, ref) and np.array_equal(fast, motion.try_step(grid, p, d, sliding))
    # starts off the grid (NavGrid.try_step's wall_normal would index past it; motion clips, as the kernel does)
    p, d = rng.uniform(-40, 40, size=(50, 2)), rng.uniform(-1.5, 1.5, size=(50, 2))
    fast = motion.try_step_compiled(grid, p, d, sample_counts(grid, d), sliding)
    assert np.array_equal(fast, motion.try_step(grid, p, d, sliding))


def numpy_depth(tfar, min_depth, max_depth, miss_zero):
    """Renderer.render's depth postprocess before the kernel, as numpy ufuncs."""
    depth = np.minimum(tfar, np.float32(max_depth))
    np.maximum(np.float32(min_depth), depth, out=depth)
    if miss_zero:
        np.copyto(depth, min_depth, where=tfar > _MISS)
    if min_depth:
        depth -= min_depth
    depth *= 1.0 / (max_depth - min_depth)
    return depth


@pytest.mark.parametrize("min_depth,max_depth,miss_zero", [(0.0, 10.0, True), (0.5, 5.0, False), (0.1, 3.3, True)])
def test_compiled_depth_equals_numpy_postprocess(min_depth, max_depth, miss_zero):
    rng = np.random.default_rng(0)
    tfar = rng.uniform(0, 12, size=(4, 256)).astype(np.float32)
    tfar[:, ::7] = 1e37  # misses
    tfar[:, 1::11] = min_depth  # exactly on the clip bounds
    tfar[:, 2::11] = max_depth
    out = np.empty_like(tfar)
    kernels.depth_postprocess(tfar, out, min_depth, max_depth, miss_zero, np.float32(_MISS))
    assert np.array_equal(out, numpy_depth(tfar, min_depth, max_depth, miss_zero))


def numpy_rays(cam_dirs, eye, yaws):
    """Renderer.render's ray buffers before the kernel: origins broadcast, directions by one batched matmul."""
    s, c = np.sin(yaws), np.cos(yaws)
    basis = np.zeros((len(yaws), 3, 3), np.float32)
    basis[:, 0, 0], basis[:, 0, 2], basis[:, 1, 1], basis[:, 2, 0], basis[:, 2, 2] = c, -s, 1.0, -s, -c
    return np.broadcast_to(eye[:, None], (len(eye), len(cam_dirs), 3)), np.matmul(cam_dirs[None], basis)


def test_compiled_rays_equal_numpy_and_refill_only_changed_rows():
    from nav_common.sim.render import CameraSpec

    rng = np.random.default_rng(1)
    cam_dirs = CameraSpec(24, 16, hfov=79.0).ray_directions().astype(np.float32)
    b = 12
    origins, dirs = np.zeros((b, len(cam_dirs), 3), np.float32), np.zeros((b, len(cam_dirs), 3), np.float32)
    last_eye, last_yaw = np.full((b, 3), np.nan, np.float32), np.full(b, np.nan)
    eye = rng.uniform(-20, 20, (b, 3)).astype(np.float32)
    yaws = np.concatenate([rng.uniform(-7, 7, b - 4), [0.0, np.pi / 2, -np.pi, np.radians(10) * 37]])
    for step in range(4):
        kernels.fill_rays(origins, dirs, cam_dirs, eye, yaws, np.sin(yaws), np.cos(yaws), last_eye, last_yaw)
        o, d = numpy_rays(cam_dirs, eye, yaws)
        keep = slice(1 if step else 0, None)  # row 0 keeps its pose after step 0: its (scribbled) rays stay
        assert np.array_equal(origins[keep], o[keep]) and np.array_equal(dirs[keep], d[keep])
        assert step == 0 or ((origins[0] == -1).all() and (dirs[0] == -1).all())
        np.testing.assert_array_equal(last_eye, eye)
        origins[0], dirs[0] = -1, -1
        eye, yaws = eye.copy(), yaws.copy()
        eye[1::2] += 0.25  # odd rows move only, even rows (but 0) turn only
        yaws[2::2] -= 0.1745
