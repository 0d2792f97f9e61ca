"""Deterministic procedural Gibson-like indoor scenes as coloured trimesh meshes.

Scene ids: `proc://train/3?seed=0` (also `&size=..&clutter=..` when not 1), `proc://val/5?seed=0`, and the
open test room `proc://room/0?w=4&d=4` (`&h=..` when not 2.5; `&wall=1`: split by an inner wall with one
doorway, placed by the id). `generate_scene(params)` =
`build_mesh(generate_layout(params))` is fully determined by the params; train and val draw from disjoint
seed streams. Rooms, walls and doors come from `procgen_layout`; this module furnishes the plan (furniture
never blocks a doorway nor cuts a room in two), meshes it, and names scenes (ids, scene sets).
"""
from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import parse_qsl

import numpy as np
import trimesh

from nav_common.errors import SceneError
from nav_common.sim.grid import GridSpec
from nav_common.sim.procgen_layout import (AREA_RANGE, BASEBOARD, FAMILIES, STYLES, Door, Furniture, Layout, Room, SceneParams,
                                       Wall, flood_fill, generate_plan, open_room_layout, raster_furniture,
                                       raster_rects)

__all__ = ["SceneParams", "SceneError", "Layout", "Room", "Wall", "Door", "Furniture", "SceneSet", "scene_id",
           "parse_scene_id", "generate_layout", "build_mesh", "generate_scene", "open_room_scene",
           "open_room_layout", "default_scene_set"]

_EXAMPLE = "e.g. 'proc://train/3?seed=0' or 'proc://room/0?w=4&d=4'"
_KEYS = {"train": {"seed": "seed", "size": "size", "clutter": "clutter", "style": "style"},
         "val": {"seed": "seed", "size": "size", "clutter": "clutter", "style": "style"},
         "room": {"w": "width", "d": "depth", "h": "height", "wall": "walls"}}


def _num(x: float) -> str:
    return format(float(x), ".10g")


def scene_id(params: SceneParams) -> str:
    """Canonical id of a procedural scene, e.g. 'proc://train/3?seed=0&size=1.5'."""
    p = params.validate()
    if p.family == "room":
        s = f"proc://room/{p.index}?w={_num(p.width)}&d={_num(p.depth)}"
        s += f"&h={_num(p.height)}" if p.height != 2.5 else ""
        return s + (f"&wall={p.walls}" if p.walls else "")
    s = f"proc://{p.family}/{p.index}?seed={p.seed}"
    s += f"&size={_num(p.size)}" if p.size != 1.0 else ""
    s += f"&clutter={_num(p.clutter)}" if p.clutter != 1.0 else ""
    return s + (f"&style={p.style}" if p.style != "apartment" else "")


def parse_scene_id(s: str) -> SceneParams:
    """Inverse of `scene_id`; raises SceneError (one line) for a malformed id, unknown family or bad value."""
    if not isinstance(s, str) or not s.startswith("proc://"):
        raise SceneError(f"bad scene id {s!r}: a procedural scene id starts with 'proc://' ({_EXAMPLE})")
    path, _, query = s[len("proc://"):].partition("?")
    family, sep, index = path.partition("/")
    if family not in FAMILIES:
        raise SceneError(f"bad scene id {s!r}: unknown family {family!r}, expected one of "
                         f"{', '.join(FAMILIES)} ({_EXAMPLE})")
    try:
        idx = int(index)
    except ValueError:
        raise SceneError(f"bad scene id {s!r}: the part after '{family}/' must be an integer scene index "
                         f"({_EXAMPLE})") from None
    if idx < 0 or not sep or "/" in index:
        raise SceneError(f"bad scene id {s!r}: the scene index must be a non-negative integer ({_EXAMPLE})")
    fields: dict = {}
    for key, value in parse_qsl(query, keep_blank_values=True, strict_parsing=False) if query else []:
        if key not in _KEYS[family] or _KEYS[family][key] in fields:
            raise SceneError(f"bad scene id {s!r}: unknown or repeated parameter {key!r}; family {family!r} "
                             f"takes {', '.join(_KEYS[family])}")
        try:
            fields[_KEYS[family][key]] = (value if key == "style" else
                                          int(value) if key in ("seed", "wall") else float(value))
        except ValueError:
            raise SceneError(f"bad scene id {s!r}: parameter {key}={value!r} is not "
                             f"{'an integer' if key in ('seed', 'wall') else 'a number'}") from None
    if query and not fields:
        raise SceneError(f"bad scene id {s!r}: could not read the query {query!r} ({_EXAMPLE})")
    try:
        return SceneParams(family=family, index=idx, **fields).validate()
    except SceneError as e:
        raise SceneError(f"bad scene id {s!r}: {e}") from None


