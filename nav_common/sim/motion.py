"""NavGrid.try_step for many agents at once: the same rule, sample for sample, as numpy array operations.

The env moves every MOVE_FORWARD agent of a step through one call per scene instead of a Python loop per
agent. Each function mirrors its scalar twin in navgrid.py operation by operation (same samples, same
float expressions, same candidate order and tie rule), so positions agree with NavGrid.try_step; the
test compares the two on thousands of moves near walls.

At 8-16 agents a step numpy's per-call overhead (~1-3 us) is what costs, not the arithmetic, so the code
is written for few calls: x and z go through each expression together as (2, k, samples) arrays, a cell
lookup is one gather into a flat table padded with _PAD border cells (no bounds masks; indices are clipped
onto the border only when a move could reach past it), and the wall normal of every cell is tabulated once.
"""
from __future__ import annotations

import math
import weakref

import numpy as np

from nav_common.sim.navgrid import NavGrid

_PAD = 8  # border cells around each table: a move of up to _PAD - 1 cells needs no index clipping


class _Tables:
    """Per-grid lookup tables, built on first use and dropped with the grid. Each is flat and rolled so that
    cell (i, j), i and j in [-_PAD, rows + _PAD), sits at index i * width + j (negative indices wrap onto the
    border): no offset to add."""

    def __init__(self, grid: NavGrid):
        spec = grid.spec
        rows, cols = spec.shape
        self.ref = weakref.ref(grid)
        self.width = cols + 2 * _PAD
        self.origin = np.array([spec.x0, spec.z0])[:, None]  # (x, z): row 0 of every (2, ...) array is x
        self.grid_lo = (spec.x0, spec.z0)
        self.grid_hi = (spec.x0 + cols * spec.cell, spec.z0 + rows * spec.cell)
        self.lo = np.array([-_PAD, -_PAD], np.float64)[:, None]
        self.hi = np.array([cols + _PAD - 1, rows + _PAD - 1], np.float64)[:, None]
        self.blocked = self._flat(~grid.navigable, True)  # True where a sample stops
        # What the env reads at a cell: floor height (NaN off the grid) and island (-1 off the grid).
        self.height = self._flat(grid.height, np.nan)
        self.islands = self._flat(grid.islands, -1)
        # NavGrid.wall_normal of every cell (float32 like it), its index clipping done by edge padding.
        normals = _normal_table(grid).reshape(rows, cols, 2)
        self.normals = np.roll(np.pad(normals, ((_PAD, _PAD), (_PAD, _PAD), (0, 0)), mode="edge").reshape(-1, 2),
                               -(_PAD * self.width + _PAD), axis=0)
        # The compiled kernel's view: the unpadded grid (it bounds-checks as the scalar code does).
        self.nav = np.ascontiguousarray(grid.navigable, np.bool_)
        self.normals_grid = np.ascontiguousarray(normals.reshape(-1, 2))

    def _flat(self, a: np.ndarray, border) -> np.ndarray:
        return np.roll(np.pad(a, _PAD, constant_values=border).ravel(), -(_PAD * self.width + _PAD))


def _normal_table(grid: NavGrid) -> np.ndarray:
    """NavGrid.wall_normal at every cell centre, (rows * cols, 2) float32, by the same float operations."""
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


def _index(tab: _Tables, cells: np.ndarray, clip: bool) -> np.ndarray:
    """Table index of float cell indices cells[0] = j, cells[1] = i (from np.floor; overwritten when
    clipping). fmax/fmin: NaN clips onto the border like the integer conversion it replaces."""
    if clip:
        lo, hi = (tab.lo, tab.hi) if cells.ndim == 2 else (tab.lo[..., None], tab.hi[..., None])
        np.fmax(cells, lo, out=cells)
        np.fmin(cells, hi, out=cells)
    flat = cells[1] * tab.width
    flat += cells[0]
    return flat.astype(np.intp)


def cell_index(grid: NavGrid, xz: np.ndarray, clip: bool = True) -> tuple[np.ndarray, _Tables]:
    """Table index of the cells of columns of xz (2, k), as NavGrid's scalar lookups find the cell (they divide
    by the cell size), and the grid's tables: tab.blocked[idx] (not navigable), tab.height[idx] (NaN off the
    grid), tab.islands[idx] (-1 off the grid). clip=False: the caller knows xz is within _PAD cells of the grid."""
    tab = _tables(grid)
    c = xz - tab.origin
    c /= grid.spec.cell
    return _index(tab, np.floor(c, out=c), clip), tab


