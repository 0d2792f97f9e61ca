"""Procedural Gibson-like apartment floor plans (pure 2D, numpy only): the data model and the room/wall/door plan.

A plan is made of axis-aligned rooms from recursive splitting of a rectangular footprint (sometimes with a
corridor strip, sometimes L-shaped), walls on every room edge and doorways on a random spanning tree of adjacent
rooms plus a few extra doors (loops). `procgen` furnishes it and meshes it. Every draw comes from
`np.random.SeedSequence([family_code, seed, index, size_mm, stream, ...])`, so a plan is fully determined by its
`SceneParams`; rejected plans are resampled with the attempt number as a further seed word.
World frame is habitat's: metres, Y up, the floor at y=0 spans X and Z.

Styles (`SceneParams.style`, `&style=` in ids) are generator families that differ in what a depth camera sees:
  apartment  the default (every id without &style= is this, bit for bit): 2-8 rooms of ~14 m², 2.4-3.0 m ceilings,
             a corridor in 40 % of plans, L-shaped footprints in 30 %, 0.8-1.2 m doors, few loops
  loft       open plan: 2-3 large spaces, most inner walls removed (the spaces merge into L- and U-shaped,
             non-rectangular rooms), 3.2-4.2 m ceilings, wide 1.4-2.4 m openings, sparse and round furniture, columns
  warren     many doors: up to 12 small rooms of ~8 m², 2.2-2.5 m ceilings, corridors in 90 % of plans, narrow
             0.75-0.9 m doors, many loops, dense box furniture (shelves, wardrobes)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nav_common.errors import SceneError
from nav_common.sim.grid import GridSpec

FAMILIES = {"train": 1, "val": 2, "room": 3}
SNAP = 0.05           # plan coordinates are multiples of 5 cm
MIN_SIDE = 2.0        # smallest room side (m)
DOOR_MARGIN = 0.35    # door opening to the ends of its shared wall (m)
DOOR_CLEAR = 0.6      # furniture-free depth in front of each side of a door (m)
AREA_RANGE = (30.0, 150.0)  # free floor area (m^2) at size 1, scaled by size^2
BASEBOARD = 0.1       # height of the skirting band on walls (m), used by the mesher
ROOM_DOOR = 0.8       # doorway width in the inner walls of family "room" (m)

@dataclass(frozen=True)
class Style:
    """The plan knobs of one generator family; `apartment`'s values are the original constants, drawn in the
    original order, so its scenes are unchanged."""
    m2_per_room: float = 14.0
    max_rooms: int = 8
    corridor_p: float = 0.4
    lshape_p: float = 0.3
    ceiling: tuple[float, float] = (2.4, 3.0)
    loop_p: float = 0.2
    door: tuple[float, float] = (0.8, 1.2)
    open_p: float = 0.0  # share of the doors whose whole wall is removed (open plan: merged, non-rectangular rooms)
    clutter: float = 1.0  # furniture probability factor
    extra: tuple[tuple[str, float], ...] = ()  # furniture kinds added to every room's program (kind, probability)
    min_side: float = MIN_SIDE  # smallest room side (m)


STYLES = {"apartment": Style(),
          "loft": Style(m2_per_room=45.0, max_rooms=3, corridor_p=0.0, lshape_p=0.6, ceiling=(3.2, 4.2), loop_p=0.6,
                        door=(1.4, 2.4), open_p=0.75, clutter=0.5,
                        extra=(("column", 0.5), ("round_table", 0.5), ("plant", 0.6))),
          "warren": Style(m2_per_room=8.0, max_rooms=12, corridor_p=0.9, lshape_p=0.5, ceiling=(2.2, 2.5), loop_p=0.6,
                          door=(0.75, 0.9), clutter=1.6, min_side=1.5, extra=(("shelf", 0.6), ("wardrobe", 0.4)))}
from nav_common.sim.settings import STYLE_CODES  # noqa: E402  (the family names, for --help without numpy)

assert set(STYLE_CODES) == set(STYLES), "a new family needs a code in nav_common.sim.settings.STYLE_CODES"

_KIND_CYCLE = ["bedroom", "kitchen", "bedroom", "office", "dining", "bathroom", "bedroom", "office"]


@dataclass(frozen=True)
class SceneParams:
    """What determines a procedural scene. `width`/`depth`/`height`/`walls` are used by family "room" only."""
    family: str = "train"
    seed: int = 0
    index: int = 0
    size: float = 1.0
    clutter: float = 1.0
    width: float = 4.0
    depth: float = 4.0
    height: float = 2.5
    walls: int = 0  # room: inner walls cutting the width into equal parts, one doorway each
    style: str = "apartment"  # train/val: the generator family (STYLES)

    def validate(self) -> "SceneParams":
        if self.family not in FAMILIES:
            raise SceneError(f"unknown scene family {self.family!r}: expected one of {', '.join(FAMILIES)}")
        if self.style not in STYLES or (self.family == "room" and self.style != "apartment"):
            raise SceneError(f"unknown scene style {self.style!r}: expected one of {', '.join(STYLES)} "
                             "(train and val scenes only)")
        if int(self.index) != self.index or self.index < 0 or int(self.seed) != self.seed or self.seed < 0:
            raise SceneError(f"scene index and seed must be non-negative integers, got index={self.index!r} "
                             f"seed={self.seed!r}")
        if not (0.25 <= self.size <= 4.0) or not (0.0 <= self.clutter <= 5.0):
            raise SceneError(f"scene size must be in [0.25, 4] and clutter in [0, 5], got size={self.size!r} "
                             f"clutter={self.clutter!r}")
        if self.family == "room" and not (1.0 <= self.width <= 50 and 1.0 <= self.depth <= 50
                                          and 2.0 <= self.height <= 5.0):
            raise SceneError(f"open room needs w, d in [1, 50] m and h in [2, 5] m, got w={self.width!r} "
                             f"d={self.depth!r} h={self.height!r}")
        if self.family == "room" and not (int(self.walls) == self.walls and 0 <= self.walls <= 10
                                          and (self.walls == 0 or (self.width / (self.walls + 1) >= 1.0
                                                                   and self.depth >= ROOM_DOOR + 2 * DOOR_MARGIN))):
            raise SceneError(f"room walls must be an integer in [0, 10] leaving parts >= 1 m wide and d >= "
                             f"{ROOM_DOOR + 2 * DOOR_MARGIN:g} m for the doorway, got wall={self.walls!r} "
                             f"w={self.width!r} d={self.depth!r}")
        return self

    def seed_words(self, stream: int, *extra: int) -> list[int]:
        """SeedSequence entropy for one random stream of this scene (0 plan, 1 furniture, 2 colours)."""
        words = [FAMILIES[self.family], int(self.seed), int(self.index), round(self.size * 1000)]
        if self.family == "room":
            words += [round(self.width * 1000), round(self.depth * 1000), round(self.height * 1000)]
            words += [int(self.walls)] if self.walls else []  # wall-less rooms keep their pre-`walls` seeds
        if self.style != "apartment":  # apartments keep their pre-`style` seeds
            words += [100 + STYLE_CODES[self.style]]
        return words + [stream, *map(int, extra)]


@dataclass(frozen=True)
class Room:
    x0: float
    z0: float
    x1: float
    z1: float
    kind: str

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.z1 - self.z0)

    @property
    def center(self) -> tuple[float, float]:
        return (0.5 * (self.x0 + self.x1), 0.5 * (self.z0 + self.z1))

    def contains(self, x, z, margin: float = 0.0):
        return ((x >= self.x0 + margin) & (x <= self.x1 - margin) & (z >= self.z0 + margin)
                & (z <= self.z1 - margin))


@dataclass(frozen=True)
class Wall:
    """An axis-aligned wall box: footprint [x0, x1] x [z0, z1], vertical extent [y0, y1] (y0 > 0: a lintel)."""
    x0: float
    z0: float
    x1: float
    z1: float
    y0: float
    y1: float


@dataclass(frozen=True)
class Door:
    """A doorway centred at (x, z) in a wall running along `axis` ("x" or "z"), joining rooms a and b."""
    x: float
    z: float
    axis: str
    width: float
    height: float
    rooms: tuple[int, int]

    def clear_zone(self, thickness: float, depth: float = DOOR_CLEAR) -> tuple[float, float, float, float]:
        """Footprint (x0, z0, x1, z1) kept free of furniture on both sides of the opening."""
        a, n = 0.5 * self.width + 0.1, 0.5 * thickness + depth
        return ((self.x - a, self.z - n, self.x + a, self.z + n) if self.axis == "x"
                else (self.x - n, self.z - a, self.x + n, self.z + a))


@dataclass(frozen=True)
class Furniture:
    """A box (footprint [x0, x1] x [z0, z1]) or an upright cylinder inscribed in it, from y=0 to `height`."""
    kind: str
    shape: str
    x0: float
    z0: float
    x1: float
    z1: float
    height: float

    @property
    def center(self) -> tuple[float, float]:
        return (0.5 * (self.x0 + self.x1), 0.5 * (self.z0 + self.z1))

    @property
    def radius(self) -> float:
        return 0.5 * (self.x1 - self.x0)

    @property
    def area(self) -> float:
        w, d = self.x1 - self.x0, self.z1 - self.z0
        return np.pi * 0.25 * w * w if self.shape == "cylinder" else w * d


@dataclass
class Layout:
    params: SceneParams
    rooms: list[Room]
    walls: list[Wall]
    doors: list[Door]
    furniture: list[Furniture]
    ceiling_height: float
    wall_thickness: float
    corridor: bool = False

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, zmin, xmax, zmax) of everything, walls included."""
        b = np.array([[w.x0, w.z0, w.x1, w.z1] for w in self.walls] + [[r.x0, r.z0, r.x1, r.z1] for r in self.rooms])
        return (float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()), float(b[:, 3].max()))

    def room_at(self, x: float, z: float) -> int:
        """Index of the room containing (x, z), or -1."""
        for i, r in enumerate(self.rooms):
            if r.contains(x, z):
                return i
        return -1

    def free_mask(self, cell: float = 0.05, clearance: float = 0.0) -> tuple[GridSpec, np.ndarray]:
        """Raster of floor inside rooms not covered by floor-standing walls or furniture, obstacles grown by
        `clearance` (square growth for boxes: conservative). Lintels above doors do not block."""
        grid = GridSpec.covering(*self.bounds(), cell, pad=1)
        inside = raster_rects(grid, [(r.x0, r.z0, r.x1, r.z1) for r in self.rooms], 0.0)
        walls = [(w.x0, w.z0, w.x1, w.z1) for w in self.walls if w.y0 <= 0.0]
        blocked = raster_rects(grid, walls, clearance) | raster_furniture(grid, self.furniture, clearance)
        return grid, inside & ~blocked

    def free_area_estimate(self, cell: float = 0.05) -> float:
        """Floor area (m^2) inside rooms not covered by walls or furniture, from a `cell`-sized raster."""
        return float(self.free_mask(cell)[1].sum() * cell * cell)