def _params(p) -> SceneParams:
    return parse_scene_id(p) if isinstance(p, str) else p


# kind: (shape, width range [along the wall], depth range, height range or None = ceiling, placement)
CATALOG = {
    "bed": ("box", (1.4, 1.9), (1.9, 2.1), (0.45, 0.6), "wall"),
    "wardrobe": ("box", (1.0, 2.0), (0.55, 0.65), (1.9, 2.2), "wall"),
    "nightstand": ("box", (0.4, 0.5), (0.4, 0.5), (0.5, 0.6), "wall"),
    "shelf": ("box", (0.8, 1.8), (0.3, 0.45), (1.4, 2.1), "wall"),
    "sofa": ("box", (1.6, 2.4), (0.8, 1.0), (0.75, 0.9), "wall"),
    "desk": ("box", (1.0, 1.6), (0.6, 0.8), (0.72, 0.76), "wall"),
    "counter": ("box", (1.5, 3.0), (0.6, 0.65), (0.88, 0.92), "wall"),
    "fridge": ("box", (0.6, 0.8), (0.6, 0.7), (1.7, 1.9), "wall"),
    "bathtub": ("box", (1.5, 1.7), (0.7, 0.8), (0.5, 0.6), "wall"),
    "sink": ("box", (0.5, 0.9), (0.45, 0.55), (0.8, 0.9), "wall"),
    "toilet": ("box", (0.4, 0.45), (0.6, 0.7), (0.4, 0.45), "wall"),
    "table": ("box", (1.0, 1.8), (0.7, 1.0), (0.72, 0.78), "free"),
    "coffee_table": ("box", (0.8, 1.2), (0.5, 0.7), (0.35, 0.5), "free"),
    "armchair": ("box", (0.7, 0.9), (0.7, 0.9), (0.8, 0.9), "free"),
    "round_table": ("cylinder", (0.8, 1.2), None, (0.72, 0.76), "free"),
    "plant": ("cylinder", (0.3, 0.6), None, (0.5, 1.4), "free"),
    "column": ("cylinder", (0.3, 0.5), None, None, "free"),
}
# room kind -> [(furniture kind, probability at clutter 1)]
PROGRAMS = {
    "living": [("sofa", 0.9), ("coffee_table", 0.7), ("shelf", 0.6), ("armchair", 0.5), ("plant", 0.6),
               ("round_table", 0.3), ("table", 0.3)],
    "bedroom": [("bed", 0.95), ("wardrobe", 0.7), ("nightstand", 0.6), ("desk", 0.3), ("plant", 0.2)],
    "kitchen": [("counter", 0.95), ("fridge", 0.7), ("table", 0.6), ("round_table", 0.3)],
    "bathroom": [("bathtub", 0.5), ("sink", 0.9), ("toilet", 0.8)],
    "office": [("desk", 0.9), ("shelf", 0.8), ("armchair", 0.3), ("plant", 0.4)],
    "dining": [("table", 0.9), ("shelf", 0.5), ("plant", 0.4), ("round_table", 0.3)],
    "corridor": [("plant", 0.3), ("shelf", 0.3)],
}
ITEM_GAP = 0.4  # furniture keeps this gap to other furniture; free-standing furniture also to walls (m)


# ---------------------------------------------------------------- furniture

def _overlap(a, b, gap=0.0) -> bool:
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap


