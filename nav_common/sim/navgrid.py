"""Top-down navigability grid for a cylinder agent, derived from a mesh (or a habitat navmesh).

A cell is navigable when (a) a floor exists under it: an upward-facing surface with at least
`agent_height` of clearance above it (a surface facing down seen from above is a ceiling's back, not
a floor; a mesh wound inside out throughout is detected and read the other way round), (b) no geometry crosses the band (floor + max_climb,
floor + agent_height) inside the cell, (c) no neighbouring floor differs by more than max_climb,
and (d) it is farther than `agent_radius` from every non-navigable cell. Thin walls (single quads)
are caught by slicing the mesh with horizontal planes, horizontal overhangs by vertical rays.
Vertices are snapped to 10 µm and distances compared with a 1 µm margin, so the same geometry
stored as float32 (.glb) or as decimal text (.obj) gives the same grid bit for bit.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh
from scipy import ndimage
from scipy.spatial import cKDTree

from nav_common.errors import EpisodeError, SceneError, SceneWarning
from nav_common.sim.grid import GridSpec
from nav_common.sim.settings import MAX_GRID_CELLS, SNAP_TOLERANCE  # noqa: F401  (re-exported)
from nav_common.sim.mesh_io import find_stray_parts, require_finite

# One tolerance for "this point is on the navigable area": the env's start snap, the goal snap of the
# distance fields and `nav-dataset check` all use it; farther points are errors, never silent moves.
_COORD_DECIMALS = 5  # vertices snapped to 10 µm: float32 and decimal copies of a mesh become equal
_DIST_EPS = 1e-6  # m: a cell must clear the radius (and a step the climb) by more than rounding noise
_CHUNK_CELLS = 1 << 20  # vertical rays per Embree batch: bounds the hit buffers to ~130 MB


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

    def snap(self, p: np.ndarray, max_dist: float = SNAP_TOLERANCE, what: str = "point") -> np.ndarray:
        """The navigable cell centre nearest to p (x, y, z); EpisodeError naming `what`, p and its distance
        to the navigable area when that is more than max_dist."""
        p = np.asarray(p, np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise EpisodeError(f"{what} {p.tolist()} is not a finite (x, y, z) point (NaN or infinite): fix it")
        i, j = self.spec.to_cell(p[0], p[2])
        if self.spec.inside(i, j) and self.navigable[i, j]:
            return np.array([p[0], self.height[i, j], p[2]])
        reach = max(max_dist, 1.0)  # look farther than allowed so the error can say how far it is
        r = int(np.ceil(reach / self.spec.cell)) + 1
        i0, i1 = max(0, i - r), min(self.spec.shape[0], i + r + 1)
        j0, j1 = max(0, j - r), min(self.spec.shape[1], j + r + 1)
        sub = self.navigable[i0:i1, j0:j1] if i0 < i1 and j0 < j1 else np.zeros((0, 0), bool)
        d2, k = math.inf, 0
        if sub.any():
            X, Z = self.spec.centers()
            xs, zs = X[i0:i1, j0:j1][sub], Z[i0:i1, j0:j1][sub]
            dd = (xs - p[0]) ** 2 + (zs - p[2]) ** 2
            k = int(np.argmin(dd))
            d2 = float(dd[k])
        if d2 > max_dist**2:
            far = f"{math.sqrt(d2):.2f} m" if d2 <= reach**2 else f"more than {reach:g} m"
            raise EpisodeError(f"{what} ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) is {far} from the navigable area "
                               f"(snap tolerance {max_dist:g} m): it lies inside a wall or off the floor; move it")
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


def _surface_hits(scene, normals_y: np.ndarray, X: np.ndarray, Z: np.ndarray, top: float, max_hits: int = 16):
    """Every surface of `scene` crossed by a vertical ray down through each (X, Z): heights and signed
    normal Y, (max_hits, n)."""
    n = X.size
    origins = np.stack([X, np.full(n, top), Z], 1).astype(np.float32)
    dirs = np.tile(np.array([[0, -1, 0]], np.float32), (n, 1))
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
        # 0.1 mm steps: a ray through an edge may hit either triangle, one float32 ulp apart
        hits_y[k, alive] = np.round(y.astype(np.float64), 4)
        hits_ny[k, alive] = normals_y[prim[hit]]
        origins[alive, 1] = y - 1e-3  # step just past the surface to find the next one
    return hits_y, hits_ny


def _surface_scenes(mesh: trimesh.Trimesh) -> list:
    """Embree scenes of the up-facing, down-facing and other faces, with their normals' Y. Apart, two
    coincident faces of opposite facing (a box's bottom on the floor) are both seen, never one at random."""
    ny = np.asarray(mesh.face_normals[:, 1], np.float32)
    out = []
    for part in (ny > 0.7, ny < -0.7, np.abs(ny) <= 0.7):
        if part.any():
            scene = rtcs.EmbreeScene()
            TriangleMesh(scene, mesh.triangles[part].astype(np.float32))
            out.append((scene, ny[part]))
    return out


def _ordered(hits_y, hits_ny, facing: int):
    """Hits top-down per column; at one height the face pointing down in this reading comes first,
    so a surface in contact with another (box on floor) never gets headroom through it."""
    q = np.where(np.isnan(hits_y), np.inf, -hits_y)
    order = np.lexsort((facing * hits_ny, q), axis=0)
    return np.take_along_axis(hits_y, order, 0), np.take_along_axis(hits_ny, order, 0)


def _above(a: np.ndarray, fill) -> np.ndarray:
    """Row k holds row k-1 of a (the surface above along the ray), `fill` for the first."""
    return np.vstack([np.full((1, a.shape[1]), fill, a.dtype), a[:-1]])


def _floor_heights(hits_y, hits_ny, agent: AgentSpec, facing: int = 1, suspect: bool = False) -> np.ndarray:
    """Lowest hit facing `facing` (+1 up, -1 down) with agent_height of clearance above it. With `suspect`,
    the lowest hit facing the other way whose clearance is not closed by a surface facing `facing` (the
    inside of a closed solid is): ceiling undersides, or floor patches with flipped faces."""
    above = _above(hits_y, np.nan)
    room = np.where(np.isnan(above), np.inf, above) - hits_y >= agent.height
    ok = (facing * hits_ny > 0.7) & ~np.isnan(hits_y) & room
    if suspect:
        ok = (facing * hits_ny < -0.7) & ~np.isnan(hits_y) & room & ~(facing * _above(hits_ny, np.float32(0)) > 0.7)
    cand = np.where(ok, hits_y, np.inf)
    if cand.shape[0] == 0:  # no ray of this chunk crossed any surface
        return np.full(hits_y.shape[1], np.nan, np.float32)
    floor = cand.min(axis=0)
    floor[~np.isfinite(floor)] = np.nan
    return floor


def _winding_votes(hits_y, hits_ny, agent: AgentSpec) -> tuple[int, int]:
    """(agree, disagree): bounds of free space (>= agent_height between consecutive hits, or above the top
    one) whose normals face into that space, as a well-wound mesh's do, and those facing away from it.
    Each free gap gives its lower surface's vote and, when it has a ceiling, its upper surface's."""
    above_y = _above(hits_y, np.nan)
    free = ~np.isnan(hits_y) & ((above_y - hits_y >= agent.height) | np.isnan(above_y))
    horiz = np.abs(hits_ny) > 0.7
    lower = np.where(horiz, np.sign(hits_ny), 0.0)  # +1: faces up, into the gap
    up_ny = _above(hits_ny, np.float32(0))
    upper = np.where((np.abs(up_ny) > 0.7) & ~np.isnan(above_y), -np.sign(up_ny), 0.0)  # +1: faces down
    votes = np.concatenate([lower[free], upper[free]])
    return int((votes > 0).sum()), int((votes < 0).sum())


def _floors(mesh: trimesh.Trimesh, spec: GridSpec, agent: AgentSpec, name: str) -> np.ndarray:
    """Floor height per cell (NaN: none), reading the winding the way most free space says (a SceneWarning
    when it is inside out) and warning about surfaces with headroom left out because they face down."""
    scenes = _surface_scenes(mesh)
    top = float(mesh.bounds[1][1]) + 1.0
    X, Z = spec.centers()
    X, Z = X.ravel(), Z.ravel()
    up, down, sus_up, sus_down = (np.empty(X.size, np.float32) for _ in range(4))
    agree = disagree = 0
    for a in range(0, X.size, _CHUNK_CELLS):
        sl = slice(a, a + _CHUNK_CELLS)
        hits = [_surface_hits(sc, ny, X[sl], Z[sl], top) for sc, ny in scenes]
        hy, hny = np.concatenate([h[0] for h in hits]), np.concatenate([h[1] for h in hits])
        rows = ~np.isnan(hy).all(axis=1)
        hy, hny = hy[rows], hny[rows]
        for f, floor_f, sus_f in ((1, up, sus_up), (-1, down, sus_down)):
            fy, fny = _ordered(hy, hny, f)
            floor_f[sl], sus_f[sl] = _floor_heights(fy, fny, agent, f), _floor_heights(fy, fny, agent, f, True)
        ag, dis = _winding_votes(*_ordered(hy, hny, 1), agent)
        agree, disagree = agree + ag, disagree + dis
    floor, suspect = up, sus_up
    if disagree > agree:
        warnings.warn(f"{name}: the mesh is wound inside out ({disagree / (agree + disagree):.0%} of the surfaces "
                      "bounding free space face away from it): its floors are read as the faces pointing down",
                      SceneWarning, stacklevel=3)
        floor, suspect = down, sus_down
    left_out = ~np.isnan(suspect) & ~(floor <= suspect)
    if left_out.sum() * spec.cell**2 >= 1.0:
        warnings.warn(f"{name}: {left_out.sum() * spec.cell**2:.1f} m² of surface with headroom faces down "
                      "(ceiling undersides, or floor patches with flipped faces): not counted as floor",
                      SceneWarning, stacklevel=3)
    return floor.reshape(spec.shape)


def _check_horizontal(mesh: trimesh.Trimesh, name: str) -> None:
    """SceneError when no face could be a floor: only walls, or only degenerate (zero-area) triangles."""
    area = np.asarray(mesh.area_faces, np.float64)
    if not (area > 1e-12).any():
        raise SceneError(f"{name}: every triangle has zero area (degenerate faces only): the exporter wrote "
                         "collapsed geometry; re-export the scene")
    ny = np.asarray(mesh.face_normals[:, 1], np.float64)
    if not ((np.abs(ny) > 0.7) & (area > 1e-12)).any():
        raise SceneError(f"{name}: no horizontal surface at all (only walls or steep faces): a floor is needed; "
                         "check the up axis (up_axis='auto', 'y' or 'z') or add the floor")


def _warn_if_ceiling(floor: np.ndarray, lo, hi, agent: AgentSpec, name: str) -> None:
    """A SceneWarning when every floor found lies at the top of the mesh with walls reaching at least an
    agent's height below it: the 'floor' is most likely a ceiling (the real floor missing or wound away)."""
    lowest = float(np.nanmin(floor))
    if lowest >= float(hi[1]) - 0.05 and lowest - float(lo[1]) >= agent.height:
        warnings.warn(f"{name}: the only floor found is at the top of the mesh (y = {lowest:.2f} m, geometry "
                      f"reaches {lowest - float(lo[1]):.2f} m below it): it is probably a ceiling and the floor is "
                      "missing; the agent will walk on the ceiling. Check the file (or the up axis)",
                      SceneWarning, stacklevel=3)


def _check_size(spec: GridSpec, lo, hi, max_cells: int, name: str, mesh: trimesh.Trimesh | None) -> None:
    """SceneError naming the extent and the likely cause when the grid would exceed max_cells."""
    n = spec.shape[0] * spec.shape[1]
    if n <= max_cells:
        return
    what = (f"{name}: scene extent {hi[0] - lo[0]:.0f} × {hi[2] - lo[2]:.0f} m at {spec.cell * 100:g} cm cells is "
            f"{n / 1e6:.0f} M cells (limit {max_cells / 1e6:g} M)")
    stray = None
    if mesh is not None:
        stray = find_stray_parts(mesh)
    if stray is not None:
        raise SceneError(f"{what}: {stray.describe()}; drop them with drop_stray=True (--drop-stray)")
    raise SceneError(f"{what}: a stray triangle far from the rest? Crop the file, or raise max_cells "
                     "(--max-grid-cells) if the scene is really this large")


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


def build_navgrid(mesh: trimesh.Trimesh, cell: float = 0.05, agent: AgentSpec | None = None, navmesh=None,
                  max_cells: int = MAX_GRID_CELLS) -> NavGrid:
    """Navigability of `mesh` (Y up) for `agent`; a habitat NavMesh, when given, decides navigability.
    SceneError for non-finite vertices and for grids above max_cells (naming a stray part if there is one)."""
    agent = agent or AgentSpec()
    if navmesh is not None:
        lo, hi = navmesh.bounds()
        spec = GridSpec.covering(lo[0], lo[2], hi[0], hi[2], cell)
        _check_size(spec, lo, hi, max_cells, Path(navmesh.source).name or "the navmesh", None)
        nav, floor = navmesh.rasterize(spec)
    else:
        if mesh is None or len(mesh.faces) == 0:
            raise SceneError("the mesh has no triangles: give a scene file with geometry")

        name = Path(str(mesh.metadata.get("source", "mesh"))).name
        require_finite(mesh.vertices, mesh.faces, name)
        # Snapped float64 copy: the grid depends on the geometry, not on how the file stored its numbers.
        mesh = trimesh.Trimesh(np.round(np.asarray(mesh.vertices, np.float64), _COORD_DECIMALS),
                               np.asarray(mesh.faces), process=False)
        _check_horizontal(mesh, name)
        lo, hi = mesh.bounds
        spec = GridSpec.covering(lo[0], lo[2], hi[0], hi[2], cell)
        _check_size(spec, lo, hi, max_cells, name, mesh)
        floor = _floors(mesh, spec, agent, name)
        if np.isnan(floor).all():
            raise SceneError(f"{name}: no floor found: the mesh needs an upward-facing surface with "
                             f"{agent.height} m of headroom (check the up axis: up_axis='auto', 'y' or 'z')")
        _warn_if_ceiling(floor, lo, hi, agent, name)
        has_floor = ~np.isnan(floor)
        # A step higher than max_climb between neighbours is a cliff: neither side may cross it, and the
        # clearance counts from the cliff's edge (between the two centres), e.g. a wall whose top is a floor.
        X, Z = spec.centers()
        blocked, edges = ~has_floor, []
        for axis in (0, 1):
            cliff = np.abs(np.diff(floor, axis=axis)) > agent.max_climb + _DIST_EPS
            lo_side = [slice(None)] * 2
            hi_side = [slice(None)] * 2
            lo_side[axis], hi_side[axis] = slice(None, -1), slice(1, None)
            lo_s, hi_s = tuple(lo_side), tuple(hi_side)
            blocked[lo_s] |= cliff
            blocked[hi_s] |= cliff
            edges.append(np.stack([(X[lo_s] + X[hi_s])[cliff] / 2, (Z[lo_s] + Z[hi_s])[cliff] / 2], 1))
        # Clearance is measured to exact obstacle samples (not cell centres) so the radius is honoured
        # to a fraction of a cell; cells without a floor count through their centres.
        obstacles = np.concatenate([_band_obstacle_points(mesh, spec, floor, agent), *edges,
                                    np.stack([X[~has_floor], Z[~has_floor]], 1)])
        free = has_floor & ~blocked
        nav = np.zeros(spec.shape, bool)
        if len(obstacles):
            # A centre exactly one radius from a wall is decided by the margin, not by float rounding.
            r = agent.radius + _DIST_EPS
            d, _ = cKDTree(obstacles).query(np.stack([X[free], Z[free]], 1), distance_upper_bound=r + _DIST_EPS)
            nav[free] = d > r
        else:
            nav = free
    if not nav.any():
        raise SceneError("no navigable floor found: no floor cell is farther than the agent radius from obstacles "
                         "(check the up axis: up_axis='auto', 'y' or 'z')")
    islands, _ = ndimage.label(nav, structure=np.ones((3, 3), bool))
    return NavGrid(spec, nav, np.where(nav | ~np.isnan(floor), floor, np.nan).astype(np.float32),
                   islands.astype(np.int32), agent)
