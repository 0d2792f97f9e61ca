"""Reader for habitat-sim ``.navmesh`` files (a NavMeshSet of Recast/Detour tiles).

Layout (little-endian, as written by habitat-sim's ``PathFinder::saveNavMesh``):
  NavMeshSetHeader {int magic 'MSET', int version 1, int numTiles, dtNavMeshParams (5 f32, 2 i32)}
  per tile: NavMeshTileHeader {dtTileRef tileRef (u32, u64 with DT_POLYREF64), int dataSize}, then
  the Detour tile: dtMeshHeader (100 B, magic 'DNAV', version 7), verts, dtPoly (32 B), dtLink,
  dtPolyDetail (12 B), detail verts, detail tris (4 B), dtBVNode (16 B), dtOffMeshConnection (36 B),
  each section padded to 4 bytes. Vertices are world coordinates, Y up.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from nav_common.errors import SceneError
from nav_common.sim.grid import GridSpec

_SET_MAGIC = ord("M") << 24 | ord("S") << 16 | ord("E") << 8 | ord("T")
_SET_VERSION = 1
_TILE_MAGIC = ord("D") << 24 | ord("N") << 16 | ord("A") << 8 | ord("V")
_TILE_VERSION = 7
_TILE_MAGIC_BYTES = struct.pack("<i", _TILE_MAGIC)  # b"VAND" on disk
_SET_HEADER = struct.Struct("<3i3f2f2i")  # magic, version, numTiles, orig[3], tileW, tileH, maxTiles, maxPolys
_MESH_HEADER = struct.Struct("<5iI9i3f3f3f1f")  # dtMeshHeader, 100 bytes
_MESH_FIELDS = ("magic version x y layer userId polyCount vertCount maxLinkCount detailMeshCount "
                "detailVertCount detailTriCount bvNodeCount offMeshConCount offMeshBase").split()
_POLY = np.dtype([("firstLink", "<u4"), ("verts", "<u2", 6), ("neis", "<u2", 6),
                  ("flags", "<u2"), ("vertCount", "u1"), ("areaAndtype", "u1")])
_DETAIL = np.dtype([("vertBase", "<u4"), ("triBase", "<u4"), ("vertCount", "u1"), ("triCount", "u1"),
                    ("pad", "V2")])
_POLYTYPE_GROUND = 0

FLOOR_RGBA = (150, 140, 125, 255)
WALL_RGBA = (205, 200, 190, 255)
CEILING_RGBA = (235, 235, 235, 255)


def _align4(n: int) -> int:
    return (n + 3) & ~3


@dataclass
class NavMesh:
    """Ground polygons and detail triangles of a navmesh, world frame (metres, Y up)."""

    polygons: list[np.ndarray]          # each (k, 3) float32
    detail_triangles: np.ndarray        # (T, 3, 3) float32
    detail_poly: np.ndarray             # (T,) index into polygons of each detail triangle
    poly_flags: np.ndarray              # (P,) uint16 user flags (habitat: 1 = walkable)
    poly_areas: np.ndarray              # (P,) uint8 area ids
    boundary_edges: np.ndarray          # (E, 2, 3) polygon edges with no neighbour (neis == 0)
    agent: dict = field(default_factory=dict)  # walkable height / radius / climb from the tile header
    source: str = ""

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min xyz, max xyz) of the navigable surface (not the tile AABB, which is padded)."""
        pts = self.detail_triangles.reshape(-1, 3)
        return pts.min(axis=0), pts.max(axis=0)

    def area(self) -> float:
        """Walkable area in m², projected on the XZ floor plane."""
        return float(np.abs(_xz_cross(self.detail_triangles.astype(np.float64))).sum() / 2.0)

    def rasterize(self, spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
        """Cells whose centre lies in a detail triangle (XZ) and the surface height there (NaN outside).

        Where floors overlap on XZ (stacked storeys) the triangle listed last sets the height.
        """
        rows, cols = spec.shape
        mask = np.zeros((rows, cols), bool)
        height = np.full((rows, cols), np.nan, np.float32)
        tri = self.detail_triangles.astype(np.float64)
        tri = tri[np.abs(_xz_cross(tri)) > 1e-12]  # degenerate on XZ: covers no cell centre
        if len(tri) == 0:
            return mask, height
        # Per-triangle candidate cell boxes in index space (cell centres at x0 + (j + .5) * cell).
        fx = (tri[..., 0] - spec.x0) / spec.cell - 0.5
        fz = (tri[..., 2] - spec.z0) / spec.cell - 0.5
        j0 = np.clip(np.ceil(fx.min(1) - 1e-6), 0, cols).astype(np.int64)
        j1 = np.clip(np.floor(fx.max(1) + 1e-6) + 1, 0, cols).astype(np.int64)
        i0 = np.clip(np.ceil(fz.min(1) - 1e-6), 0, rows).astype(np.int64)
        i1 = np.clip(np.floor(fz.max(1) + 1e-6) + 1, 0, rows).astype(np.int64)
        nj, ni = np.maximum(j1 - j0, 0), np.maximum(i1 - i0, 0)
        counts = nj * ni
        # Chunk so the candidate arrays stay bounded even for huge grids.
        start, budget = 0, 2_000_000
        csum = np.cumsum(counts)
        while start < len(tri):
            base = csum[start - 1] if start else 0
            stop = max(int(np.searchsorted(csum, base + budget, side="right")), start + 1)
            self._raster_chunk(tri[start:stop], counts[start:stop], i0[start:stop], j0[start:stop],
                               nj[start:stop], spec, mask, height)
            start = stop
        return mask, height

    @staticmethod
    def _raster_chunk(tri, counts, i0, j0, nj, spec, mask, height) -> None:
        total = int(counts.sum())
        if total == 0:
            return
        t = np.repeat(np.arange(len(tri)), counts)
        k = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)  # index inside each box
        nj_t = np.maximum(nj[t], 1)
        i = i0[t] + k // nj_t
        j = j0[t] + k % nj_t
        px = spec.x0 + (j + 0.5) * spec.cell
        pz = spec.z0 + (i + 0.5) * spec.cell
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        # Barycentric coordinates on XZ; a small tolerance lets centres on shared edges count.
        d = (b[:, 2] - c[:, 2]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 2] - c[:, 2])
        w0 = ((b[:, 2] - c[:, 2]) * (px - c[:, 0]) + (c[:, 0] - b[:, 0]) * (pz - c[:, 2])) / d
        w1 = ((c[:, 2] - a[:, 2]) * (px - c[:, 0]) + (a[:, 0] - c[:, 0]) * (pz - c[:, 2])) / d
        w2 = 1.0 - w0 - w1
        eps = -1e-7
        inside = (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
        y = w0 * a[:, 1] + w1 * b[:, 1] + w2 * c[:, 1]
        ii, jj = i[inside], j[inside]
        mask[ii, jj] = True
        height[ii, jj] = y[inside]

    def extrude_walls(self, wall_height: float = 2.5, cell: float = 0.05) -> trimesh.Trimesh:
        """Closed, renderable room shell: floor (detail triangles), walls along the navigable
        boundary and a ceiling ``wall_height`` above the floor; normals face into the room.

        Vertices closer than ``cell / 10`` are welded first so that edges shared by neighbouring
        polygons cancel and only the outline of the navigable area gets a wall.
        """
        if wall_height <= 0 or cell <= 0:
            raise SceneError(f"extrude_walls needs wall_height > 0 and cell > 0 (got {wall_height}, {cell})")
        tri = self.detail_triangles.astype(np.float64)
        tri = tri[np.abs(_xz_cross(tri)) > 1e-12]
        # Orient every floor triangle to face up (+Y) so the walls' winding is consistent.
        flip = _xz_cross(tri) > 0  # XZ cross > 0 means the 3D normal points down (-Y)
        tri[flip] = tri[flip][:, ::-1]
        verts, faces = _weld(tri.reshape(-1, 3), cell / 10.0)
        faces = faces.reshape(-1, 3)
        keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
        faces = faces[keep]  # triangles collapsed by welding
        edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        key = np.sort(edges, axis=1)
        _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        boundary = edges[cnt[inv.ravel()] == 1]  # directed as in its (upward) floor triangle
        n = len(verts)
        top = verts + np.array([0.0, wall_height, 0.0])
        a, b = boundary[:, 0], boundary[:, 1]
        # Quad (a, b, b', a'): triangles use b->a and a'->b' so each shared edge runs both ways.
        walls = np.concatenate([np.stack([b, a, a + n], 1), np.stack([b, a + n, b + n], 1)])
        ceiling = faces[:, ::-1] + n
        all_faces = np.concatenate([faces, walls, ceiling])
        colors = np.concatenate([np.tile(FLOOR_RGBA, (len(faces), 1)), np.tile(WALL_RGBA, (len(walls), 1)),
                                 np.tile(CEILING_RGBA, (len(ceiling), 1))]).astype(np.uint8)
        return trimesh.Trimesh(np.concatenate([verts, top]), all_faces, face_colors=colors, process=False)


def _xz_cross(tri: np.ndarray) -> np.ndarray:
    """Per-triangle 2D cross (b - a) x (c - a) on the XZ plane; it is minus the 3D normal's Y."""
    ab, ac = tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :]
    return ab[..., 0] * ac[..., 2] - ab[..., 2] * ac[..., 0]