def _place(rng, kind, room, t, H, items, zones):
    shape, wr, dr, hr, where = CATALOG[kind]
    ix0, iz0, ix1, iz1 = room.x0 + t / 2 + 0.01, room.z0 + t / 2 + 0.01, room.x1 - t / 2 - 0.01, room.z1 - t / 2 - 0.01
    for _ in range(24):
        a = rng.uniform(*wr)
        b = a if dr is None else rng.uniform(*dr)
        h = H if hr is None else rng.uniform(*hr)
        if where == "wall":
            side = int(rng.integers(4))
            if side >= 2:
                a, b = b, a  # along a z wall: width runs along z
            if ix1 - ix0 < a or iz1 - iz0 < b:
                continue
            x, z = rng.uniform(ix0, ix1 - a), rng.uniform(iz0, iz1 - b)
            x, z = {0: (x, iz0), 1: (x, iz1 - b), 2: (ix0, z), 3: (ix1 - a, z)}[side]
            # no slit narrower than ITEM_GAP between the item and any wall: push it into a corner or give up
            x = ix0 if x - ix0 < ITEM_GAP else ix1 - a if ix1 - x - a < ITEM_GAP else x
            z = iz0 if z - iz0 < ITEM_GAP else iz1 - b if iz1 - z - b < ITEM_GAP else z
            if any(1e-6 < gap < ITEM_GAP for gap in (x - ix0, ix1 - x - a, z - iz0, iz1 - z - b)):
                continue
        else:
            if rng.random() < 0.5:
                a, b = b, a
            g = ITEM_GAP
            if ix1 - ix0 - 2 * g < a or iz1 - iz0 - 2 * g < b:
                continue
            x, z = rng.uniform(ix0 + g, ix1 - g - a), rng.uniform(iz0 + g, iz1 - g - b)
        box = (round(x, 3), round(z, 3), round(x + a, 3), round(z + b, 3))
        if any(_overlap(box, zn) for zn in zones) or any(
                _overlap(box, (f.x0, f.z0, f.x1, f.z1), ITEM_GAP) for f in items):
            continue
        return Furniture(kind, shape, *box, height=round(float(h), 3))
    return None


def _room_ok(layout: Layout, ri: int, items) -> bool:
    """Furniture leaves the room's free floor in one piece that touches every door of the room."""
    room, t = layout.rooms[ri], layout.wall_thickness
    grid = GridSpec.covering(room.x0, room.z0, room.x1, room.z1, 0.1, pad=0)
    h = t / 2 + 0.01
    free = raster_rects(grid, [(room.x0 + h, room.z0 + h, room.x1 - h, room.z1 - h)], 0.0)
    free &= ~raster_furniture(grid, items, 0.12)
    seeds = []
    for d in layout.doors:
        if ri in d.rooms:
            cx, cz = room.center
            off = t / 2 + 0.2
            x, z = (d.x, d.z + np.sign(cz - d.z) * off) if d.axis == "x" else (d.x + np.sign(cx - d.x) * off, d.z)
            seeds.append(tuple(int(v) for v in grid.to_cell(x, z)))
    if not seeds:
        seeds = [tuple(int(v) for v in np.argwhere(free)[0])] if free.any() else []
    if not seeds or not all(grid.inside(*s) and free[s] for s in seeds):
        return False
    reach = flood_fill(free, seeds[0])
    return all(reach[s] for s in seeds) and reach.sum() >= 0.9 * free.sum()


def _furnish(layout: Layout, budget: float) -> list[Furniture]:
    p = layout.params
    rng = np.random.default_rng(np.random.SeedSequence(p.seed_words(1, round(p.clutter * 1000))))
    t, H = layout.wall_thickness, layout.ceiling_height
    style = STYLES[p.style]
    clutter = p.clutter * style.clutter  # apartment: 1.0, p.clutter as before
    zones = [d.clear_zone(t) for d in layout.doors]
    items, used = [], 0.0
    order = sorted(range(len(layout.rooms)), key=lambda i: -layout.rooms[i].area)
    for ri, room in enumerate(layout.rooms):
        program = PROGRAMS[room.kind] + list(style.extra)
        wanted = [k for k, prob in program if rng.random() < prob * clutter]
        extra = int(rng.poisson(max(0.0, clutter - 1.0) * room.area / 12.0))
        wanted += [program[int(i)][0] for i in rng.integers(len(program), size=extra)]
        if ri == order[0] and rng.random() < 0.3 * min(clutter, 1.0):
            wanted += ["column"] * int(rng.integers(1, 3))
        start = len(items)
        for kind in wanted:
            item = _place(rng, kind, room, t, H, items, zones)
            if item is not None and used + item.area <= budget:
                items.append(item)
                used += item.area
        while len(items) > start and not _room_ok(layout, ri, items[start:]):
            used -= items.pop().area
    return items


def generate_layout(params: SceneParams | str) -> Layout:
    """The 2D plan of a scene given by params or id: rooms, walls, doors, furniture (numpy only)."""
    layout = generate_plan(_params(params))
    if layout.params.family != "room":
        lo = AREA_RANGE[0] * layout.params.size ** 2
        layout.furniture = _furnish(layout, budget=max(0.0, layout.free_area_estimate() - lo - 1.0))
    return layout