def _snap(v: float) -> float:
    return round(v / SNAP) * SNAP


def _cell_range(lo: float, hi: float, origin: float, cell: float, n: int) -> slice:
    """Cells whose centres lie in [lo, hi]."""
    a = int(np.ceil((lo - origin) / cell - 0.5 - 1e-9))
    b = int(np.floor((hi - origin) / cell - 0.5 + 1e-9)) + 1
    return slice(max(a, 0), max(min(b, n), 0))


def raster_rects(grid: GridSpec, rects, grow: float) -> np.ndarray:
    """Cells whose centres lie in any (x0, z0, x1, z1) rect grown by `grow`."""
    mask = np.zeros(grid.shape, dtype=bool)
    for x0, z0, x1, z1 in rects:
        mask[_cell_range(z0 - grow, z1 + grow, grid.z0, grid.cell, grid.shape[0]),
             _cell_range(x0 - grow, x1 + grow, grid.x0, grid.cell, grid.shape[1])] = True
    return mask


def raster_furniture(grid: GridSpec, items, grow: float) -> np.ndarray:
    """Cells covered by furniture footprints (boxes, discs) grown by `grow`."""
    mask = raster_rects(grid, [(f.x0, f.z0, f.x1, f.z1) for f in items if f.shape == "box"], grow)
    for f in items:
        if f.shape != "cylinder":
            continue
        (cx, cz), r = f.center, f.radius + grow
        si = _cell_range(cz - r, cz + r, grid.z0, grid.cell, grid.shape[0])
        sj = _cell_range(cx - r, cx + r, grid.x0, grid.cell, grid.shape[1])
        zs = grid.z0 + (np.arange(si.start, si.stop) + 0.5) * grid.cell
        xs = grid.x0 + (np.arange(sj.start, sj.stop) + 0.5) * grid.cell
        mask[si, sj] |= (zs[:, None] - cz) ** 2 + (xs[None, :] - cx) ** 2 <= r * r
    return mask


