"""NavGrid.try_step for many agents at once: the same rule, sample for sample, as numpy array operations.

The env moves every MOVE_FORWARD agent of a step through one call per scene instead of a Python loop per
agent. Each function mirrors its scalar twin in navgrid.py operation by operation (same samples, same
float expressions, same candidate order and tie rule), so positions agree with NavGrid.try_step; the
test compares the two on thousands of moves near walls.

At 8-16 agents a step, numpy's per-call overhead (~1 us) is what costs, not the arithmetic: x and z go
through each expression together as (k, 2) arrays, cell lookups are one gather into a padded flat mask,
and the wall normal of every cell is tabulated once per grid.
"""
from __future__ import annotations

import math
import weakref

import numpy as np

from nav_common.sim.navgrid import NavGrid

_PAD = 1  # a border of non-navigable cells: indices outside the grid are clipped onto it


class _Tables:
    """Per-grid lookup tables (built on first use, dropped with the grid). Coordinates travel as
    (2, ...) arrays, x first: each expression then runs over contiguous rows of samples."""

    def __init__(self, grid: NavGrid):
        spec = grid.spec
        rows, cols = spec.shape
        self.ref = weakref.ref(grid)
        self.blocked = ~np.pad(grid.navigable, _PAD).ravel()  # flat, padded: True where a sample stops
        self.width = cols + 2 * _PAD
        self.offset = _PAD * self.width + _PAD
        self.origin = np.array([spec.x0, spec.z0])[:, None]
        self.lo = np.array([-_PAD, -_PAD], np.float64)[:, None]
        self.hi = np.array([cols + _PAD - 1, rows + _PAD - 1], np.float64)[:, None]
        self.cell_hi = np.array([cols - 1, rows - 1], np.float64)[:, None]
        self.normals = _normal_table(grid)  # (rows * cols, 2) float32
        # What the env reads at a cell index: floor height (NaN off the grid) and island (-1 off the grid).
        self.height = np.pad(grid.height, _PAD, constant_values=np.nan).ravel()
        self.islands = np.pad(grid.islands, _PAD, constant_values=-1).ravel()


def _normal_table(grid: NavGrid) -> np.ndarray:
    """NavGrid.wall_normal of every cell, float32 like the scalar version, (rows * cols, 2)."""
    rows, cols = grid.spec.shape
    i, j = (a.ravel() for a in np.indices((rows, cols)))
    cl = grid.clearance
    gx = cl[i, np.minimum(j + 1, cols - 1)] - cl[i, np.maximum(j - 1, 0)]
    gz = cl[np.minimum(i + 1, rows - 1), j] - cl[np.maximum(i - 1, 0), j]
    n = np.stack([gx, gz], 1)
    norm = np.hypot(gx, gz)
    return np.where(norm[:, None] > 0, n / np.where(norm > 0, norm, 1)[:, None], n)


_TABLES: dict[int, _Tables] = {}


def _tables(grid: NavGrid) -> _Tables:
    key = id(grid)
    tab = _TABLES.get(key)
    if tab is None or tab.ref() is not grid:
        tab = _TABLES[key] = _Tables(grid)
        weakref.finalize(grid, _TABLES.pop, key, None)
    return tab


def _flat_index(tab: _Tables, cells: np.ndarray) -> np.ndarray:
    """Flat padded index of float cell indices cells[0] = j, cells[1] = i (from np.floor), clipped onto the
    border (overwrites cells). fmax/fmin: NaN clips onto the border like the integer conversion it replaces."""
    lo, hi = (tab.lo, tab.hi) if cells.ndim == 2 else (tab.lo[..., None], tab.hi[..., None])
    np.fmax(cells, lo, out=cells)
    np.fmin(cells, hi, out=cells)
    flat = cells[1] * tab.width
    flat += cells[0]
    flat += tab.offset
    return flat.astype(np.intp)


def cell_index(grid: NavGrid, xz: np.ndarray) -> tuple[np.ndarray, _Tables]:
    """Flat padded cell index of columns of xz (2, k), as NavGrid's scalar lookups compute the cell
    (they divide by the cell size), and the grid's tables: navigability, floor height and island there are
    tab.blocked[idx], tab.height[idx] (NaN off the grid) and tab.islands[idx] (-1 off the grid)."""
    tab = _tables(grid)
    c = xz - tab.origin
    c /= grid.spec.cell
    return _flat_index(tab, np.floor(c, out=c)), tab


def _not_nav(grid: NavGrid, tab: _Tables, q: np.ndarray) -> np.ndarray:
    """~NavGrid._nav_xz over columns of q (2, k)."""
    return tab.blocked[cell_index(grid, q)[0]]


