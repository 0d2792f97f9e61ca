"""nav-eval --video K: a video (MP4, or GIF) per episode for the first K episodes of each split: the depth frame the
agent saw (with a colour bar), the top-down map with its path so far, the goal vector (pointgoal: distance and
bearing, egocentric) and the action it took.

The episode is run again in this process, alone (one env row), with the same per-episode sampling seed as in
the evaluation (nav_common.agent.evaluate.episode_seed), so it is the evaluated episode; batched inference can
differ from single-row inference by float rounding, which on rare steps can change a sampled action: the
video's own outcome is in its title. MP4 (the default) through OpenCV's bundled FFmpeg with the 'mp4v'
codec (MPEG-4 Part 2: VLC, mpv, QuickTime, ffmpeg play it; browsers may not, and opencv-python-headless has
no H.264 encoder); GIF (`--video-format gif`) via Pillow. Neither needs an ffmpeg binary.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from nav_common.agent.evaluate import run_episodes
from nav_common.sim import topdown as td
from nav_common.errors import EvalError
import cv2

ACTION_NAMES = ("STOP", "FORWARD", "LEFT", "RIGHT")


class FrameRecorder:
    """Wraps an actor of run_episodes (one env row) and keeps, per step, what the agent saw and did."""

    def __init__(self, actor):
        self.actor, self.steps = actor, []

    def reset(self, n: int) -> None:
        self.actor.reset(n)

    def begin(self, b: int, index: int) -> None:
        self.actor.begin(b, index)

    def act(self, obs: dict, env) -> np.ndarray:
        actions = self.actor.act(obs, env)
        if env.active[0]:
            self.steps.append({"depth": np.array(obs["depth"][0]), "goal": np.array(obs["pointgoal_with_gps_compass"][0]),
                               "action": int(actions[0]), "pos": env.pos[0].tolist(), "yaw": float(env.yaw[0])})
        return actions

    def end_step(self, actions, done) -> None:
        self.actor.end_step(actions, done)


def record_episode(actor, ep, index: int, scenes, env_cfg, fields=None) -> tuple[dict, list[dict]]:
    rec = FrameRecorder(actor)
    row = run_episodes(rec, [ep], scenes, env_cfg, 1, [index], {index}, fields=fields)[0]
    return row, rec.steps


def _compass(goal, size: int = 120) -> np.ndarray:
    """The goal vector drawn egocentrically: up = the agent's forward; length ~ distance (5 m = the rim)."""

    img = np.full((size, size, 3), 255, np.uint8)
    c, r = size // 2, size // 2 - 8
    cv2.circle(img, (c, c), r, (180, 180, 180), 1, cv2.LINE_AA)
    rho, phi = float(goal[0]), float(goal[1])  # habitat: phi > 0 = goal to the left
    k = min(1.0, rho / 5.0) * r
    tip = (int(round(c - k * math.sin(phi))), int(round(c - k * math.cos(phi))))
    cv2.arrowedLine(img, (c, c), tip, (30, 30, 220), 2, cv2.LINE_AA, tipLength=0.25)
    cv2.putText(img, f"{rho:.2f} m", (4, size - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def compose(step: dict, k: int, grid, ep, base_map: np.ndarray, crop_pts, px: float, max_depth: float) -> np.ndarray:
    """One frame (BGR): depth + colour bar | top-down with the path so far | goal compass, action in the title."""

    depth = td.depth_image(step["depth"], 160)
    depth = td.hstack([depth, td.depth_colorbar(depth.shape[0], max_depth)], pad=2)
    m = base_map.copy()
    td.draw_path(m, grid, step["path_so_far"], td.AGENT_PATH, px, 2)
    p = td.to_px(grid, step["pos"], px)
    tip = p + np.round(np.array([-math.sin(step["yaw"]), -math.cos(step["yaw"])]) * 0.35 * px).astype(np.int32)
    cv2.arrowedLine(m, tuple(int(v) for v in p), tuple(int(v) for v in tip), td.AGENT_PATH, 2, cv2.LINE_AA,
                    tipLength=0.4)
    top = td.crop_around(m, grid, crop_pts, px)
    panel = td.hstack([depth, top, _compass(step["goal"])])
    return td.titled(panel, f"step {k:3d}  action {ACTION_NAMES[step['action']]:<7}")


FPS = 6.0


def padded(frames: list[np.ndarray], even: bool = False) -> list[np.ndarray]:
    """Frames (BGR, possibly of different sizes) on white canvases of the largest size; `even` rounds it up to
    even numbers (MPEG-4 works on 2x2-subsampled chroma: an odd row or column would be cut off)."""
    h = max(f.shape[0] for f in frames)
    w = max(f.shape[1] for f in frames)
    if even:
        h, w = h + h % 2, w + w % 2
    out = []
    for f in frames:
        canvas = np.full((h, w, 3), 255, np.uint8)
        canvas[: f.shape[0], : f.shape[1]] = f
        out.append(canvas)
    return out


def write_mp4(frames: list[np.ndarray], path: Path, fps: float = FPS) -> Path:
    """Frames (BGR) as an MP4 ('mp4v'); one line (EvalError) where this OpenCV build cannot encode it."""

    frames = padded(frames, even=True)
    h, w = frames[0].shape[:2]
    path.parent.mkdir(parents=True, exist_ok=True)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not out.isOpened():
        raise EvalError(f"{path}: this OpenCV build cannot write MP4 (mp4v); use --video-format gif")
    try:
        for f in frames:
            out.write(f)
    finally:
        out.release()
    return path


def write_gif(frames: list[np.ndarray], path: Path, fps: float = FPS) -> Path:
    """Frames (BGR, possibly of different sizes: padded to the largest) as a looping GIF."""
    from PIL import Image  # lazy: .gif only

    imgs = [Image.fromarray(f[..., ::-1]) for f in padded(frames)]
    path.parent.mkdir(parents=True, exist_ok=True)
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0, optimize=False)
    return path


def episode_video(actor, ep, index: int, scenes, env_cfg, path: Path, px: float = 40.0, fields=None) -> tuple[Path, dict]:
    """Run episode `index` again with `actor` and write its video (the format is `path`'s suffix: .mp4 or .gif);
    returns (path, the re-run's metrics row)."""

    row, steps = record_episode(actor, ep, index, scenes, env_cfg, fields)
    grid = scenes.get(ep.scene_id).grid
    base = td.draw_episode(td.map_image(grid, px), grid, ep, px)
    pts = [ep.start_position, ep.goal_position, *[s["pos"] for s in steps]]
    frames = []
    for k, s in enumerate(steps):
        s["path_so_far"] = [x["pos"] for x in steps[: k + 1]]
        frames.append(compose(s, k, grid, ep, base, pts, px, env_cfg.camera.max_depth))
    outcome = f"#{index} {'success' if row['success'] else 'fail'} SPL {row['spl']:.2f} {row['steps']} steps"
    frames.append(td.titled(frames[-1][22:], outcome))  # a last frame with the outcome (titles are 1 line here)
    return (write_gif if path.suffix == ".gif" else write_mp4)(frames, path), row