def flood_fill(free: np.ndarray, seed: tuple[int, int]) -> np.ndarray:
    """4-connected component of `free` containing `seed` (numpy only, by repeated dilation)."""
    reach = np.zeros_like(free)
    reach[seed] = free[seed]
    count = int(reach.sum())
    while True:
        g = reach.copy()
        g[1:] |= reach[:-1]
        g[:-1] |= reach[1:]
        g[:, 1:] |= reach[:, :-1]
        g[:, :-1] |= reach[:, 1:]
        g &= free
        n = int(g.sum())
        if n == count:
            return g
        reach, count = g, n


# ---------------------------------------------------------------- plan: rooms, walls, doors

def _split(rng, rect, axis, side=MIN_SIDE):
    x0, z0, x1, z1 = rect
    a, b = (x0, x1) if axis == 0 else (z0, z1)
    lo, hi = max(a + side, a + 0.35 * (b - a)), min(b - side, a + 0.65 * (b - a))
    if hi < lo:
        return None
    c = min(max(_snap(rng.uniform(lo, hi)), a + side), b - side)
    return [(x0, z0, c, z1), (c, z0, x1, z1)] if axis == 0 else [(x0, z0, x1, c), (x0, c, x1, z1)]


def _subdivide(rng, rects, n, axis=None, side=MIN_SIDE):
    """Split the largest splittable rectangle (along its longer side, sometimes the other) until n rects."""
    rects = list(rects)
    while len(rects) < n:
        for i in sorted(range(len(rects)), key=lambda k: -(rects[k][2] - rects[k][0]) * (rects[k][3] - rects[k][1])):
            r = rects[i]
            axes = [0, 1] if r[2] - r[0] >= r[3] - r[1] else [1, 0]
            if rng.random() < 0.2:
                axes.reverse()
            parts = next((p for p in (_split(rng, r, ax, side) for ax in ([axis] if axis is not None else axes)) if p), None)
            if parts:
                rects[i:i + 1] = parts
                break
        else:
            break
    return rects