def _weld(points: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge points on a ``tol`` lattice; returns (unique points, index of each input point)."""
    q = np.round(points / tol).astype(np.int64)
    _, first, inv = np.unique(q, axis=0, return_index=True, return_inverse=True)
    return points[first], inv.ravel()


def _need(buf: bytes, off: int, size: int, name: str, what: str) -> None:
    if off < 0 or size < 0 or off + size > len(buf):
        raise SceneError(f"{name} is truncated: {what} needs {size} bytes at offset {off} but the file has "
                         f"{len(buf)} bytes; re-export the navmesh (habitat-sim PathFinder.save_nav_mesh)")


def read_navmesh(path: str | Path) -> NavMesh:
    """Parse a habitat-sim ``.navmesh``; raises SceneError on a missing, foreign or damaged file."""
    p = Path(path)
    name = p.name
    if not p.is_file():
        raise SceneError(f"navmesh {p} does not exist; check the path "
                         "(habitat keeps <scene>.navmesh next to the scene file)")
    buf = p.read_bytes()
    _need(buf, 0, _SET_HEADER.size, name, "the NavMeshSet header")
    magic, version, num_tiles = struct.unpack_from("<3i", buf, 0)
    if magic != _SET_MAGIC:
        if buf[:4] == b"MSET":
            raise SceneError(f"{name} is a big-endian navmesh; only little-endian files "
                             "(habitat-sim on x86/ARM) are supported")
        hint = ("it is a glTF scene, load it with nav_common.sim.mesh_io.load_mesh" if buf[:4] == b"glTF"
                else "pass a file saved by habitat-sim's PathFinder.save_nav_mesh")
        raise SceneError(f"{name} is not a habitat navmesh (magic {buf[:4][::-1]!r}, expected b'MSET', "
                         f"stored little-endian as b'TESM'); {hint}")
    if version != _SET_VERSION:
        raise SceneError(f"{name} has NavMeshSet version {version}, expected {_SET_VERSION}; "
                         "re-save it with habitat-sim")
    if num_tiles <= 0:
        raise SceneError(f"{name} has {num_tiles} tiles: the navmesh is empty; rebuild it from the scene mesh")

    polygons: list[np.ndarray] = []
    details, owners, flags, areas, bedges = [], [], [], [], []
    agent: dict = {}
    off = _SET_HEADER.size
    for t in range(num_tiles):
        data, off = _read_tile_blob(buf, off, t, name)
        if data is None:
            break  # habitat's loader also stops at a null tile header
        h = _parse_tile(data, t, name, polygons, details, owners, flags, areas, bedges)
        agent = agent or h
    if not polygons:
        raise SceneError(f"{name} has no ground polygons; rebuild the navmesh (is the scene's floor walkable?)")
    return NavMesh(polygons=polygons,
                   detail_triangles=np.concatenate(details).astype(np.float32),
                   detail_poly=np.concatenate(owners).astype(np.int64),
                   poly_flags=np.concatenate(flags).astype(np.uint16),
                   poly_areas=np.concatenate(areas).astype(np.uint8),
                   boundary_edges=np.concatenate(bedges).astype(np.float32).reshape(-1, 2, 3),
                   agent=agent, source=str(p))


def _read_tile_blob(buf: bytes, off: int, t: int, name: str) -> tuple[bytes | None, int]:
    """One NavMeshTileHeader + tile data. dtTileRef is u32 (habitat's build) or u64 (DT_POLYREF64)."""
    _need(buf, off, 8, name, f"tile {t} header")
    fmt = "<Ii"  # the 16-byte u64 form is recognised by where the tile's 'DNAV' magic sits
    if buf[off + 8:off + 12] != _TILE_MAGIC_BYTES and buf[off + 16:off + 20] == _TILE_MAGIC_BYTES:
        fmt = "<Qi4x"
    hs = struct.calcsize(fmt)
    ref, size = struct.unpack_from(fmt, buf, off)
    if ref == 0 or size == 0:
        return None, off
    if size < 0:
        raise SceneError(f"{name}: tile {t} has dataSize {size}; the file is damaged, re-export it")
    _need(buf, off + hs, size, name, f"tile {t} data")
    return buf[off + hs:off + hs + size], off + hs + size


def _parse_tile(d: bytes, t: int, name: str, polygons, details, owners, flags, areas, bedges) -> dict:
    """Append one tile's ground polygons (and their detail triangles, flags, open edges) to the lists."""
    _need(d, 0, _MESH_HEADER.size, name, f"tile {t} dtMeshHeader")
    vals = _MESH_HEADER.unpack_from(d, 0)
    h = dict(zip(_MESH_FIELDS, vals[:15]))
    if h["magic"] != _TILE_MAGIC:
        raise SceneError(f"{name}: tile {t} is not Detour data (magic {d[:4][::-1]!r}, expected b'DNAV'); "
                         "the file is damaged, re-export it")
    if h["version"] != _TILE_VERSION:
        raise SceneError(f"{name}: tile {t} has Detour version {h['version']}, expected {_TILE_VERSION}; "
                         "re-save it with a current habitat-sim")
    counts = [h[k] for k in _MESH_FIELDS[6:14]]
    if min(counts) < 0:
        raise SceneError(f"{name}: tile {t} header has negative counts {counts}; the file is damaged")
    np_, nv, nl, ndm, ndv, ndt, nbv, noff = counts  # dtMeshHeader order: polyCount before vertCount
    rest = sum(_align4(s) for s in (_MESH_HEADER.size, 12 * nv, 32 * np_, 12 * ndm, 12 * ndv, 4 * ndt,
                                    16 * nbv, 36 * noff))
    # dtLink is 12 bytes with 32-bit refs, 16 with DT_POLYREF64: pick the one the dataSize implies.
    link_size = next((ls for ls in (12, 16) if rest + _align4(ls * nl) == len(d)), None)
    if link_size is None:
        raise SceneError(f"{name}: tile {t} dataSize {len(d)} does not match its header counts "
                         f"({rest + _align4(12 * nl)} bytes expected); the file is damaged, re-export it")
    off = _align4(_MESH_HEADER.size)
    verts = np.frombuffer(d, "<f4", 3 * nv, off).reshape(nv, 3)
    off += _align4(12 * nv)
    polys = np.frombuffer(d, _POLY, np_, off)
    off += _align4(32 * np_) + _align4(link_size * nl)
    dmeshes = np.frombuffer(d, _DETAIL, ndm, off)
    off += _align4(12 * ndm)
    dverts = np.frombuffer(d, "<f4", 3 * ndv, off).reshape(ndv, 3)
    off += _align4(12 * ndv)
    dtris = np.frombuffer(d, "u1", 4 * ndt, off).reshape(ndt, 4)

    for ip, poly in enumerate(polys):
        if poly["areaAndtype"] >> 6 != _POLYTYPE_GROUND:
            continue  # off-mesh connection: two endpoints, not floor
        k = int(poly["vertCount"])
        idx = poly["verts"][:k].astype(np.int64)
        if k < 3 or idx.max() >= nv:
            raise SceneError(f"{name}: tile {t} polygon {ip} has bad vertex indices; the file is damaged")
        pv = verts[idx]
        polygons.append(pv.copy())
        flags.append([poly["flags"]])
        areas.append([poly["areaAndtype"] & 0x3F])
        open_edges = np.nonzero(poly["neis"][:k] == 0)[0]
        bedges.append(np.stack([pv[open_edges], pv[(open_edges + 1) % k]], 1).reshape(-1, 6))
        tri = None
        if ip < ndm and dmeshes[ip]["triCount"] > 0:
            pd = dmeshes[ip]
            tb, tc = int(pd["triBase"]), int(pd["triCount"])
            if tb + tc > ndt:
                raise SceneError(f"{name}: tile {t} detail mesh {ip} points past the detail triangles; "
                                 "the file is damaged")
            ti = dtris[tb:tb + tc, :3].astype(np.int64)
            # Detail indices below the polygon's vertCount refer to polygon verts, the rest to detail verts.
            own = ti < k
            dv = int(pd["vertBase"]) + ti[~own] - k
            if dv.size and dv.max() >= ndv:
                raise SceneError(f"{name}: tile {t} detail mesh {ip} has bad vertex indices; damaged file")
            tri = np.empty(ti.shape + (3,), np.float32)
            tri[own] = pv[ti[own]]
            tri[~own] = dverts[dv]
        if tri is None:  # no detail mesh: fan-triangulate the convex polygon
            tri = np.stack([np.repeat(pv[:1], k - 2, 0), pv[1:-1], pv[2:]], 1)
        details.append(tri.reshape(-1, 3, 3))
        owners.append(np.full(len(details[-1]), len(polygons) - 1))
    return {"walkable_height": vals[15], "walkable_radius": vals[16], "walkable_climb": vals[17]}