# ---------------------------------------------------------------- meshing

# face: (normal axis, outward sign, u axis, v axis) with u x v pointing outward
_FACES = {"-x": (0, 0, 2, 1), "+x": (0, 1, 1, 2), "-y": (1, 0, 0, 2), "+y": (1, 1, 2, 0),
          "-z": (2, 0, 1, 0), "+z": (2, 1, 0, 1)}
_NORMALS = {k: np.eye(3)[a] * (1 if s else -1) for k, (a, s, _, _) in _FACES.items()}
_FLOORS = {"wood": [(150, 111, 74), (176, 134, 90), (120, 86, 58), (196, 160, 120), (160, 120, 95)],
           "tile": [(200, 200, 195), (170, 170, 165), (215, 205, 185), (120, 130, 140), (190, 175, 160)],
           "carpet": [(120, 110, 100), (90, 100, 120), (150, 140, 120), (110, 120, 100), (140, 105, 100)]}
_FLOOR_OF = {"bathroom": ["tile"], "kitchen": ["tile", "wood"], "bedroom": ["wood", "carpet"],
             "office": ["carpet", "wood"], "living": ["wood", "tile", "carpet"], "dining": ["wood", "tile"],
             "corridor": ["wood", "tile"]}
_WALLS = [(236, 232, 222), (225, 220, 205), (210, 218, 225), (230, 215, 200), (205, 215, 200), (240, 240, 240),
          (200, 200, 210), (235, 225, 210), (220, 205, 210), (215, 225, 215)]
_CEILINGS = [(245, 245, 240), (238, 238, 235), (250, 248, 242), (235, 235, 228)]
_MATERIALS = {"wood": [(139, 94, 60), (101, 67, 33), (181, 136, 99), (90, 60, 40), (160, 120, 80)],
              "fabric": [(70, 90, 130), (150, 60, 60), (90, 120, 80), (180, 170, 150), (80, 80, 90), (170, 120, 60)],
              "white": [(235, 235, 235), (220, 222, 225), (200, 205, 210), (245, 240, 230)],
              "green": [(60, 120, 50), (40, 100, 60), (80, 140, 60)],
              "stone": [(180, 175, 170), (200, 195, 185), (160, 160, 165)]}
_MATERIAL_OF = {"bed": "fabric", "sofa": "fabric", "armchair": "fabric", "counter": "white", "fridge": "white",
                "bathtub": "white", "sink": "white", "toilet": "white", "plant": "green", "column": "stone"}
_BOARDS = [(250, 250, 245), (90, 70, 55), (60, 60, 60), (200, 190, 170)]
_EXTERIOR = (128, 128, 128)
_SLAB = 0.1


def _splits(length: float, step: float) -> np.ndarray:
    return np.linspace(0.0, 1.0, max(1, int(round(length / step))) + 1)


def _grid(origin, u, v, su, sv):
    """Quad grid origin + su*u + sv*v; two triangles per quad (quad q -> faces 2q, 2q+1), normal along u x v."""
    su, sv, u, v = (np.asarray(a, float) for a in (su, sv, u, v))
    pts = np.asarray(origin, float) + su[:, None, None] * u + sv[None, :, None] * v
    idx = np.arange(pts.shape[0] * pts.shape[1]).reshape(pts.shape[:2])
    p00, p10, p11, p01 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.stack([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)], 1).reshape(-1, 3)
    return pts.reshape(-1, 3), faces


