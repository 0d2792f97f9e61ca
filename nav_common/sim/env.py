"""Batched PointNav environment: B agents in one process, one Embree call per step.

Semantics are the paper's, habitat-lab's where the paper is silent: STOP / MOVE_FORWARD 0.25 m /
TURN_LEFT 10 deg / TURN_RIGHT 10 deg; sliding along walls; a step collided when the realised move is
shorter than the intended one; the episode ends at STOP, after 500 steps or at 200 collision steps;
success = STOP with geodesic distance < 0.2 m; reward = (d_prev - d) + slack (+ success_reward);
SPL's l is the geodesic at reset (habitat-lab's SPL reads DistanceToGoal then; `spl_distance`).
Envs auto-reset: the observation returned for a finished env is the first of its next episode.

Geodesics come from GoalFields (F=2 fast marching on the NavGrid's cells, the recorded geodesics'
accuracy): from the dataset's memory-mapped field store when one is given (`fields=`), else computed
once per goal into an LRU. A step is array code over all envs: turns, moves (motion.try_step_compiled, one
compiled call per scene), rewards, terminations and the goal vector; only the field lookups of moved agents
(GoalField.distance_xz, plain floats) and the bookkeeping of finished episodes run per env. At 16 envs
and 32x32 depth Embree takes ~2 ms a step and each numpy call ~1-3 us, so the step is written for few
numpy calls: per-env caches (forward displacement per yaw), no fancy-index copies where all envs are read.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from nav_common.sim.episode import Episode, check_episode_numbers
from nav_common.errors import EpisodeError
from nav_common.sim import motion
from nav_common.sim.geodesic import GoalFieldCache
from nav_common.sim.metrics import soft_spl, spl
from nav_common.sim.render import CameraSpec, Renderer  # noqa: F401
from nav_common.sim.scenes import SceneLibrary
from nav_common.sim.settings import EnvConfig  # noqa: F401  (re-exported: its home before)

STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3
ACTION_NAMES = ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")
_EPS = 1e-5  # habitat's tolerance for "moved less than intended"


EpisodeSource = Callable[[int], "Episode | None"]  # env index -> next episode (None: this env is finished)


def pointgoal(pos: np.ndarray, s: np.ndarray, c: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """habitat's pointgoal_with_gps_compass [N, 2] float32: [rho, -phi], phi the goal's bearing right of forward
    (s, c: sin and cos of the agents' yaws). The env and the on-demand demo renderer both use this one."""
    v = goals - pos
    vx, vz = v[:, 0], v[:, 2]
    f = -s * vx - c * vz  # along forward (-sin, 0, -cos)
    r = c * vx - s * vz  # along right (cos, 0, -sin)
    out = np.empty((len(s), 2), np.float32)
    out[:, 0], out[:, 1] = np.hypot(f, r), -np.arctan2(r, f)
    return out


class PointNavBatchEnv:
    """`fields`: a field store (nav_common.data.fields.open_field_store(dataset_dir)) or anything with
    get(scene_id, grid, goal) -> GoalField | None; goals it lacks are computed (F=2 FMM) into an LRU."""

    def __init__(self, cfg: EnvConfig, num_envs: int, source: EpisodeSource, scenes: SceneLibrary | None = None,
                 auto_reset: bool = True, fields=None):
        if cfg.spl_distance not in ("sim", "episode"):
            raise ValueError(f"env.spl_distance must be 'sim' or 'episode', got {cfg.spl_distance!r}")
        self.cfg, self.num_envs, self.source, self.auto_reset = cfg, num_envs, source, auto_reset
        self.scenes = scenes or SceneLibrary()
        self.fields = GoalFieldCache(cfg.field_cache_mb << 20, store=fields)
        self._slots: dict[str, int] = {}
        self.renderer: Renderer | None = None
        b = num_envs
        self.pos = np.zeros((b, 3))
        self.yaw = np.zeros(b)
        self.steps = np.zeros(b, np.int64)
        self.collisions = np.zeros(b, np.int64)
        self.path_length = np.zeros(b)
        self.start_distance = np.zeros(b)
        self.distance = np.zeros(b)
        self.active = np.zeros(b, bool)
        self.slot = np.zeros(b, np.int64)
        self.goal = np.zeros((b, 3))
        self._start_goal = np.zeros((b, 2), np.float32)  # goal_frame "start": the goal vector fixed at reset
        self.episodes: list[Episode | None] = [None] * b
        self._field = [None] * b
        self._grid = [None] * b
        self._no_episode = np.ones(b, bool)  # observations of these envs read 0
        self._any_no_episode = True
        # MOVE_FORWARD's (x, z) displacement and free_fraction sample count for each env, valid for yaw _fwd_yaw
        # (math.sin/cos and math.hypot, as the scalar NavGrid code has them)
        self._fwd = np.zeros((b, 2))
        self._fwd_n = np.full(b, 2, np.int64)
        self._fwd_yaw = np.full(b, np.nan)
        # minus the yaw change of each action: y - (+0.0) is y exactly, -0.0 included (y + 0.0 is not)
        self._neg_turn = np.array([0.0, 0.0, 0.0, -math.radians(cfg.turn_angle), math.radians(cfg.turn_angle)])

    # -- episodes --------------------------------------------------------------------------------
    def _slot_of(self, scene_id: str) -> int:
        if scene_id not in self._slots:
            self.scenes.get(scene_id)
            self._slots[scene_id] = len(self._slots)
            meshes = [self.scenes.get(s).mesh for s in self._slots]
            self.renderer = Renderer(self.cfg.camera, meshes, max_batch=2 * self.num_envs)
        return self._slots[scene_id]

    def _begin(self, b: int, ep: Episode | None) -> None:
        self.episodes[b] = ep
        self._no_episode[b] = ep is None
        self._any_no_episode = bool(self._no_episode.any())
        if ep is None:
            self.active[b] = False
            return
        check_episode_numbers(ep)  # NaN / wrong length: one EpisodeError, not a NaN cast in the grid
        slot = self._slot_of(ep.scene_id)
        grid = self.scenes.get(ep.scene_id).grid
        start = np.array(ep.start_position, np.float64)
        if not grid._nav_xz(float(start[0]), float(start[2])):
            try:
                start = grid.snap(start, self.cfg.start_snap)
            except EpisodeError:
                raise EpisodeError(f"episode {ep.episode_id}: start {np.round(ep.start_position, 2).tolist()} is off "
                                   f"the navigable area of {ep.scene_id}") from None
        try:
            fld = self.fields.get(ep.scene_id, grid, ep.goal_position)
        except EpisodeError as e:
            raise EpisodeError(f"episode {ep.episode_id}: goal: {e}") from None
        d = fld.distance(start)
        if not math.isfinite(d):
            raise EpisodeError(f"episode {ep.episode_id}: goal is on another island than the start in {ep.scene_id}")
        start[1] = grid.floor_xz(float(start[0]), float(start[2]))  # inside the grid: navigable
        self.pos[b], self.yaw[b], self.slot[b] = start, ep.start_yaw, slot
        self.steps[b] = self.collisions[b] = 0
        self.path_length[b] = 0.0
        self.distance[b] = d
        recorded = self.cfg.spl_distance == "episode" and ep.geodesic_distance is not None
        self.start_distance[b] = ep.geodesic_distance if recorded else d
        self.goal[b] = ep.goal_position
        self._start_goal[b] = pointgoal(start[None], np.sin([ep.start_yaw]), np.cos([ep.start_yaw]),
                                        self.goal[b][None])[0]
        self._field[b] = fld
        self._grid[b] = grid
        self._fwd_yaw[b] = np.nan  # the grid (its cell size) may have changed
        self.active[b] = True

    # -- public state of env b (the expert, the gym wrapper and tools read these) ------------------------------
    def navgrid(self, b: int):
        """The NavGrid of env b's current scene (None before its first episode)."""
        return self._grid[b]

    def goal_field(self, b: int):
        """The geodesic GoalField to env b's current goal (None before its first episode)."""
        return self._field[b]

    # -- observations ----------------------------------------------------------------------------
    def _observe(self, rows: np.ndarray, final: list[tuple]):
        """Render the current state of `rows` plus (env, pos, yaw, slot, goal) final states in one call."""
        n, k = len(rows), len(final)
        if k:
            pos = np.concatenate([self.pos[rows]] + [f[1][None] for f in final])
            yaw = np.concatenate([self.yaw[rows], [f[2] for f in final]])
            slots = np.concatenate([self.slot[rows], [f[3] for f in final]]).astype(np.int64)
            goals = np.concatenate([self.goal[rows]] + [f[4][None] for f in final])
        elif n == self.num_envs:  # every step: no fancy-index copies (render and pointgoal only read them)
            pos, yaw, slots, goals = self.pos, self.yaw, self.slot, self.goal
        else:
            pos, yaw, slots, goals = self.pos[rows], self.yaw[rows], self.slot[rows], self.goal[rows]
        # Fresh arrays each call, handed out as they are: no copy of a reused buffer. Final observations of
        # truncated episodes (rows n:) ride in the same Embree call.
        cam = self.cfg.camera
        new = np.empty if self.renderer is not None else np.zeros
        depth = new((n + k, cam.height, cam.width, 1), np.float32)
        rgb = new((n + k, cam.height, cam.width, 3), np.uint8) if cam.rgb else None
        sc = np.sin(yaw), np.cos(yaw)
        if self.renderer is not None and n + k:
            self.renderer.render(slots, pos, yaw, depth, rgb, sincos=sc)
        pg = pointgoal(pos, *sc, goals)
        if self.cfg.goal_frame == "start":  # the episode's start frame: rows' own, finals' as they ended
            pg[:n] = self._start_goal[rows]
            for i, f in enumerate(final):
                pg[n + i] = f[5]
        obs = {"depth": depth[:n], "pointgoal_with_gps_compass": pg[:n]}
        if rgb is not None:
            obs["rgb"] = rgb[:n]
        if self._any_no_episode:
            inactive = self._no_episode[rows]
            for v in obs.values():
                v[inactive] = 0
        finals = [{"depth": depth[n + i].copy(), "pointgoal_with_gps_compass": pg[n + i].copy(),
                   **({"rgb": rgb[n + i].copy()} if rgb is not None else {})} for i in range(k)]
        return obs, finals

    def reset(self) -> dict:
        for b in range(self.num_envs):
            self._begin(b, self.source(b))
        return self._observe(np.arange(self.num_envs), [])[0]

    # -- dynamics --------------------------------------------------------------------------------
    def _forward_moves(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MOVE_FORWARD's (x, z) displacement and free_fraction sample count of env rows; recomputed for every
        env whose yaw changed since (NaN never equals: fresh episodes too)."""
        stale = (self.yaw != self._fwd_yaw).nonzero()[0]
        if len(stale):
            step = self.cfg.forward_step
            for b, y in zip(stale.tolist(), self.yaw[stale].tolist()):
                if self._grid[b] is None:
                    continue
                dx, dz = -step * math.sin(y), -step * math.cos(y)
                self._fwd[b] = dx, dz
                quarter = 0.25 * self._grid[b].spec.cell
                self._fwd_n[b] = max(2, math.ceil(math.hypot(dx, dz) / quarter) + 1)  # free_fraction's count
            self._fwd_yaw[stale] = self.yaw[stale]
        return self._fwd[rows], self._fwd_n[rows]

    def _move_forward(self, rows: np.ndarray) -> np.ndarray:
        """MOVE_FORWARD for env rows (one try_step call per scene); updates pose, path length and the
        goal distance, returns the collision flags."""
        cfg = self.cfg
        d, n = self._forward_moves(rows)
        old = self.pos[rows]
        rl = rows.tolist()
        grid = self._grid[rl[0]]
        if all(self._grid[b] is grid for b in rl):  # the usual case: one scene per process, or per step
            q = motion.try_step_compiled(grid, old[:, ::2], d, n, cfg.sliding)
        else:
            q = np.empty((len(rl), 2))
            grids = [self._grid[b] for b in rl]
            for g in {id(g): g for g in grids}.values():
                sel = [k for k, gg in enumerate(grids) if gg is g]
                q[sel] = motion.try_step_compiled(g, old[sel][:, ::2], d[sel], n[sel], cfg.sliding)
        fields = self._field
        new = old.copy()
        # Agents stuck against a wall keep their pose, floor and distance: only the others are looked up.
        go = (q != old[:, ::2]).any(1).nonzero()[0]
        if len(go):
            # (x, floor y, distance, z) of each target; y is NaN / distance inf off the goal's island
            to = np.array([(x, *fields[rl[k]].floor_and_distance(x, z), z) for k, (x, z) in zip(go.tolist(), q[go].tolist())])
            ok = np.isfinite(to[:, 1] + to[:, 2])  # never leave the goal's island
            new[go] = np.where(ok[:, None], to[:, (0, 1, 3)], old[go])
            moved = rows[go]
            self.distance[moved] = np.where(ok, to[:, 2], self.distance[moved])
        delta = new - old
        sq = delta * delta
        self.path_length[rows] += np.sqrt(sq[:, 0] + sq[:, 1] + sq[:, 2])
        self.pos[rows] = new
        return np.hypot(delta[:, 0], delta[:, 2]) < cfg.forward_step - _EPS

    def step(self, actions) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """-> obs, rewards [B], terminated [B], truncated [B], infos (one dict per env; a finished
        episode's dict has "metrics", and "final_observation" when truncated by the step cap)."""
        cfg, b_all = self.cfg, self.num_envs
        actions = np.asarray(actions, np.int64).reshape(b_all)
        act = self.active.copy()
        all_active = bool(act.all())
        a = actions if all_active else np.where(act, actions, -1)  # inactive envs take no action
        self.yaw -= self._neg_turn[a + 1]  # a: -1 (inactive), STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
        d_prev = self.distance.copy()
        collided = np.zeros(b_all, bool)
        fwd = (a == MOVE_FORWARD).nonzero()[0]
        if len(fwd):
            collided[fwd] = self._move_forward(fwd)
        self.steps += act
        self.collisions += collided  # only active envs move
        stop = a == STOP
        success = stop & (self.distance < cfg.success_distance)
        rewards = np.where(act, cfg.distance_reward * (d_prev - self.distance) + cfg.slack_reward
                           + np.where(success, cfg.success_reward, 0.0), 0.0).astype(np.float32)
        terminated = stop | (act & (self.collisions >= cfg.max_collisions))
        truncated = act & ~terminated & (self.steps >= cfg.max_steps)
        if all_active:
            infos: list[dict] = [{"collided": c} for c in collided.tolist()]
        else:
            infos = [{"collided": c} if x else {} for x, c in zip(act.tolist(), collided.tolist())]
        ended = (terminated | truncated).nonzero()[0].tolist()
        finals = [(b, self.pos[b].copy(), float(self.yaw[b]), int(self.slot[b]), self.goal[b].copy(),
                   self._start_goal[b].copy()) for b in ended if truncated[b]]
        for b in ended:
            infos[b]["metrics"] = self.episode_metrics(b, bool(success[b]))
        for b in ended:
            if self.auto_reset:
                self._begin(b, self.source(b))
            else:
                self.active[b] = False  # stays where it ended: the observation is its final one
        if not self.auto_reset:  # the returned observation already is the final one
            obs, _ = self._observe(np.arange(b_all), [])
            for f in finals:
                infos[f[0]]["final_observation"] = {k: v[f[0]].copy() for k, v in obs.items()}
            return obs, rewards, terminated, truncated, infos
        obs, final_obs = self._observe(np.arange(b_all), finals)
        for f, o in zip(finals, final_obs):
            infos[f[0]]["final_observation"] = o
        return obs, rewards, terminated, truncated, infos

    def episode_metrics(self, b: int, success: bool) -> dict:
        ep, l, p, d = self.episodes[b], float(self.start_distance[b]), float(self.path_length[b]), float(self.distance[b])
        return {"episode_id": ep.episode_id, "scene_id": ep.scene_id, "distance_to_goal": d,
                "success": float(success), "spl": spl(success, l, p), "soft_spl": soft_spl(d, l, p),
                "path_length": p, "geodesic_distance": l, "collisions": int(self.collisions[b]),
                "steps": int(self.steps[b])}