def _adjacency(rects):
    """Shared edges: (i, j, wall axis, line coordinate, interval start, interval end)."""
    out, eps = [], 1e-6
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            a, b = rects[i], rects[j]
            for ax, (lo, hi), (alo, ahi, blo, bhi) in (("z", (0, 2), (1, 3, 1, 3)), ("x", (1, 3), (0, 2, 0, 2))):
                for c in (a[hi] if abs(a[hi] - b[lo]) < eps else None, a[lo] if abs(a[lo] - b[hi]) < eps else None):
                    if c is None:
                        continue
                    s, e = max(a[alo], b[blo]), min(a[ahi], b[bhi])
                    if e - s > eps:
                        out.append((i, j, ax, c, s, e))
    return out


def _exterior(rects, adj):
    """Room edge pieces not shared with another room: (axis, line, start, end)."""
    out = []
    for i, (x0, z0, x1, z1) in enumerate(rects):
        for ax, c, s, e in (("x", z0, x0, x1), ("x", z1, x0, x1), ("z", x0, z0, z1), ("z", x1, z0, z1)):
            cuts = sorted((a[4], a[5]) for a in adj if i in a[:2] and a[2] == ax and abs(a[3] - c) < 1e-6)
            for cs, ce in cuts + [(e, e)]:
                if cs - s > 1e-6:
                    out.append((ax, c, s, cs))
                s = max(s, ce)
    return out


def _wall_boxes(ax, c, s, e, t, height, door=None):
    """Wall boxes for one wall line, split around an optional door (with a lintel above it)."""
    h = 0.5 * t
    spans = [(s - h, e + h, 0.0, height)]
    if door is not None:
        mid = door.x if ax == "x" else door.z
        d0, d1 = mid - 0.5 * door.width, mid + 0.5 * door.width
        spans = [(s - h, d0, 0.0, height), (d1, e + h, 0.0, height), (d0, d1, door.height, height)]
    return [Wall(a, c - h, b, c + h, y0, y1) if ax == "x" else Wall(c - h, a, c + h, b, y0, y1)
            for a, b, y0, y1 in spans]


