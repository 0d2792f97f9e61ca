"""Geodesic distance fields (second-order fast marching) and shortest paths on a NavGrid.

Unreachable is +inf, never a large number. The goal is seeded with exact Euclidean distances in a
small disc around it so the field is accurate from the first cell; queries at continuous positions
interpolate bilinearly over the navigable corners only, and never return less than the straight-line
(x, z) distance to the goal: a geodesic is at least the Euclidean distance, FMM's small undershoots aside.

Two forms: DistanceField (float64 on the F-times finer grid; shortest paths need it) and GoalField,
what the env reads every step: the F=2 field averaged back onto the NavGrid's own cells, cropped to
the goal island's bounding box and stored as uint16 millimetres. Averaging 2x2 fine cells loses
nothing measurable (same 0.3-0.6 % median, 2.5-3.0 % max error against the exact oracle as F=2 itself)
and is 4x smaller; the 1 mm quantum is far below the 5 cm grid.
"""
from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import skfmm

from nav_common.errors import EpisodeError
from nav_common.sim.grid import GridSpec
from nav_common.sim.navgrid import NavGrid

_SEED_RADIUS_CELLS = 1.5


class DistanceField:
    """Geodesic distance to one goal point on the goal's island of the navigable area.

    `upsample` F runs fast marching on a grid F times finer than the NavGrid (the navigable mask
    repeated): FMM's error is in its stencil, behind corners, not in the mask, and it shrinks with
    the cell. Against the exact oracle on polygon layouts, F=1 gives ~0.9 % median / 3.8 % max
    relative error and F=2 ~0.6 % / 2.3 % at 4.5x the cost (5 cm cells, 200 pairs): recorded
    distances (episodes, checks) use F=2; the env's per-step reward shaping uses F=1.
    """

    def __init__(self, grid: NavGrid, goal: np.ndarray, upsample: int = 2):
        self.grid, self.upsample = grid, int(upsample)
        spec = grid.spec
        goal = np.asarray(goal, np.float64)
        gi, gj = spec.to_cell(goal[0], goal[2])
        if not (spec.inside(gi, gj) and grid.navigable[gi, gj]):
            goal = grid.snap(goal, what="goal")  # habitat snaps goals too; beyond SNAP_TOLERANCE: error
            gi, gj = spec.to_cell(goal[0], goal[2])
        self.goal = goal
        self.island = int(grid.islands[gi, gj])
        f = self.upsample
        self.fspec = fspec = GridSpec(spec.x0, spec.z0, spec.cell / f, (spec.shape[0] * f, spec.shape[1] * f))
        island = grid.islands == self.island
        if f > 1:
            island = island.repeat(f, 0).repeat(f, 1)
        X, Z = fspec.centers()
        r0 = _SEED_RADIUS_CELLS * fspec.cell
        euclid = np.hypot(X - goal[0], Z - goal[2])
        d = skfmm.distance(np.ma.MaskedArray(euclid - r0, mask=~island), dx=fspec.cell, order=2)
        field = np.where(np.ma.getmaskarray(d), np.inf, np.ma.getdata(d) + r0)
        near = euclid <= r0
        field[near & island] = euclid[near & island]  # exact inside the seed disc
        field[~island] = np.inf
        self.field = field.astype(np.float64)

    def distance_xz(self, x: float, z: float) -> float:
        """Distance at a continuous position, bilinear over the finite corners; inf off the goal's island.
        Plain floats: it runs per agent per step."""
        spec = self.grid.spec
        rows, cols = spec.shape
        ci, cj = math.floor((z - spec.z0) / spec.cell), math.floor((x - spec.x0) / spec.cell)
        if not (0 <= ci < rows and 0 <= cj < cols) or self.grid.islands.item(ci, cj) != self.island:
            return math.inf
        spec = self.fspec
        rows, cols = spec.shape
        fi, fj = (z - spec.z0) / spec.cell - 0.5, (x - spec.x0) / spec.cell - 0.5
        i0, j0 = math.floor(fi), math.floor(fj)
        wi, wj = fi - i0, fj - j0
        total = weight = 0.0
        f = self.field
        for di, dj, w in ((0, 0, (1 - wi) * (1 - wj)), (0, 1, (1 - wi) * wj), (1, 0, wi * (1 - wj)), (1, 1, wi * wj)):
            ii, jj = min(max(i0 + di, 0), rows - 1), min(max(j0 + dj, 0), cols - 1)
            v = f.item(ii, jj)
            if v != math.inf:
                total += w * v
                weight += w
        if weight <= 1e-9:
            return math.inf
        return max(total / weight, math.hypot(x - self.goal[0], z - self.goal[2]))

    def distance(self, p: np.ndarray) -> float:
        return self.distance_xz(float(p[0]), float(p[2]))

    def path(self, start: np.ndarray) -> np.ndarray:
        """Shortest path start -> goal as (k, 3) waypoints: steepest descent over the 8-neighbour
        cell graph, then string-pulled with line-of-sight checks so it hugs corners like a navmesh path."""
        grid, spec = self.grid, self.fspec
        start = np.asarray(start, np.float64)
        if not np.isfinite(self.distance_xz(float(start[0]), float(start[2]))):
            raise EpisodeError("no path: start and goal are on different islands of the navigable area")
        i, j = (int(v) for v in spec.to_cell(start[0], start[2]))
        gi, gj = (int(v) for v in spec.to_cell(self.goal[0], self.goal[2]))
        cells = [(i, j)]
        rows, cols = spec.shape
        offsets = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
        for _ in range(rows * cols):
            if (i, j) == (gi, gj) or self.field[i, j] <= _SEED_RADIUS_CELLS * spec.cell:
                break
            best, best_v = None, self.field[i, j]
            for di, dj in offsets:
                ni, nj = i + di, j + dj
                if 0 <= ni < rows and 0 <= nj < cols:
                    v = self.field[ni, nj]
                    # No corner cutting: a diagonal move needs both side cells free.
                    if di and dj and not (np.isfinite(self.field[ni, j]) and np.isfinite(self.field[i, nj])):
                        continue
                    if v < best_v:
                        best, best_v = (ni, nj), v
            if best is None:
                break
            i, j = best
            cells.append(best)
        X = spec.x0 + (np.array([c[1] for c in cells]) + 0.5) * spec.cell
        Z = spec.z0 + (np.array([c[0] for c in cells]) + 0.5) * spec.cell
        raw = np.concatenate([[start[[0, 2]]], np.stack([X, Z], 1)[1:], [self.goal[[0, 2]]]])
        pulled = [raw[0]]
        k = 0
        while k < len(raw) - 1:
            # Farthest raw point visible from the current anchor (binary search would miss re-occlusion).
            nxt = k + 1
            for m in range(len(raw) - 1, k, -1):
                d = raw[m] - raw[k]
                if grid.free_fraction(raw[k], d) >= 1.0:
                    nxt = m
                    break
            pulled.append(raw[nxt])
            k = nxt
        pts = np.array(pulled)
        ys = grid.floor_at(pts[:, 0], pts[:, 1])
        ys = np.where(np.isnan(ys), self.goal[1], ys)
        return np.stack([pts[:, 0], ys, pts[:, 1]], 1)