def sample_counts(grid: NavGrid, d: np.ndarray) -> list[int]:
    """The scalar free_fraction's sample count for each row of d (k, 2). np.hypot may differ from its
    math.hypot in the last ulp, which can only matter next to an integer (a full forward step is exactly
    20 quarter cells): those are redone with math.hypot."""
    quarter = 0.25 * grid.spec.cell
    r = np.hypot(d[:, 0], d[:, 1]) / quarter
    n = np.ceil(r)
    n += 1
    n = np.maximum(n, 2).astype(np.int64).tolist()
    for m in np.flatnonzero(np.abs(r - np.rint(r)) < 1e-6).tolist():
        n[m] = max(2, math.ceil(math.hypot(float(d[m, 0]), float(d[m, 1])) / quarter) + 1)
    return n


_KS = np.arange(256, dtype=np.float64)


def free_fraction(grid: NavGrid, p: np.ndarray, d: np.ndarray, n: list[int] | None = None) -> np.ndarray:
    """NavGrid.free_fraction for rows of p (k, 2) and d (k, 2): largest sampled t in [0, 1] with the
    segment navigable up to it. `n`: the rows' sample_counts, when the caller has them."""
    k = len(p)
    if k == 0:
        return np.zeros(0)
    tab = _tables(grid)
    if n is None:
        n = sample_counts(grid, d)
    top = max(n)
    ks = _KS[: top + 1] if top < len(_KS) else np.arange(top + 1, dtype=np.float64)
    nf = np.array(n, np.float64)[:, None]
    t = ks / (nf - 1)  # (k, top + 1); column top is past every row's last sample (a sentinel, see below)
    # The scalar i = floor((pz + t * dz - z0) * inv), for x and z at once: (2, k, top + 1).
    cells = t * d.T[:, :, None]
    cells += p.T[:, :, None]
    cells -= tab.origin[..., None]
    cells *= 1.0 / grid.spec.cell
    blocked = tab.blocked[_flat_index(tab, np.floor(cells, out=cells))]
    blocked |= ks >= nf  # samples past a row's n: its first "blocked" sample is then n, giving t = 1
    first = blocked.argmax(1)
    t[:, top] = 0.0  # index first - 1 = -1 (blocked at t = 0) reads 0, the scalar's initial prev
    return t[np.arange(k), first - 1]


def wall_normal(grid: NavGrid, c: np.ndarray) -> np.ndarray:
    """NavGrid.wall_normal for rows of c (k, 2), float32 like the scalar version."""
    tab = _tables(grid)
    f = c.T - tab.origin
    f /= grid.spec.cell
    f -= 0.5
    np.rint(f, out=f)  # rint, round(): half to even
    np.fmax(f, 0.0, out=f)
    np.fmin(f, tab.cell_hi, out=f)
    flat = f[1] * grid.spec.shape[1]
    flat += f[0]
    return tab.normals[flat.astype(np.intp)]


def try_step(grid: NavGrid, p: np.ndarray, d: np.ndarray, sliding: bool = True,
             n: list[int] | None = None) -> np.ndarray:
    """NavGrid.try_step for rows of p (k, 2) by d (k, 2) -> (k, 2) positions. `n`: sample_counts(grid, d)."""
    p, d = np.asarray(p, np.float64), np.asarray(d, np.float64)
    out = p + d
    t = free_fraction(grid, p, d, n)
    hit = np.flatnonzero(t < 1.0)
    m = len(hit)
    if m == 0:
        return out
    tab = _tables(grid)
    p, d, t, end = p[hit], d[hit], t[hit], out[hit]
    c = t[:, None] * d
    c += p
    across = _not_nav(grid, tab, c.T)  # rounding put the contact point across a cell edge
    c = np.where(across[:, None], p, c)
    if not sliding:
        out[hit] = c
        return out
    rem = end - c
    n32 = wall_normal(grid, c)
    nn = n32.astype(np.float64)
    into = rem[:, 0] * nn[:, 0] + rem[:, 1] * nn[:, 1]
    # Candidates in the scalar loop's order: the two axis-aligned parts of rem, then the wall tangent.
    v = np.zeros((3, m, 2))
    v[0, :, 0], v[1, :, 1] = rem[:, 0], rem[:, 1]
    # The scalar code's `rem - into * n` multiplies a Python float by a float32 array: in float32 (NEP 50).
    v[2] = rem - into.astype(np.float32)[:, None] * n32
    v = v.reshape(3 * m, 2)
    cc = np.concatenate([c, c, c])
    q = free_fraction(grid, cc, v)[:, None] * v
    q += cc
    moved = (q - cc).reshape(3, m, 2)
    gain = moved[:, :, 0] * d[:, 0] + moved[:, :, 1] * d[:, 1]
    ok = ~_not_nav(grid, tab, q.T).reshape(3, m)
    ok[2] &= into < 0  # the tangent is a candidate only when rem points into the wall
    # A later candidate must gain strictly more: argmax keeps the first of equal maxima, as the loop does.
    gain = np.where(ok, gain, -np.inf)
    k = gain.argmax(0)
    cols = np.arange(m)
    better = gain[k, cols] > 1e-9
    out[hit] = np.where(better[:, None], q.reshape(3, m, 2)[k, cols], c)
    return out
