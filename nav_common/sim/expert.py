"""Shortest-path expert: from any pose, the action that makes progress along the geodesic.

The geodesic direction is the negative gradient of the goal's distance field (fast marching makes
it point along the shortest path, around corners too). The expert turns toward it until the
heading is within half a turn step, moves forward otherwise, and calls STOP as soon as the
geodesic distance is inside the success radius. Collision care, as in habitat's greedy follower:
when a forward step would gain almost nothing (pressed against a wall), it picks the heading
whose next step makes the most progress per action spent, so it neither grinds nor thrashes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nav_common.sim.env import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT, EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode
from nav_common.sim.geodesic import DistanceField
from nav_common.sim.navgrid import NavGrid
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def geodesic_direction(fld: DistanceField, x: float, z: float, h: float | None = None) -> tuple[float, float] | None:
    """Unit (x, z) direction of steepest descent of the distance field at (x, z), None if flat."""
    h = h or 2 * fld.grid.spec.cell
    d0 = fld.distance_xz(x, z)
    grads = []
    for dx, dz in ((h, 0.0), (0.0, h)):
        fp, fm = fld.distance_xz(x + dx, z + dz), fld.distance_xz(x - dx, z - dz)
        if math.isfinite(fp) and math.isfinite(fm):
            grads.append((fp - fm) / (2 * h))
        elif math.isfinite(fp):
            grads.append((fp - d0) / h)
        elif math.isfinite(fm):
            grads.append((d0 - fm) / h)
        else:
            grads.append(0.0)
    gx, gz = grads
    n = math.hypot(gx, gz)
    return (-gx / n, -gz / n) if n > 1e-9 else None


def _forward_progress(grid: NavGrid, fld: DistanceField, x: float, z: float, yaw: float, cfg: EnvConfig) -> float:
    """Geodesic distance gained by one MOVE_FORWARD from (x, z) at heading yaw (sliding included)."""
    d = cfg.forward_step * np.array([-math.sin(yaw), -math.cos(yaw)])
    q = grid.try_step(np.array([x, z]), d, cfg.sliding)
    after = fld.distance_xz(float(q[0]), float(q[1]))
    return fld.distance_xz(x, z) - after if math.isfinite(after) else -math.inf


def expert_action(grid: NavGrid, fld: DistanceField, pos, yaw: float, cfg: EnvConfig) -> int:
    x, z = float(pos[0]), float(pos[2])
    if fld.distance_xz(x, z) < cfg.success_distance:
        return STOP
    turn = math.radians(cfg.turn_angle)
    direction = geodesic_direction(fld, x, z)
    if direction is not None:
        want = math.atan2(-direction[0], -direction[1])  # yaw whose forward (-sin, -cos) is `direction`
        k = round(_wrap(want - yaw) / turn)  # the reachable heading nearest the geodesic direction
        if _forward_progress(grid, fld, x, z, yaw + k * turn, cfg) > 0.2 * cfg.forward_step:
            return MOVE_FORWARD if k == 0 else (TURN_LEFT if k > 0 else TURN_RIGHT)
    # Pressed against a wall or corner: the reachable heading whose step gains most. It depends on
    # the position only (ties go to fewer turns), so successive calls agree and never thrash.
    best_k, best_gain = 0, -math.inf
    steps = int(round(math.pi / turn))
    for k in sorted(range(-steps, steps + 1), key=abs):
        gain = _forward_progress(grid, fld, x, z, yaw + k * turn, cfg)
        if gain > best_gain + 1e-6:
            best_k, best_gain = k, gain
    if best_k == 0:
        return MOVE_FORWARD
    return TURN_LEFT if best_k > 0 else TURN_RIGHT


@dataclass
class Demo:
    episode: Episode
    actions: np.ndarray  # int64 [L]
    obs: dict = field(default_factory=dict)  # [L, ...] arrays: the observation each action was taken on
    positions: np.ndarray | None = None  # [L + 1, 3]
    metrics: dict = field(default_factory=dict)
    yaws: np.ndarray | None = None  # [L + 1]: the env's own yaw values, so observations re-render bit for bit
    fields_computed: int = 0  # goal fields fast-marched for it (0 when a field store held the goal)


def demonstrate(episode: Episode, scenes: SceneLibrary, env_cfg: EnvConfig, render: bool = True,
                noise: float = 0.0, rng: np.random.Generator | None = None, fields=None) -> Demo:
    """Roll the expert through `episode` in the real env (same dynamics and metrics as training).

    noise > 0: at each step, with that probability (drawn from `rng`), a uniformly random move (MOVE_FORWARD,
    TURN_LEFT or TURN_RIGHT; never STOP, which would end the episode as a failure) replaces the expert's action
    and is what the demo records - a sub-optimal demonstration; the expert recovers from wherever it lands.
    `fields`: a dataset's goal-field store (the env's `fields=`), so the goal's field is read, not fast-marched."""
    if noise > 0.0 and rng is None:
        raise ValueError("demonstrate: noise > 0 needs a seeded rng")
    cfg = env_cfg
    if not render:  # dynamics only: a 1-pixel camera makes the per-step ray cast negligible
        cfg = EnvConfig(**{**env_cfg.__dict__, "camera": CameraSpec(1, 1)})
    env = PointNavBatchEnv(cfg, 1, lambda b: episode, scenes, auto_reset=False, fields=fields)
    obs = env.reset()
    grid, fld = env.navgrid(0), env.goal_field(0)
    frames: list[dict] = []
    actions, positions, yaws = [], [env.pos[0].copy()], [float(env.yaw[0])]
    metrics: dict = {}
    while True:
        a = expert_action(grid, fld, env.pos[0], float(env.yaw[0]), cfg)
        if noise > 0.0 and rng.random() < noise:
            a = int(rng.integers(1, 4))
        if render:
            frames.append({k: v[0] for k, v in obs.items()})
        actions.append(a)
        obs, _, te, tr, infos = env.step([a])
        positions.append(env.pos[0].copy())
        yaws.append(float(env.yaw[0]))
        if te[0] or tr[0]:
            metrics = infos[0]["metrics"]
            break
    stacked = {k: np.stack([f[k] for f in frames]) for k in frames[0]} if frames else {}
    return Demo(episode, np.asarray(actions, np.int64), stacked, np.asarray(positions), metrics, np.asarray(yaws),
                int(env.fields.computed))