UNREACHABLE = 65535  # the uint16 code for +inf
STEP_M = 1e-3  # quantum of stored distances (a larger one only for fields longer than 65.5 m)


class GoalField:
    """A goal's geodesic distance at NavGrid resolution, cropped to its island's box, uint16 quanta.

    `raw` is an (h, w) uint16 view (into a memory-mapped store file, or owned) whose cell (0, 0) is the
    NavGrid cell (i0, j0); UNREACHABLE marks cells off the goal's island. Same queries as DistanceField."""

    __slots__ = ("grid", "goal", "island", "raw", "i0", "j0", "step", "_q")

    def __init__(self, grid: NavGrid, goal: np.ndarray, island: int, raw: np.ndarray, i0: int, j0: int, step: float):
        self.grid, self.goal, self.island = grid, np.asarray(goal, np.float64), int(island)
        self.raw, self.i0, self.j0, self.step = raw, int(i0), int(j0), float(step)
        spec = grid.spec
        # distance_xz's constants as one tuple of plain values: it runs per moving agent per step
        self._q = (spec.x0, spec.z0, spec.cell, spec.shape[0], spec.shape[1], grid.islands, self.island, raw,
                   self.i0, self.j0, raw.shape[0], raw.shape[1], self.step, float(self.goal[0]), float(self.goal[2]),
                   grid.height)

    @classmethod
    def from_distance_field(cls, df: DistanceField) -> "GoalField":
        grid, f = df.grid, df.upsample
        rows, cols = grid.spec.shape
        fine = df.field
        # A NavGrid cell is on the island iff all its f x f fine cells are (the mask was repeated), so the
        # block mean is finite exactly on the island: it is the field at the cell centre, to second order.
        coarse = fine.reshape(rows, f, cols, f).mean(axis=(1, 3)) if f > 1 else fine
        ii, jj = np.nonzero(grid.islands == df.island)
        i0, i1, j0, j1 = int(ii.min()), int(ii.max()) + 1, int(jj.min()), int(jj.max()) + 1
        crop = coarse[i0:i1, j0:j1]
        finite = np.isfinite(crop)
        top = float(crop[finite].max()) if finite.any() else 0.0
        step = max(STEP_M, top / (UNREACHABLE - 1))
        raw = np.full(crop.shape, UNREACHABLE, np.uint16)
        raw[finite] = np.minimum(np.rint(crop[finite] / step), UNREACHABLE - 1).astype(np.uint16)
        return cls(grid, df.goal, df.island, raw, i0, j0, step)

    @property
    def nbytes(self) -> int:
        return self.raw.nbytes

    def distance_xz(self, x: float, z: float) -> float:
        """Distance at a continuous position, bilinear over the finite corners, >= the straight line;
        inf off the goal's island. Plain floats, corners unrolled: it runs per moving agent per step."""
        return self.floor_and_distance(x, z)[1]

    def floor_and_distance(self, x: float, z: float) -> tuple[float, float]:
        """(NavGrid.floor_xz, distance_xz) at (x, z), sharing the cell lookup; (nan, inf) off the goal's island."""
        x0, z0, cell, rows, cols, islands, island, raw, ci0, cj0, h, w, step, gx, gz, height = self._q
        u, v = (z - z0) / cell, (x - x0) / cell
        ci, cj = math.floor(u), math.floor(v)
        if not (0 <= ci < rows and 0 <= cj < cols) or islands.item(ci, cj) != island:
            return math.nan, math.inf
        fi, fj = u - 0.5, v - 0.5
        i0, j0 = math.floor(fi), math.floor(fj)  # >= -1 and <= rows - 1 (cols - 1): (ci, cj) is on the grid
        wi, wj = fi - i0, fj - j0
        # corner rows/cols clamped onto the grid, then into the crop (-1: outside it, skipped)
        ra = (i0 if i0 > 0 else 0) - ci0
        rb = (i0 + 1 if i0 + 1 < rows else rows - 1) - ci0
        ca = (j0 if j0 > 0 else 0) - cj0
        cb = (j0 + 1 if j0 + 1 < cols else cols - 1) - cj0
        ra = ra if 0 <= ra < h else -1
        rb = rb if 0 <= rb < h else -1
        ca = ca if 0 <= ca < w else -1
        cb = cb if 0 <= cb < w else -1
        total = weight = 0.0
        if ra >= 0:
            if ca >= 0:
                val = raw.item(ra, ca)
                if val != UNREACHABLE:
                    wt = (1 - wi) * (1 - wj)
                    total += wt * val
                    weight += wt
            if cb >= 0:
                val = raw.item(ra, cb)
                if val != UNREACHABLE:
                    wt = (1 - wi) * wj
                    total += wt * val
                    weight += wt
        if rb >= 0:
            if ca >= 0:
                val = raw.item(rb, ca)
                if val != UNREACHABLE:
                    wt = wi * (1 - wj)
                    total += wt * val
                    weight += wt
            if cb >= 0:
                val = raw.item(rb, cb)
                if val != UNREACHABLE:
                    wt = wi * wj
                    total += wt * val
                    weight += wt
        y = height.item(ci, cj)
        if weight <= 1e-9:
            return y, math.inf
        return y, max(total * step / weight, math.hypot(x - gx, z - gz))

    def distance(self, p: np.ndarray) -> float:
        return self.distance_xz(float(p[0]), float(p[2]))


