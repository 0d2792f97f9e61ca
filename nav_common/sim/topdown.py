"""Top-down maps of a NavGrid with episodes drawn over them, and egocentric frames, as OpenCV BGR images.

Image rows follow grid rows (+Z down the image), columns follow +X, `px` pixels per metre. Colours:
navigable cells of the largest island near-white, other islands tinted (red when smaller than habitat's
1.5 m island radius, i.e. excluded from sampling), floor that is not navigable (within the agent radius of
an obstacle) grey, no floor dark. Episodes: start = filled circle with a heading arrow, goal = ring of the
success radius, geodesic path green, the expert's realised path blue.
"""
from __future__ import annotations

import cv2
import numpy as np

from nav_common.sim.episode import Episode
from nav_common.sim.navgrid import NavGrid
from nav_common.sim.render import Renderer

NO_FLOOR, OBSTACLE, MAIN = (40, 40, 40), (120, 120, 120), (238, 238, 238)
SMALL_ISLAND = (170, 170, 240)
START, GOAL, GEODESIC, EXPERT = (40, 160, 40), (30, 30, 220), (60, 200, 60), (220, 120, 30)
_TINTS = [(230, 215, 190), (190, 230, 230), (230, 200, 230), (200, 230, 200), (215, 215, 245), (240, 230, 200)]


def map_image(grid: NavGrid, px: float = 40.0, min_island_radius: float = 1.5) -> np.ndarray:
    """The grid as a BGR image, `px` pixels per metre."""
    img = np.empty((*grid.spec.shape, 3), np.uint8)
    img[:] = NO_FLOOR
    img[~np.isnan(grid.height)] = OBSTACLE
    main = grid.largest_island()
    for k, label in enumerate(int(v) for v in grid.island_ids):
        mask = grid.islands == label
        if label == main:
            img[mask] = MAIN
        elif grid.island_radius(label) < min_island_radius:
            img[mask] = SMALL_ISLAND
        else:
            img[mask] = _TINTS[k % len(_TINTS)]
    scale = px * grid.spec.cell
    h, w = grid.spec.shape
    return cv2.resize(img, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_NEAREST)


def to_px(grid: NavGrid, pts, px: float = 40.0) -> np.ndarray:
    """World points (..., 3) or (..., 2 as x, z) -> integer pixel (col, row)."""
    pts = np.asarray(pts, np.float64)
    x, z = (pts[..., 0], pts[..., 2]) if pts.shape[-1] == 3 else (pts[..., 0], pts[..., 1])
    return np.stack([(x - grid.spec.x0) * px, (z - grid.spec.z0) * px], -1).round().astype(np.int32)


def draw_path(img: np.ndarray, grid: NavGrid, path, color, px: float = 40.0, thickness: int = 2) -> None:
    if path is not None and len(path) > 1:
        cv2.polylines(img, [to_px(grid, path, px).reshape(-1, 1, 2)], False, color, thickness, cv2.LINE_AA)


