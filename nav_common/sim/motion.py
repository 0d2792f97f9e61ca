"""NavGrid.try_step for many agents at once: the same rule, sample for sample, as numpy array operations.

The env moves every MOVE_FORWARD agent of a step through one call per scene instead of a Python loop per
agent. Each function mirrors its scalar twin in navgrid.py operation by operation (same samples, same
float expressions, same candidate order and tie rule), so positions agree with NavGrid.try_step; the
test compares the two on thousands of moves near walls.
"""
from __future__ import annotations

import math
import weakref

import numpy as np

from nav_common.sim.navgrid import NavGrid


_PAD = 1  # a border of non-navigable cells: indices outside the grid are clipped onto it


def _padded(grid: NavGrid) -> tuple[np.ndarray, int]:
    """grid.navigable padded with _PAD non-navigable cells, flattened (one gather per lookup, no bounds masks)."""
    cached = _PADDED.get(id(grid))
    if cached is None or cached[0]() is not grid:
        nav = np.pad(grid.navigable, _PAD).ravel()
        cached = _PADDED[id(grid)] = (weakref.ref(grid), nav, grid.spec.shape[1] + 2 * _PAD)
    return cached[1], cached[2]


_PADDED: dict[int, tuple] = {}


def _lookup(grid: NavGrid, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """navigable[i, j], False outside the grid (indices beyond the padding are clipped onto it)."""
    nav, width = _padded(grid)
    rows, cols = grid.spec.shape
    # ufuncs, not np.clip: its Python wrapper costs more than the clipping at these sizes
    i = np.minimum(np.maximum(i, -_PAD, out=i), rows + _PAD - 1, out=i)
    j = np.minimum(np.maximum(j, -_PAD, out=j), cols + _PAD - 1, out=j)
    return nav[(i + _PAD) * width + (j + _PAD)]


def _nav(grid: NavGrid, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """NavGrid._nav_xz over arrays (it divides by the cell; free_fraction multiplies by its inverse)."""
    spec = grid.spec
    i = np.floor((z - spec.z0) / spec.cell).astype(np.int64)
    j = np.floor((x - spec.x0) / spec.cell).astype(np.int64)
    return _lookup(grid, i, j)


def free_fraction(grid: NavGrid, p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """NavGrid.free_fraction for rows of p (k, 2) and d (k, 2): largest sampled t in [0, 1] with the
    segment navigable up to it."""
    k = len(p)
    if k == 0:
        return np.zeros(0)
    spec = grid.spec
    quarter = 0.25 * spec.cell
    # The scalar code's sample count. np.hypot may differ from its math.hypot in the last ulp, which can only
    # matter next to an integer (a full forward step is exactly 20 quarter cells): redo those with math.hypot.
    r = np.hypot(d[:, 0], d[:, 1]) / quarter
    n = np.maximum(2, np.ceil(r).astype(np.int64) + 1)
    for m in np.flatnonzero(np.abs(r - np.rint(r)) < 1e-6).tolist():
        n[m] = max(2, math.ceil(math.hypot(float(d[m, 0]), float(d[m, 1])) / quarter) + 1)
    ks = np.arange(int(n.max()))
    t = ks[None, :] / (n[:, None] - 1)
    inv = 1.0 / spec.cell
    i = np.floor((p[:, 1:2] + t * d[:, 1:2] - spec.z0) * inv).astype(np.int64)
    j = np.floor((p[:, 0:1] + t * d[:, 0:1] - spec.x0) * inv).astype(np.int64)
    blocked = ~_lookup(grid, i, j) & (ks[None, :] < n[:, None])
    first = blocked.argmax(1)
    prev = t[np.arange(k), np.maximum(first - 1, 0)]
    return np.where(blocked.any(1), np.where(first == 0, 0.0, prev), 1.0)


def wall_normal(grid: NavGrid, c: np.ndarray) -> np.ndarray:
    """NavGrid.wall_normal for rows of c (k, 2), float32 like the scalar version."""
    spec = grid.spec
    rows, cols = spec.shape
    fi = (c[:, 1] - spec.z0) / spec.cell - 0.5
    fj = (c[:, 0] - spec.x0) / spec.cell - 0.5
    i = np.minimum(np.maximum(np.rint(fi).astype(np.int64), 0), rows - 1)  # rint, round(): half to even
    j = np.minimum(np.maximum(np.rint(fj).astype(np.int64), 0), cols - 1)
    cl = grid.clearance
    gx = cl[i, np.minimum(j + 1, cols - 1)] - cl[i, np.maximum(j - 1, 0)]
    gz = cl[np.minimum(i + 1, rows - 1), j] - cl[np.maximum(i - 1, 0), j]
    n = np.stack([gx, gz], 1)
    norm = np.hypot(gx, gz)
    return np.where(norm[:, None] > 0, n / np.where(norm > 0, norm, 1)[:, None], n)


def try_step(grid: NavGrid, p: np.ndarray, d: np.ndarray, sliding: bool = True) -> np.ndarray:
    """NavGrid.try_step for rows of p (k, 2) by d (k, 2) -> (k, 2) positions."""
    p, d = np.asarray(p, np.float64), np.asarray(d, np.float64)
    out = p + d
    t = free_fraction(grid, p, d)
    hit = np.flatnonzero(t < 1.0)
    if len(hit) == 0:
        return out
    p, d, t = p[hit], d[hit], t[hit]
    c = p + t[:, None] * d
    across = ~_nav(grid, c[:, 0], c[:, 1])  # rounding put the contact point across a cell edge
    c[across] = p[across]
    if not sliding:
        out[hit] = c
        return out
    rem = p + d - c
    n32 = wall_normal(grid, c)
    n = n32.astype(np.float64)
    into = rem[:, 0] * n[:, 0] + rem[:, 1] * n[:, 1]
    zero = np.zeros(len(hit))
    # The scalar code's `rem - into * n` multiplies a Python float by a float32 array: in float32 (NEP 50).
    tangent = rem - into.astype(np.float32)[:, None] * n32
    cands = [np.stack([rem[:, 0], zero], 1), np.stack([zero, rem[:, 1]], 1), tangent]
    allowed = [np.ones(len(hit), bool), np.ones(len(hit), bool), into < 0]
    v = np.concatenate(cands)
    cc = np.concatenate([c, c, c])
    dd = np.concatenate([d, d, d])
    q = cc + free_fraction(grid, cc, v)[:, None] * v
    moved = q - cc
    gain = moved[:, 0] * dd[:, 0] + moved[:, 1] * dd[:, 1]
    valid = _nav(grid, q[:, 0], q[:, 1])
    m = len(hit)
    best, best_gain = c.copy(), np.full(m, 1e-9)
    for k in range(3):  # in the scalar loop's order; a later candidate must gain strictly more
        sl = slice(k * m, (k + 1) * m)
        better = allowed[k] & valid[sl] & (gain[sl] > best_gain)
        best[better], best_gain[better] = q[sl][better], gain[sl][better]
    out[hit] = best
    return out