def _rooms_rects(rng, size, style: Style):
    """Room rectangles for one plan attempt; returns (rects, index of the corridor or -1)."""
    gross = float(np.exp(rng.uniform(np.log(40.0), np.log(165.0)))) * size * size
    aspect = rng.uniform(1.0, 1.8)
    W = max(_snap(np.sqrt(gross * aspect)), 2 * SNAP)
    D = max(_snap(gross / W), 2 * SNAP)
    n = int(np.clip(round(gross / style.m2_per_room + rng.uniform(-1.0, 1.0)), 2, style.max_rooms))
    corridor = -1
    if n >= 4 and D >= 2 * MIN_SIDE + 2.2 and rng.random() < style.corridor_p:
        cw = _snap(rng.uniform(1.1, 1.6))
        rects, x1 = [], W
        if rng.random() < 0.5 and W >= 2 * MIN_SIDE + 4.0:
            x1 = W - _snap(rng.uniform(MIN_SIDE + 0.5, max(MIN_SIDE + 0.5, min(4.5, W / 3))))
            rects.append((x1, 0.0, W, D))
        zc = _snap(rng.uniform(MIN_SIDE + 0.3, D - MIN_SIDE - 0.3 - cw))
        corridor = len(rects)
        rects.append((0.0, zc, x1, zc + cw))
        k = n - len(rects)
        ks = max(1, k // 2 + int(k % 2 and rng.random() < 0.5))
        rects += _subdivide(rng, [(0.0, 0.0, x1, zc)], ks, axis=0, side=style.min_side)
        rects += _subdivide(rng, [(0.0, zc + cw, x1, D)], max(1, k - ks), axis=0, side=style.min_side)
    else:
        rects = _subdivide(rng, [(0.0, 0.0, W, D)], n, side=style.min_side)
        if len(rects) >= 4 and rng.random() < style.lshape_p:  # L-shaped footprint: drop a corner room
            corners = [i for i, r in enumerate(rects) if (r[0] == 0 or r[2] == W) and (r[1] == 0 or r[3] == D)]
            rects.pop(corners[int(rng.integers(len(corners)))])
    if rng.random() < 0.5:  # orientation
        rects = [(r[1], r[0], r[3], r[2]) for r in rects]
    xs, zs = [r[0] for r in rects] + [r[2] for r in rects], [r[1] for r in rects] + [r[3] for r in rects]
    cx, cz = _snap(0.5 * (min(xs) + max(xs))), _snap(0.5 * (min(zs) + max(zs)))
    return [tuple(round(v, 6) for v in (r[0] - cx, r[1] - cz, r[2] - cx, r[3] - cz)) for r in rects], corridor


def _room_kinds(rng, rects, corridor):
    kinds = [""] * len(rects)
    order = sorted((i for i in range(len(rects)) if i != corridor),
                   key=lambda i: -(rects[i][2] - rects[i][0]) * (rects[i][3] - rects[i][1]))
    tail = list(_KIND_CYCLE[2:])
    rng.shuffle(tail)
    cycle = _KIND_CYCLE[:2] + tail
    for rank, i in enumerate(order):
        kinds[i] = "living" if rank == 0 else cycle[(rank - 1) % len(cycle)]
    small = order[-1]
    if len(order) >= 3 and (rects[small][2] - rects[small][0]) * (rects[small][3] - rects[small][1]) < 8.0:
        kinds[small] = "bathroom"
    if corridor >= 0:
        kinds[corridor] = "corridor"
    return kinds


def _plan(params: SceneParams, attempt: int) -> Layout | None:
    rng = np.random.default_rng(np.random.SeedSequence(params.seed_words(0, attempt)))
    k = STYLES[params.style]
    rects, corridor = _rooms_rects(rng, params.size, k)
    t = float(np.round(rng.uniform(0.10, 0.15), 3))
    H = float(np.round(rng.uniform(*k.ceiling), 3))
    adj = _adjacency(rects)
    eligible = [a for a in adj if a[5] - a[4] >= k.door[0] + 2 * DOOR_MARGIN]
    weights = [rng.random() - (1.0 if corridor in a[:2] else 0.0) for a in eligible]
    parent = list(range(len(rects)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen, style = [], k
    for k in np.argsort(weights, kind="stable"):
        i, j = find(eligible[k][0]), find(eligible[k][1])
        if i != j:
            parent[i] = j
            chosen.append(int(k))
        elif rng.random() < style.loop_p:  # an extra door closes a loop
            chosen.append(int(k))
    if len({find(i) for i in range(len(rects))}) > 1:
        return None
    doors, door_of = [], {}
    for k in sorted(chosen):
        i, j, ax, c, s, e = eligible[k]
        w = float(np.floor(min(rng.uniform(*style.door), e - s - 2 * DOOR_MARGIN) * 1000) / 1000)
        lo_, hi_ = s + DOOR_MARGIN + w / 2, e - DOOR_MARGIN - w / 2
        pos = float(np.round(rng.uniform(lo_, max(lo_, hi_)), 3))
        dh = float(np.round(rng.uniform(2.0, 2.2), 3))
        door = Door(pos, c, ax, w, dh, (i, j)) if ax == "x" else Door(c, pos, ax, w, dh, (i, j))
        doors.append(door)
        door_of[(i, j, ax, c)] = door
    opened = set()
    if style.open_p > 0:  # open plan: the whole wall of some doors goes (a separate stream: doors stay as drawn)
        orng = np.random.default_rng(np.random.SeedSequence(params.seed_words(3, attempt)))
        opened = {key for key in sorted(door_of) if orng.random() < style.open_p}
    walls = []
    for i, j, ax, c, s, e in adj:
        if (i, j, ax, c) in opened:
            continue
        walls += _wall_boxes(ax, c, s, e, t, H, door_of.get((i, j, ax, c)))
    for ax, c, s, e in _exterior(rects, adj):
        walls += _wall_boxes(ax, c, s, e, t, H)
    kinds = _room_kinds(rng, rects, corridor)
    rooms = [Room(*map(float, r), kind=k) for r, k in zip(rects, kinds)]
    return Layout(params, rooms, walls, doors, [], H, t, corridor >= 0)


def open_room_layout(width: float = 4.0, depth: float = 4.0, height: float = 2.5, index: int = 0,
                     walls: int = 0) -> Layout:
    """One empty rectangular room centred on the origin, walls all round, no furniture. With `walls` > 0, inner
    walls along Z cut the width into equal parts, each with one doorway at a position drawn from the params."""
    params = SceneParams("room", 0, index, width=float(width), depth=float(depth), height=float(height),
                         walls=int(walls)).validate()
    t, w, d, H = 0.1, float(width), float(depth), float(height)
    xs = [-w / 2] + [round(-w / 2 + k * w / (walls + 1), 6) for k in range(1, walls + 1)] + [w / 2]
    rects = [(xs[k], -d / 2, xs[k + 1], d / 2) for k in range(walls + 1)]
    adj = _adjacency(rects)
    rng = np.random.default_rng(np.random.SeedSequence(params.seed_words(0)))
    doors = []
    for i, j, ax, c, s, e in adj:  # axis "z" walls at x = c spanning [s, e]
        lo, hi = s + DOOR_MARGIN + ROOM_DOOR / 2, e - DOOR_MARGIN - ROOM_DOOR / 2
        doors.append(Door(c, round(float(np.clip(_snap(rng.uniform(lo, hi)), lo, hi)), 6), ax, ROOM_DOOR, 2.1, (i, j)))
    boxes = [b for (i, j, ax, c, s, e), door in zip(adj, doors) for b in _wall_boxes(ax, c, s, e, t, H, door)]
    boxes += [b for seg in _exterior(rects, adj) for b in _wall_boxes(*seg, t, H)]
    return Layout(params, [Room(*r, kind="living") for r in rects], boxes, doors, [], H, t, False)


def generate_plan(params: SceneParams) -> Layout:
    """Rooms, walls and doors of a scene (no furniture yet); deterministic in `params`. Plans that are not
    connected or whose free area is out of range are resampled with the attempt number as a seed word."""
    p = params.validate()
    if p.family == "room":
        return open_room_layout(p.width, p.depth, p.height, p.index, p.walls)
    lo, hi = AREA_RANGE[0] * p.size ** 2, AREA_RANGE[1] * p.size ** 2
    best, best_err = None, np.inf
    for attempt in range(64):
        plan = _plan(p, attempt)
        if plan is None:
            continue
        area = plan.free_area_estimate()
        err = max(lo * 1.1 - area, area - hi, 0.0)
        if err == 0.0:
            return plan
        if err < best_err:
            best, best_err = plan, err
    if best is None:
        raise SceneError(f"could not build a connected plan for {p}; try another index or size")
    return best