def draw_episode(img: np.ndarray, grid: NavGrid, ep: Episode, px: float = 40.0, geodesic_path=None,
                 expert_path=None, label: str | None = None) -> np.ndarray:
    """Draw one episode in place (paths first, so the markers stay visible); returns img."""
    draw_path(img, grid, geodesic_path, GEODESIC, px)
    draw_path(img, grid, expert_path, EXPERT, px, 1)
    s = to_px(grid, ep.start_position, px)
    g = to_px(grid, ep.goal_position, px)
    r = max(3, round((ep.goal_radius or 0.2) * px))
    cv2.circle(img, tuple(int(v) for v in g), r, GOAL, 2, cv2.LINE_AA)
    cv2.circle(img, tuple(int(v) for v in g), 2, GOAL, -1)
    cv2.circle(img, tuple(int(v) for v in s), max(3, round(0.12 * px)), START, -1, cv2.LINE_AA)
    yaw = ep.start_yaw  # habitat: forward is (-sin yaw, -cos yaw) in (x, z)
    tip = s + np.round(np.array([-np.sin(yaw), -np.cos(yaw)]) * 0.5 * px).astype(np.int32)
    cv2.arrowedLine(img, tuple(int(v) for v in s), tuple(int(v) for v in tip), START, 2, cv2.LINE_AA, tipLength=0.35)
    if label:
        cv2.putText(img, label, (int(s[0]) + 5, int(s[1]) - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def depth_image(depth: np.ndarray, size: int = 256) -> np.ndarray:
    """A [H, W, 1] depth frame scaled to [0, 1] as a colour-mapped BGR image `size` pixels high."""
    d = np.clip(np.asarray(depth, np.float32)[..., 0], 0, 1)
    img = cv2.applyColorMap((255 * (1 - d)).astype(np.uint8), cv2.COLORMAP_VIRIDIS)  # near = bright
    w = max(1, round(size * d.shape[1] / d.shape[0]))
    return cv2.resize(img, (w, size), interpolation=cv2.INTER_NEAREST)


def rgb_image(rgb: np.ndarray, size: int = 256) -> np.ndarray:
    img = cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR)
    w = max(1, round(size * img.shape[1] / img.shape[0]))
    return cv2.resize(img, (w, size), interpolation=cv2.INTER_NEAREST)


def titled(img: np.ndarray, title: str) -> np.ndarray:
    """img under a title bar; a title wider than the image wraps onto more lines (never cut off)."""
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    lines, cur = [], ""
    for word in title.split():
        trial = f"{cur} {word}".strip()
        if cur and cv2.getTextSize(trial, font, fs, 1)[0][0] > img.shape[1] - 8:
            lines.append(cur)
            cur = word
        else:
            cur = trial
    lines.append(cur)
    bar = np.full((22 + 16 * (len(lines) - 1), img.shape[1], 3), 255, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(bar, line, (4, 15 + 16 * k), font, fs, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def hstack(images: list[np.ndarray], pad: int = 6) -> np.ndarray:
    """Images side by side, top-aligned on a white canvas."""
    h = max(i.shape[0] for i in images)
    w = sum(i.shape[1] for i in images) + pad * (len(images) - 1)
    out = np.full((h, w, 3), 255, np.uint8)
    x = 0
    for i in images:
        out[: i.shape[0], x: x + i.shape[1]] = i
        x += i.shape[1] + pad
    return out


def crop_around(img: np.ndarray, grid: NavGrid, points, px: float = 40.0, margin: float = 1.5) -> np.ndarray:
    """The part of a map image around some world points (an episode's start, goal and paths)."""
    p = to_px(grid, np.asarray(points).reshape(-1, 3), px)
    m = round(margin * px)
    c0, r0 = p.min(0) - m
    c1, r1 = p.max(0) + m
    # A window past the map's edge is padded (no floor there), not cut: markers and arrows near the edge stay.
    pad = [max(0, -int(r0)), max(0, int(r1) - img.shape[0]), max(0, -int(c0)), max(0, int(c1) - img.shape[1])]
    if any(pad):
        img = cv2.copyMakeBorder(img, *pad, cv2.BORDER_CONSTANT, value=NO_FLOOR)
        r0, r1, c0, c1 = r0 + pad[0], r1 + pad[0], c0 + pad[2], c1 + pad[2]
    return img[int(r0):int(r1), int(c0):int(c1)]


def render_start(asset, ep: Episode, camera) -> dict:
    """Egocentric depth (and rgb when the camera has it) at the episode start, on the floor under the start."""

    r = Renderer(camera, [asset.mesh], max_batch=1)
    pos = np.asarray(ep.start_position, np.float64).copy()
    y = float(asset.grid.floor_at(pos[0], pos[2]))
    pos[1] = y if np.isfinite(y) else pos[1]
    depth = np.zeros((1, camera.height, camera.width, 1), np.float32)
    rgb = np.zeros((1, camera.height, camera.width, 3), np.uint8) if camera.rgb else None
    r.render(np.zeros(1, np.int64), pos[None], np.array([ep.start_yaw]), depth, rgb)
    return {"depth": depth[0], **({"rgb": rgb[0]} if rgb is not None else {})}


AGENT_PATH = (40, 40, 230)  # the agent's realised path (nav-eval --viz / --video; BGR red)
LEGEND = (("navigable", MAIN), ("other island", _TINTS[0]), ("island < 1.5 m", SMALL_ISLAND),
          ("too close to a wall", OBSTACLE), ("no floor", NO_FLOOR), ("start", START), ("goal", GOAL),
          ("shortest path", GEODESIC), ("agent", AGENT_PATH))


def with_legend(img: np.ndarray, px: float = 40.0, items=LEGEND) -> np.ndarray:
    """img with a strip below it: a scale bar (1 m, or 0.5 m on narrow maps) and one swatch per colour."""
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.38
    w = max(img.shape[1], 260)
    x, y, rows = 6, 0, [[]]
    for name, colour in items:  # flow the swatches into rows that fit the width
        cw = 16 + cv2.getTextSize(name, font, fs, 1)[0][0] + 10
        if x + cw > w and rows[-1]:
            rows.append([])
            x = 6
        rows[-1].append((x, name, colour))
        x += cw
    strip = np.full((26 + 16 * len(rows), w, 3), 255, np.uint8)
    metres = 1.0 if px * 1.0 <= w / 2 else 0.5
    bar = int(round(metres * px))
    cv2.rectangle(strip, (6, 8), (6 + bar, 12), (0, 0, 0), -1)
    cv2.putText(strip, f"{metres:g} m", (12 + bar, 14), font, fs, (0, 0, 0), 1, cv2.LINE_AA)
    for r, row in enumerate(rows):
        y = 22 + 16 * r
        for x, name, colour in row:
            cv2.rectangle(strip, (x, y), (x + 11, y + 11), colour, -1)
            cv2.rectangle(strip, (x, y), (x + 11, y + 11), (0, 0, 0), 1)
            cv2.putText(strip, name, (x + 15, y + 10), font, fs, (0, 0, 0), 1, cv2.LINE_AA)
    out = np.full((img.shape[0], w, 3), 255, np.uint8)
    out[:, : img.shape[1]] = img
    return np.vstack([out, strip])


def depth_colorbar(height: int, max_depth_m: float | None = None, width: int = 14) -> np.ndarray:
    """A vertical colour bar matching depth_image (near = bright at the top), labelled near / far (or metres)."""
    ramp = np.linspace(1.0, 0.0, height, dtype=np.float32)[:, None]
    bar = cv2.applyColorMap((255 * ramp).astype(np.uint8).repeat(width, 1), cv2.COLORMAP_VIRIDIS)
    out = np.full((height, width + 42, 3), 255, np.uint8)
    out[:, :width] = bar
    top, bottom = ("0 m", f"{max_depth_m:g} m") if max_depth_m else ("near", "far")
    cv2.putText(out, top, (width + 3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(out, bottom, (width + 3, height - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return out