def sample_counts(grid: NavGrid, d: np.ndarray) -> list[int]:
    """The scalar free_fraction's sample count for each row of d (k, 2), by its own float expression."""
    quarter = 0.25 * grid.spec.cell
    return [max(2, math.ceil(math.hypot(x, z) / quarter) + 1) for x, z in d.tolist()]


_KS = np.arange(256, dtype=np.float64)


def _free(grid: NavGrid, tab: _Tables, p: np.ndarray, d: np.ndarray, last: np.ndarray, top: int,
          clip: bool) -> np.ndarray:
    """free_fraction with each row's sample count n given as last = n - 1 (float, (k,)) and top = max n."""
    ks = _KS[: top + 1] if top < len(_KS) else np.arange(top + 1, dtype=np.float64)
    col = last[:, None]
    t = ks / col  # (k, top + 1); column top lies past every row's last sample
    # The scalar i = floor((pz + t * dz - z0) * inv), x and z at once: (2, k, top + 1).
    cells = t * d.T[:, :, None]
    cells += p.T[:, :, None]
    cells -= tab.origin[..., None]
    cells *= 1.0 / grid.spec.cell
    blocked = tab.blocked[_index(tab, np.floor(cells, out=cells), clip)]
    blocked |= ks > col  # past a row's last sample: the first "blocked" sample is then n, giving t = 1
    first = blocked.argmax(1)
    # The t of the sample before the first blocked one, as the scalar computes it (k / (n - 1)); 0 when it is the first.
    first -= 1
    return np.maximum(first, 0) / last


def _reach_ok(tab: _Tables, p: np.ndarray, top: int) -> bool:
    """No index clipping needed: every p on the grid and no sample farther than _PAD - 1 cells from its p
    (sample k of n lies at k / (n - 1) |d| <= top / 4 cells, since n - 1 >= |d| / (cell / 4))."""
    if top > 4 * (_PAD - 2):
        return False
    (x0, z0), (x1, z1) = tab.grid_lo, tab.grid_hi
    xs, zs = p.T.tolist()  # plain floats: cheaper than four numpy reductions at these sizes
    return x0 <= min(xs) and max(xs) < x1 and z0 <= min(zs) and max(zs) < z1


def free_fraction(grid: NavGrid, p: np.ndarray, d: np.ndarray, n: list[int] | None = None) -> np.ndarray:
    """NavGrid.free_fraction for rows of p (k, 2) and d (k, 2): largest sampled t in [0, 1] with the
    segment navigable up to it. `n`: the rows' sample_counts, when the caller has them."""
    if len(p) == 0:
        return np.zeros(0)
    p, d = np.asarray(p, np.float64), np.asarray(d, np.float64)
    tab = _tables(grid)
    n = sample_counts(grid, d) if n is None else n
    top = max(n)
    return _free(grid, tab, p, d, np.array(n, np.float64) - 1, top, not _reach_ok(tab, p, top))


def wall_normal(grid: NavGrid, c: np.ndarray) -> np.ndarray:
    """NavGrid.wall_normal for rows of c (k, 2) on the grid (within _PAD cells of it), float32 like the scalar."""
    tab = _tables(grid)
    f = c.T - tab.origin
    f /= grid.spec.cell
    f -= 0.5
    return tab.normals[_index(tab, np.rint(f, out=f), False)]  # rint, round(): half to even


def try_step(grid: NavGrid, p: np.ndarray, d: np.ndarray, sliding: bool = True,
             n: list[int] | None = None) -> np.ndarray:
    """NavGrid.try_step for rows of p (k, 2) by d (k, 2) -> (k, 2) positions. `n`: sample_counts(grid, d)."""
    p, d = np.asarray(p, np.float64), np.asarray(d, np.float64)
    if len(p) == 0:
        return p + d
    n = sample_counts(grid, d) if n is None else n
    return try_step_counted(grid, p, d, np.array(n, np.float64) - 1, max(n), sliding)


