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