def _box(lo, hi, splits=None, faces=("-x", "+x", "-y", "+y", "-z", "+z")):
    """[(face name, vertices, triangles)] for the chosen faces of box [lo, hi], face grids from per-axis splits."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    splits = splits or [[0.0, 1.0]] * 3
    out = []
    for name in faces:
        ax, side, ua, va = _FACES[name]
        origin = lo.copy()
        origin[ax] = hi[ax] if side else lo[ax]
        u, v = np.zeros(3), np.zeros(3)
        u[ua], v[va] = hi[ua] - lo[ua], hi[va] - lo[va]
        out.append((name, *_grid(origin, u, v, splits[ua], splits[va])))
    return out


def _cylinder(cx, cz, r, y0, y1, n=16, top=True):
    """Side quads (outward) and an optional top fan of an upright n-gon prism; no bottom cap."""
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([cx + r * np.cos(ang), np.zeros(n), cz + r * np.sin(ang)], 1)
    verts = np.concatenate([ring + [0, y0, 0], ring + [0, y1, 0], [[cx, y1, cz]]])
    k, k1 = np.arange(n), (np.arange(n) + 1) % n
    side = np.concatenate([np.stack([k, k + n, k1 + n], 1), np.stack([k, k1 + n, k1], 1)])
    side = side.reshape(2, n, 3).transpose(1, 0, 2).reshape(-1, 3)  # quad-major, like _grid
    cap = np.stack([np.full(n, 2 * n), k1 + n, k + n], 1)
    return verts, (np.concatenate([side, cap]) if top else side)


def _shade(base, factor) -> np.ndarray:
    rgb = np.clip(np.asarray(base, float)[None, :] * np.asarray(factor, float)[:, None], 0, 255)
    return np.concatenate([np.round(rgb), np.full((len(rgb), 1), 255.0)], 1).astype(np.uint8)


class _Parts:
    def __init__(self):
        self.verts, self.faces, self.colors, self.n = [], [], [], 0

    def add(self, verts, faces, colors):
        self.verts.append(verts)
        self.faces.append(faces + self.n)
        self.colors.append(colors)
        self.n += len(verts)

    def mesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(vertices=np.concatenate(self.verts), faces=np.concatenate(self.faces).astype(np.int64),
                               face_colors=np.concatenate(self.colors), process=False)


def _floor_pattern(rng, kind, faces, nv):
    """Per-triangle brightness factors for a floor grid: planks, checker tiles or noisy carpet."""
    q = np.arange(len(faces) // 2)
    a, b = q // nv, q % nv
    noise = rng.normal(0.0, 1.0, len(q))
    if kind == "wood":
        plank = rng.normal(0.0, 1.0, a.max() + 1)
        f = 1 + 0.08 * plank[a] + 0.03 * noise
    elif kind == "tile":
        f = 1 + 0.07 * (((a + b) % 2) * 2 - 1) + 0.02 * noise
    else:
        f = 1 + 0.04 * noise
    return np.repeat(f, 2)


def build_mesh(layout: Layout) -> trimesh.Trimesh:
    """Floor and ceiling slabs, walls (split around doors, lintels above), furniture; one mesh, face colours."""
    rng = np.random.default_rng(np.random.SeedSequence(layout.params.seed_words(2)))
    H, parts = layout.ceiling_height, _Parts()
    wall_rgb, ceil_rgb = [], _CEILINGS[int(rng.integers(len(_CEILINGS)))]
    for room in layout.rooms:
        kinds = _FLOOR_OF.get(room.kind, ["wood"])
        fkind = kinds[int(rng.integers(len(kinds)))]
        frgb = _FLOORS[fkind][int(rng.integers(len(_FLOORS[fkind])))]
        wall_rgb.append(_WALLS[int(rng.integers(len(_WALLS)))])
        tile = rng.uniform(0.4, 0.6)
        sx, sz = _splits(room.x1 - room.x0, tile), _splits(room.z1 - room.z0, tile)
        lo, hi = (room.x0, -_SLAB, room.z0), (room.x1, 0.0, room.z1)
        v, f = _grid((room.x0, 0.0, room.z0), (0, 0, room.z1 - room.z0), (room.x1 - room.x0, 0, 0), sz, sx)
        parts.add(v, f, _shade(frgb, _floor_pattern(rng, fkind, f, len(sx) - 1)))
        for _, v, f in _box(lo, hi, faces=("-x", "+x", "-y", "-z", "+z")):
            parts.add(v, f, _shade(_EXTERIOR, np.ones(len(f))))
        v, f = _grid((room.x0, H, room.z0), (room.x1 - room.x0, 0, 0), (0, 0, room.z1 - room.z0),
                     _splits(room.x1 - room.x0, 1.0), _splits(room.z1 - room.z0, 1.0))
        parts.add(v, f, _shade(ceil_rgb, np.repeat(1 + 0.015 * rng.normal(0, 1, len(f) // 2), 2)))
        for _, v, f in _box((room.x0, H, room.z0), (room.x1, H + _SLAB, room.z1), faces=("-x", "+x", "+y", "-z", "+z")):
            parts.add(v, f, _shade(_EXTERIOR, np.ones(len(f))))
    wv, wf, wn, nw = [], [], [], 0
    for w in layout.walls:
        lo, hi = np.array([w.x0, w.y0, w.z0]), np.array([w.x1, w.y1, w.z1])
        h = w.y1 - w.y0
        sy = [0.0, BASEBOARD / h, 1.0] if w.y0 <= 0.0 else [0.0, 1.0]
        sp = [_splits(w.x1 - w.x0, 0.8), sy, _splits(w.z1 - w.z0, 0.8)]
        names = ("-x", "+x", "-z", "+z") if w.y0 <= 0.0 else ("-x", "+x", "-y", "-z", "+z")
        for name, v, f in _box(lo, hi, sp, names):
            wf.append(f + nw)
            wv.append(v)
            nw += len(v)
            wn.append(np.repeat(_NORMALS[name][None], len(f), 0))
    if wv:
        wv, wf, wn = np.concatenate(wv), np.concatenate(wf), np.concatenate(wn)
        cen = wv[wf].mean(1)
        probe = cen + 0.05 * wn
        room_of = np.full(len(wf), -1)
        for i, r in reversed(list(enumerate(layout.rooms))):
            room_of[r.contains(probe[:, 0], probe[:, 2])] = i
        base = np.array([_EXTERIOR] + wall_rgb, float)[room_of + 1]
        board = (cen[:, 1] < BASEBOARD) & (room_of >= 0)
        base[board] = _BOARDS[int(rng.integers(len(_BOARDS)))]
        fac = np.repeat(1 + 0.03 * rng.normal(0, 1, len(wf) // 2), 2)
        rgb = np.clip(base * fac[:, None], 0, 255)
        parts.add(wv, wf, np.concatenate([np.round(rgb), np.full((len(rgb), 1), 255.0)], 1).astype(np.uint8))
    light = {"+y": 1.08, "-y": 0.7, "-x": 0.86, "+x": 0.9, "-z": 0.94, "+z": 0.98}
    for item in layout.furniture:
        mats = _MATERIALS[_MATERIAL_OF.get(item.kind, "wood")]
        rgb = mats[int(rng.integers(len(mats)))]
        if item.shape == "cylinder":
            v, f = _cylinder(*item.center, item.radius, 0.0, item.height, top=item.height < H - 1e-6)
            ang = np.repeat(np.arange(16), 2)
            fac = np.concatenate([0.85 + 0.12 * np.cos(2 * np.pi * ang / 16 - 0.8), np.full(len(f) - 32, 1.08)])
            parts.add(v, f, _shade(rgb, fac * (1 + 0.02 * rng.normal(0, 1, len(f)))))
            continue
        lo, hi = (item.x0, 0.0, item.z0), (item.x1, item.height, item.z1)
        for name, v, f in _box(lo, hi, faces=("-x", "+x", "+y", "-z", "+z")):
            parts.add(v, f, _shade(rgb, np.full(len(f), light[name] * (1 + 0.03 * rng.normal()))))
    return parts.mesh()


def generate_scene(params: SceneParams | str) -> trimesh.Trimesh:
    """The scene mesh for params or an id: build_mesh(generate_layout(params))."""
    return build_mesh(generate_layout(params))


def open_room_scene(width: float = 4.0, depth: float = 4.0, height: float = 2.5) -> trimesh.Trimesh:
    """One empty rectangular room (walls, floor, ceiling, face colours) centred on the origin: 'proc://room/0'."""
    return build_mesh(open_room_layout(width, depth, height))


@dataclass(frozen=True)
class SceneSet:
    """A named set of scene ids per family (train / val)."""
    name: str
    train: tuple[str, ...]
    val: tuple[str, ...]

    def scene_ids(self, family: str) -> list[str]:
        if family not in ("train", "val"):
            raise SceneError(f"scene set {self.name!r} has families 'train' and 'val', not {family!r}")
        return list(self.train if family == "train" else self.val)


def default_scene_set(seed: int = 0, n_train: int = 72, n_val: int = 14, train_style: str = "apartment",
                      val_style: str = "apartment", **params) -> SceneSet:
    """72 training and 14 validation scenes (the sizes of Gibson's 4+ split); `params` e.g. size=, clutter=.
    `train_style` / `val_style`: the generator family of each split (procgen_layout.STYLES), so that unseen
    scenes can differ from the training ones in what the camera sees."""
    styles = {"train": train_style, "val": val_style}
    mk = lambda fam, n: tuple(scene_id(SceneParams(fam, seed, i, style=styles[fam], **params))  # noqa: E731
                              for i in range(n))
    tag = "" if styles == {"train": "apartment", "val": "apartment"} else f"-{train_style}-{val_style}"
    return SceneSet(f"proc-seed{seed}{tag}", mk("train", n_train), mk("val", n_val))