def try_step_counted(grid: NavGrid, p: np.ndarray, d: np.ndarray, last: np.ndarray, top: int,
                     sliding: bool = True) -> np.ndarray:
    """try_step with the rows' sample counts given as last = n - 1 (float64) and top >= max(n)."""
    out = p + d
    tab = _tables(grid)
    clip = not _reach_ok(tab, p, top)
    t = _free(grid, tab, p, d, last, top, clip)
    hit = (t < 1.0).nonzero()[0]
    m = len(hit)
    if m == 0:
        return out
    p, d, t, end = p[hit], d[hit], t[hit], out[hit]
    c = t[:, None] * d
    c += p
    across = tab.blocked[cell_index(grid, c.T, clip)[0]]  # rounding put the contact point across a cell edge
    c = np.where(across[:, None], p, c)
    if not sliding:
        out[hit] = c
        return out
    rem = end - c
    n32 = wall_normal(grid, c) if not clip else _clipped_normal(grid, c)
    nn = n32.astype(np.float64)
    into = rem[:, 0] * nn[:, 0] + rem[:, 1] * nn[:, 1]
    # Candidates in the scalar loop's order: the two axis-aligned parts of rem, then the wall tangent.
    v = np.zeros((3, m, 2))
    v[0, :, 0], v[1, :, 1] = rem[:, 0], rem[:, 1]
    # The scalar code's `rem - into * n` multiplies a Python float by a float32 array: in float32 (NEP 50).
    tangent = v[2]
    np.subtract(rem, into.astype(np.float32)[:, None] * n32, out=tangent)
    # Their sample counts: hypot(x, 0) is exactly |x|, so the axis parts need no math.hypot.
    quarter = 0.25 * grid.spec.cell
    last = np.maximum(np.ceil(np.abs(rem.T) / quarter), 1.0).ravel().tolist()  # n - 1 = max(2, ceil + 1) - 1
    last += [max(1, math.ceil(math.hypot(x, z) / quarter)) for x, z in tangent.tolist()]
    top = int(max(last)) + 1
    last = np.array(last, np.float64)
    clip = clip or top > 4 * (_PAD - 2)  # the contact points are on the grid; their candidates' reach is top / 4
    v = v.reshape(3 * m, 2)
    cc = np.concatenate([c, c, c])
    q = _free(grid, tab, cc, v, last, top, clip)[:, None] * v
    q += cc
    moved = (q - cc).reshape(3, m, 2)
    gain = moved[:, :, 0] * d[:, 0] + moved[:, :, 1] * d[:, 1]
    ok = ~tab.blocked[cell_index(grid, q.T, clip)[0]].reshape(3, m)
    ok[2] &= into < 0  # the tangent is a candidate only when rem points into the wall
    # A later candidate must gain strictly more: argmax keeps the first of equal maxima, as the loop does.
    gain = np.where(ok, gain, -np.inf)
    k = gain.argmax(0)
    cols = np.arange(m)
    better = gain[k, cols] > 1e-9
    out[hit] = np.where(better[:, None], q.reshape(3, m, 2)[k, cols], c)
    return out


def try_step_compiled(grid: NavGrid, p: np.ndarray, d: np.ndarray, n: np.ndarray, sliding: bool = True,
                      out: np.ndarray | None = None) -> np.ndarray:
    """try_step by the compiled kernel (kernels.try_step_many, the env's path): p, d (k, 2) float64, n (k,)
    int64 sample counts; same positions bit for bit as try_step."""
    from nav_common.sim.kernels import try_step_many  # numba loads on first use, not on import of the sim

    tab = _tables(grid)
    spec = grid.spec
    out = np.empty((len(p), 2)) if out is None else out
    try_step_many(tab.nav, tab.normals_grid, float(spec.x0), float(spec.z0), float(spec.cell),
                  np.ascontiguousarray(p, np.float64), np.ascontiguousarray(d, np.float64),
                  np.ascontiguousarray(n, np.int64), bool(sliding), out)
    return out


def _clipped_normal(grid: NavGrid, c: np.ndarray) -> np.ndarray:
    """wall_normal for contact points that may lie anywhere (rows and columns clipped onto the grid)."""
    spec = grid.spec
    rows, cols = spec.shape
    f = np.rint((c.T - _tables(grid).origin) / spec.cell - 0.5)
    j = np.fmin(np.fmax(f[0], 0), cols - 1)  # fmax/fmin: NaN lands on the border, as in the integer clip
    i = np.fmin(np.fmax(f[1], 0), rows - 1)
    return _tables(grid).normals[(i * (cols + 2 * _PAD) + j).astype(np.intp)]
