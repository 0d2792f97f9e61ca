"""Top-down navigability grid for a cylinder agent, derived from a mesh (or a habitat navmesh).

A cell is navigable when (a) a floor exists under it: an upward-facing surface with at least
`agent_height` of clearance above it, (b) no geometry crosses the band (floor + max_climb,
floor + agent_height) inside the cell, (c) no neighbouring floor differs by more than max_climb,
and (d) it is farther than `agent_radius` from every non-navigable cell. Thin walls (single quads)
are caught by slicing the mesh with horizontal planes, horizontal overhangs by vertical rays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import trimesh
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh
from scipy import ndimage
from scipy.spatial import cKDTree

from nav_common.errors import EpisodeError, SceneError
from nav_common.sim.grid import GridSpec


@dataclass(frozen=True)
class AgentSpec:
    height: float = 1.5
    radius: float = 0.1
    max_climb: float = 0.2


@dataclass
class NavGrid:
    spec: GridSpec
    navigable: np.ndarray  # bool [rows, cols]
    height: np.ndarray  # float32 floor Y per cell, NaN where there is no floor
    islands: np.ndarray  # int32 label per cell, 0 = not navigable
    agent: AgentSpec = field(default_factory=AgentSpec)

    def __post_init__(self):
        self.island_ids = np.unique(self.islands[self.islands > 0])
        counts = np.bincount(self.islands.ravel(), minlength=int(self.islands.max()) + 1)
        self.island_area = counts.astype(np.float64) * self.spec.cell**2  # m² per label
        # Clearance (metres to the nearest non-navigable cell): its gradient is the wall normal for sliding.
        padded = np.pad(self.navigable, 1).astype(np.uint8)
        self.clearance = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1] * self.spec.cell
        self._island_radius: dict[int, float] = {}

    # -- point queries (vectorised over leading dims) ------------------------------------------
    def is_navigable(self, x, z) -> np.ndarray:
        i, j = self.spec.to_cell(x, z)
        ok = self.spec.inside(i, j)
        out = np.zeros(np.shape(i), bool)
        out[ok] = self.navigable[i[ok], j[ok]]
        return out

    def island_at(self, x, z) -> np.ndarray:
        i, j = self.spec.to_cell(x, z)
        ok = self.spec.inside(i, j)
        out = np.zeros(np.shape(i), np.int32)
        out[ok] = self.islands[i[ok], j[ok]]
        return out

    def floor_xz(self, x: float, z: float) -> float:
        """Scalar floor height (NaN off the grid or where there is no floor)."""
        i = math.floor((z - self.spec.z0) / self.spec.cell)
        j = math.floor((x - self.spec.x0) / self.spec.cell)
        rows, cols = self.spec.shape
        return self.height.item(i, j) if 0 <= i < rows and 0 <= j < cols else math.nan

    def floor_at(self, x, z) -> np.ndarray:
        i, j = self.spec.to_cell(x, z)
        i = np.clip(i, 0, self.spec.shape[0] - 1)
        j = np.clip(j, 0, self.spec.shape[1] - 1)
        return self.height[i, j]

    def island_radius(self, label: int) -> float:
        """Radius of the island around its centroid (habitat filters starts on islands < 1.5 m)."""
        if label not in self._island_radius:
            ii, jj = np.nonzero(self.islands == label)
            if len(ii) == 0:
                return 0.0
            ci, cj = ii.mean(), jj.mean()
            self._island_radius[label] = float(np.sqrt(((ii - ci) ** 2 + (jj - cj) ** 2).max()) * self.spec.cell)
        return self._island_radius[label]

    def largest_island(self) -> int:
        if len(self.island_ids) == 0:
            return 0
        return int(self.island_ids[np.argmax(self.island_area[self.island_ids])])

    def navigable_area(self, island: int | None = None) -> float:
        if island is None:
            return float(self.navigable.sum() * self.spec.cell**2)
        return float(self.island_area[island])

    def snap(self, p: np.ndarray, max_dist: float = 0.5) -> np.ndarray:
        """The navigable cell centre nearest to p (x, y, z); EpisodeError if none within max_dist."""
        p = np.asarray(p, np.float64)
        i, j = self.spec.to_cell(p[0], p[2])
        if self.spec.inside(i, j) and self.navigable[i, j]:
            return np.array([p[0], self.height[i, j], p[2]])
        r = int(np.ceil(max_dist / self.spec.cell)) + 1
        i0, i1 = max(0, i - r), min(self.spec.shape[0], i + r + 1)
        j0, j1 = max(0, j - r), min(self.spec.shape[1], j + r + 1)
        sub = self.navigable[i0:i1, j0:j1]
        if i0 >= i1 or j0 >= j1 or not sub.any():
            raise EpisodeError(f"point ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) is not within {max_dist} m of the navigable area")
        X, Z = self.spec.centers()
        xs, zs = X[i0:i1, j0:j1][sub], Z[i0:i1, j0:j1][sub]
        d2 = (xs - p[0]) ** 2 + (zs - p[2]) ** 2
        k = int(np.argmin(d2))
        if d2[k] > max_dist**2:
            raise EpisodeError(f"point ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) is not within {max_dist} m of the navigable area")
        ci, cj = self.spec.to_cell(xs[k], zs[k])
        return np.array([xs[k], self.height[ci, cj], zs[k]])

    def sample_point(self, rng: np.random.Generator, island: int | None = None) -> np.ndarray:
        """A uniformly random point inside a navigable cell (cell centre jittered within the cell)."""
        mask = self.navigable if island is None else self.islands == island
        flat = np.flatnonzero(mask)
        if len(flat) == 0:
            raise SceneError("the scene has no navigable cell to sample from")
        k = flat[rng.integers(len(flat))]
        i, j = divmod(int(k), self.spec.shape[1])
        x = self.spec.x0 + (j + rng.uniform(0.05, 0.95)) * self.spec.cell
        z = self.spec.z0 + (i + rng.uniform(0.05, 0.95)) * self.spec.cell
        return np.array([x, self.height[i, j], z])

    # -- motion ----------------------------------------------------------------------------------
    def free_fraction(self, p, d) -> float:
        """Largest t in [0, 1] such that every sample of the segment p -> p + t d is navigable.
        Samples every quarter cell; plain-float loop because it runs per agent per step."""
        spec, nav = self.spec, self.navigable
        rows, cols = spec.shape
        px, pz, dx, dz = float(p[0]), float(p[1]), float(d[0]), float(d[1])
        n = max(2, math.ceil(math.hypot(dx, dz) / (0.25 * spec.cell)) + 1)
        inv, x0, z0 = 1.0 / spec.cell, spec.x0, spec.z0
        prev = 0.0
        for k in range(n):
            t = k / (n - 1)
            i = math.floor((pz + t * dz - z0) * inv)
            j = math.floor((px + t * dx - x0) * inv)
            if not (0 <= i < rows and 0 <= j < cols and nav.item(i, j)):
                return prev
            prev = t
        return 1.0

    def wall_normal(self, p: np.ndarray) -> np.ndarray:
        """Unit (x, z) direction of increasing clearance at p: points away from the nearest wall."""
        fi, fj = self.spec.to_frac(p[0], p[1])
        i, j = int(round(float(fi))), int(round(float(fj)))
        rows, cols = self.spec.shape
        i0, i1, j0, j1 = max(i - 1, 0), min(i + 1, rows - 1), max(j - 1, 0), min(j + 1, cols - 1)
        gx = self.clearance[i, j1] - self.clearance[i, j0]
        gz = self.clearance[i1, j] - self.clearance[i0, j]
        n = np.array([gx, gz])
        norm = np.hypot(*n)
        return n / norm if norm > 0 else n

    def _nav_xz(self, x: float, z: float) -> bool:
        i = math.floor((z - self.spec.z0) / self.spec.cell)
        j = math.floor((x - self.spec.x0) / self.spec.cell)
        rows, cols = self.spec.shape
        return 0 <= i < rows and 0 <= j < cols and bool(self.navigable.item(i, j))

    def try_step(self, p: np.ndarray, d: np.ndarray, sliding: bool = True) -> np.ndarray:
        """Move p (x, z) by d (x, z) as far as navigable. With sliding (habitat's default) the blocked
        remainder slides along the obstacle: of the wall-tangent projection and the two axis-aligned
        parts (the grid's walls are cell edges), the one that advances farthest along d is taken."""
        t = self.free_fraction(p, d)
        if t >= 1.0:
            return p + d
        c = p + t * d
        if not self._nav_xz(c[0], c[1]):  # rounding put the contact point across a cell edge
            c = p
        if not sliding:
            return c
        rem = p + d - c
        candidates = [np.array([rem[0], 0.0]), np.array([0.0, rem[1]])]
        n = self.wall_normal(c)
        into = float(rem @ n)
        if into < 0:
            candidates.append(rem - into * n)
        best, best_gain = c, 1e-9
        for v in candidates:
            q = c + self.free_fraction(c, v) * v
            gain = float((q - c) @ d)
            if gain > best_gain and self._nav_xz(q[0], q[1]):
                best, best_gain = q, gain
        return best


def _cast_down(mesh: trimesh.Trimesh, spec: GridSpec, max_hits: int = 16):
    """All surfaces crossed by a vertical ray through each cell centre: (heights, |normal_y|)."""
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, mesh.triangles.astype(np.float32))
    X, Z = spec.centers()
    n = X.size
    top = float(mesh.bounds[1][1]) + 1.0
    origins = np.stack([X.ravel(), np.full(n, top), Z.ravel()], 1).astype(np.float32)
    dirs = np.tile(np.array([[0, -1, 0]], np.float32), (n, 1))
    normals = mesh.face_normals
    hits_y = np.full((max_hits, n), np.nan, np.float32)
    hits_ny = np.zeros((max_hits, n), np.float32)
    alive = np.arange(n)
    for k in range(max_hits):
        if len(alive) == 0:
            break
        res = scene.run(np.ascontiguousarray(origins[alive]), np.ascontiguousarray(dirs[alive]), output=1)
        prim = res["primID"]
        hit = prim >= 0
        alive = alive[hit]
        y = origins[alive, 1] - res["tfar"][hit]
        hits_y[k, alive] = y
        hits_ny[k, alive] = np.abs(normals[prim[hit], 1])
        origins[alive, 1] = y - 1e-3  # step just past the surface to find the next one
    return hits_y, hits_ny


def _floor_heights(hits_y, hits_ny, agent: AgentSpec) -> np.ndarray:
    """Lowest upward-facing hit with agent_height of clearance to the surface above it."""
    above = np.vstack([np.full((1, hits_y.shape[1]), np.inf, np.float32), hits_y[:-1]])
    above = np.where(np.isnan(above), np.inf, above)
    ok = (hits_ny > 0.7) & ~np.isnan(hits_y) & (above - hits_y >= agent.height)
    cand = np.where(ok, hits_y, np.inf)
    floor = cand.min(axis=0)
    floor[~np.isfinite(floor)] = np.nan
    return floor


def _band_obstacle_points(mesh: trimesh.Trimesh, spec: GridSpec, floor: np.ndarray, agent: AgentSpec,
                          step: float = 0.05) -> np.ndarray:
    """(x, z) samples of horizontal mesh slices that lie in (floor + climb, floor + height) of their cell."""
    valid = floor[~np.isnan(floor)]
    lo, hi = float(valid.min()) + agent.max_climb + 1e-3, float(valid.max()) + agent.height - 1e-3
    out = []
    for y in np.arange(lo, hi, step):
        segs = trimesh.intersections.mesh_plane(mesh, [0.0, 1.0, 0.0], [0.0, float(y), 0.0])  # (k, 2, 3) world
        if len(segs) == 0:
            continue
        a, b = segs[:, 0][:, [0, 2]], segs[:, 1][:, [0, 2]]
        n = np.maximum(2, np.ceil(np.linalg.norm(b - a, axis=1) / (0.25 * spec.cell)).astype(int) + 1)
        t = np.concatenate([np.linspace(0, 1, k) for k in n])
        idx = np.repeat(np.arange(len(segs)), n)
        pts = a[idx] + t[:, None] * (b[idx] - a[idx])
        i, j = spec.to_cell(pts[:, 0], pts[:, 1])
        ok = spec.inside(i, j)
        pts, i, j = pts[ok], i[ok], j[ok]
        f = floor[i, j]
        inband = (y > f + agent.max_climb) & (y < f + agent.height)  # NaN floor (no floor) -> False
        out.append(pts[inband])
    if not out:
        return np.zeros((0, 2))
    # Points closer than a tenth of a cell are redundant for the clearance query.
    pts = np.concatenate(out)
    return np.unique(np.round(pts / (0.1 * spec.cell)), axis=0) * (0.1 * spec.cell)


def build_navgrid(mesh: trimesh.Trimesh, cell: float = 0.05, agent: AgentSpec | None = None, navmesh=None) -> NavGrid:
    """Navigability of `mesh` (Y up) for `agent`; a habitat NavMesh, when given, decides navigability."""
    agent = agent or AgentSpec()
    if navmesh is not None:
        lo, hi = navmesh.bounds()
        spec = GridSpec.covering(lo[0], lo[2], hi[0], hi[2], cell)
        nav, floor = navmesh.rasterize(spec)
    else:
        if mesh is None or len(mesh.faces) == 0:
            raise SceneError("the mesh has no triangles: give a scene file with geometry")
        lo, hi = mesh.bounds
        spec = GridSpec.covering(lo[0], lo[2], hi[0], hi[2], cell)
        hits_y, hits_ny = _cast_down(mesh, spec)
        floor = _floor_heights(hits_y, hits_ny, agent).reshape(spec.shape)
        if np.isnan(floor).all():
            raise SceneError("no floor found: the mesh needs an upward-facing surface with 1.5 m of headroom "
                             "(check the up axis: pass up_axis='z' for Z-up files)")
        has_floor = ~np.isnan(floor)
        # A step higher than max_climb between neighbours is a cliff: neither side may cross it.
        blocked = ~has_floor
        for axis in (0, 1):
            cliff = np.abs(np.diff(floor, axis=axis)) > agent.max_climb
            lo_side = [slice(None)] * 2
            hi_side = [slice(None)] * 2
            lo_side[axis], hi_side[axis] = slice(None, -1), slice(1, None)
            blocked[tuple(lo_side)] |= cliff
            blocked[tuple(hi_side)] |= cliff
        # Clearance is measured to exact obstacle samples (not cell centres) so the radius is honoured
        # to a fraction of a cell; blocked cells count through their centres.
        X, Z = spec.centers()
        obstacles = np.concatenate([_band_obstacle_points(mesh, spec, floor, agent),
                                    np.stack([X[blocked], Z[blocked]], 1)])
        free = has_floor & ~blocked
        nav = np.zeros(spec.shape, bool)
        if len(obstacles):
            d, _ = cKDTree(obstacles).query(np.stack([X[free], Z[free]], 1), distance_upper_bound=agent.radius + 1e-9)
            nav[free] = d > agent.radius
        else:
            nav = free
    if not nav.any():
        raise SceneError("no navigable floor found: no floor cell is farther than the agent radius from obstacles "
                         "(check the up axis: pass up_axis='z' for Z-up files)")
    islands, _ = ndimage.label(nav, structure=np.ones((3, 3), bool))
    return NavGrid(spec, nav, np.where(nav | ~np.isnan(floor), floor, np.nan).astype(np.float32),
                   islands.astype(np.int32), agent)