def goal_key(scene_id: str, goal) -> tuple:
    """Dictionary key of a (scene, goal): positions as stored in episode files (6 decimals)."""
    if not (isinstance(goal, (list, tuple)) and len(goal) == 3):  # a list (as episodes hold it) needs no array
        goal = np.asarray(goal, np.float64).reshape(3).tolist()
    return (scene_id, *(round(float(v), 6) for v in goal))


class GoalFieldCache:
    """LRU of GoalFields computed on demand (F=2 fast marching, ~30-90 ms a goal): the env's fallback
    for goals that no dataset field store holds (quick-start sampling, foreign episodes)."""

    def __init__(self, max_bytes: int = 256 << 20, store=None):
        self.max_bytes, self.store = max_bytes, store
        self._items: OrderedDict[tuple, GoalField] = OrderedDict()
        self._bytes = 0
        self.computed = 0  # fields computed here (not found in the store): fast marching on the hot path

    def get(self, key: str, grid: NavGrid, goal: np.ndarray) -> GoalField:
        if self.store is not None:
            hit = self.store.get(key, grid, goal)
            if hit is not None:
                return hit
        k = goal_key(key, goal)
        hit = self._items.get(k)
        if hit is not None:
            self._items.move_to_end(k)
            return hit
        f = GoalField.from_distance_field(DistanceField(grid, goal, 2))
        self.computed += 1
        self._items[k] = f
        self._bytes += f.nbytes
        while self._bytes > self.max_bytes and len(self._items) > 1:
            _, old = self._items.popitem(last=False)
            self._bytes -= old.nbytes
        return f


class FieldCache:
    """LRU of distance fields keyed by (scene, goal): episodes repeat goals, FMM costs ~10 ms."""

    def __init__(self, max_bytes: int = 256 << 20, upsample: int = 2):
        self.max_bytes, self.upsample = max_bytes, upsample
        self._items: OrderedDict[tuple, DistanceField] = OrderedDict()
        self._bytes = 0

    def get(self, key: str, grid: NavGrid, goal: np.ndarray) -> DistanceField:
        k = (key, self.upsample, *np.round(np.asarray(goal, np.float64), 4).tolist())
        hit = self._items.get(k)
        if hit is not None:
            self._items.move_to_end(k)
            return hit
        f = DistanceField(grid, goal, self.upsample)
        self._items[k] = f
        self._bytes += f.field.nbytes
        while self._bytes > self.max_bytes and len(self._items) > 1:
            _, old = self._items.popitem(last=False)
            self._bytes -= old.field.nbytes
        return f


def geodesic_distance(grid: NavGrid, a: np.ndarray, b: np.ndarray) -> float:
    """Geodesic distance between two points (inf when on different islands)."""
    return DistanceField(grid, b).distance(np.asarray(a, np.float64))
