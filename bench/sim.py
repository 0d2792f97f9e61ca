"""Simulator throughput against raw Embree for the same rays, and cold-start throughput at the paper's scale.

    python bench/sim.py [--scene proc://train/0?seed=0] [--envs 16] [--steps 400] [--res 64]
                        [--dataset DIR | --cold-goals 8000 --cold-scenes 4 --jobs 2] [--cold-steps 400]

Last line: JSON with
  sim_steps_per_s      batched env, depth only, a forward-biased random walk over a small episode pool whose
                       fields are in the env's cache (steady state on a small dataset)
  embree_frames_per_s  the same rays (those of the env's last step) cast straight through Embree, the same query
  ratio                their ratio at --res; ratio_32 the same at 32x32 (what CPU training uses)
  cpu_ratio(_32)       the same ratios in process CPU time (time.process_time): less moved by other processes'
                       load than the wall-clock ratios the goals are stated in
  cold_steps_per_s     a uniform-random policy (p = 0.25 per action: PPO at the start) over a paper-sized training
                       split (--cold-goals distinct goals over --cold-scenes scenes, each episode a uniform draw,
                       nothing warmed); its fields come from the field store a dataset build writes, as in training
  cold_ratio           cold_steps_per_s / sim_steps_per_s; cold_fields_computed counts goals the store lacked
The store is the one of --dataset (its train split), else built here first, outside the timing
(cold_store_build_s, cold_store_mib). --profile adds profile_32_us: the 32x32 step split into parts (us per batched
step, each part timed by a wrapper around the function, its Python call cost included): embree (the cast),
render_prep (render() minus the cast), move (_move_forward), of which try_step (the compiled kernel call),
observe_other (_observe minus render()), step_other (the rest: actions, rewards, infos, resets).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from collections import defaultdict

import numpy as np

from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import sample_episode
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_common.sim import motion
from nav_common.data.dataset import read_split
from nav_common.data.fields import open_field_store
from nav_common.data.splits import SplitSizes, build_splits
from nav_common.sim.procgen import default_scene_set


def warm_ratio(lib: SceneLibrary, scene: str, envs: int, steps: int, res: int, episodes: int, seed: int) -> dict:
    """Env steps/s vs raw Embree at one resolution, measured interleaved in rounds so load hits both alike."""
    grid = lib.get(scene).grid
    rng = np.random.default_rng(seed)
    counter = iter(range(10**9))
    pool = []
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(res, res)), envs, lambda b: pool[next(counter) % len(pool)], lib)
    t0 = time.perf_counter()
    pool += [sample_episode(grid, scene, rng, str(i), cache=env.fields, island=grid.largest_island())
             for i in range(episodes)]
    sample_ms = (time.perf_counter() - t0) * 1e3 / episodes
    env.reset()
    p = np.array([0.02, 0.68, 0.15, 0.15])  # the mix of moves, turns, collisions and resets a learner sees
    acts = rng.choice(4, size=(steps + 50, envs), p=p)
    for a in acts[:50]:
        env.step(a)
    n = envs * res * res
    rounds = 10
    per = max(1, steps // rounds)
    sim_dt = ray_dt = sim_cpu = ray_cpu = 0.0
    finished = 0
    for r in range(rounds):
        t0, c0 = time.perf_counter(), time.process_time()
        for a in acts[50 + r * per: 50 + (r + 1) * per]:
            _, _, te, tr, _ = env.step(a)
            finished += int(te.sum() + tr.sum())
        sim_dt += time.perf_counter() - t0
        sim_cpu += time.process_time() - c0
        origins = np.ascontiguousarray(env.renderer._origins[:n])  # the rays of the last sim step
        dirs = np.ascontiguousarray(env.renderer._dirs[:n])
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(per):
            env.renderer.cast(origins, dirs)
        ray_dt += time.perf_counter() - t0
        ray_cpu += time.process_time() - c0
    frames = rounds * per * envs
    return {"sim": frames / sim_dt, "embree": frames / ray_dt, "cpu_ratio": ray_cpu / sim_cpu, "steps": rounds * per,
            "episodes_finished": finished, "sample_ms": sample_ms, "grid_shape": list(grid.spec.shape)}


def profile_step(lib: SceneLibrary, scene: str, envs: int, steps: int, res: int, episodes: int, seed: int) -> dict:
    """Where a batched step's time goes (see the module doc), the warm_ratio setup without the interleaving."""

    grid = lib.get(scene).grid
    rng = np.random.default_rng(seed)
    counter = iter(range(10**9))
    pool = []
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(res, res)), envs, lambda b: pool[next(counter) % len(pool)], lib)
    pool += [sample_episode(grid, scene, rng, str(i), cache=env.fields, island=grid.largest_island())
             for i in range(episodes)]
    env.reset()
    acts = rng.choice(4, size=(steps + 50, envs), p=[0.02, 0.68, 0.15, 0.15])
    for a in acts[:50]:
        env.step(a)
    spent: dict = defaultdict(float)

    def timed(obj, name, key):
        f = getattr(obj, name)

        def wrapper(*a, **kw):
            t = time.perf_counter()
            try:
                return f(*a, **kw)
            finally:
                spent[key] += time.perf_counter() - t
        setattr(obj, name, wrapper)

    for obj, name, key in [(env.renderer, "cast", "embree"), (env.renderer, "render", "render"),
                           (motion, "try_step_compiled", "try_step"), (env, "_move_forward", "move"),
                           (env, "_observe", "observe")]:
        timed(obj, name, key)
    t0 = time.perf_counter()
    for a in acts[50:]:
        env.step(a)
    us = {k: v * 1e6 / steps for k, v in spent.items()}
    total = (time.perf_counter() - t0) * 1e6 / steps
    parts = {"step": total, "embree": us["embree"], "render_prep": us["render"] - us["embree"], "move": us["move"],
             "try_step": us["try_step"], "observe_other": us["observe"] - us["render"],
             "step_other": total - us["observe"] - us["move"]}
    parts["overhead"] = total - us["embree"]
    return {k: round(v, 1) for k, v in parts.items()}


def cold_store(args) -> tuple[list, object, dict]:
    """The training episodes and field store of --dataset, or of a paper-sized split built here."""

    info: dict = {}
    root = args.dataset
    if root is None:
        root = info["_tmp"] = tempfile.mkdtemp(prefix="navfleet-bench-")
        sizes = SplitSizes(train=args.cold_goals // args.cold_scenes, seen_pairs=0, unseen_pairs=0, train_aug=0,
                           unseen_scenes=0, num_train_scenes=args.cold_scenes, num_val_scenes=0)
        t0 = time.perf_counter()
        episodes = build_splits(default_scene_set(0), sizes, args.seed, workers=args.jobs, fields_dir=root)["train"]
        info["cold_store_build_s"] = round(time.perf_counter() - t0, 1)
    else:
        episodes = read_split(root, "train")
    store = open_field_store(root)
    if store is None:
        raise SystemExit(f"bench: {root} has no field store (fields/); rebuild it with nav-dataset build")
    info.update(cold_store_mib=round(store.nbytes / 2**20, 1), cold_goals=len({(e.scene_id, *e.goal_position)
                                                                               for e in episodes}),
                cold_scenes=len({e.scene_id for e in episodes}))
    return episodes, store, info


def cold_steps_per_s(lib: SceneLibrary, episodes: list, store, envs: int, steps: int, res: int, seed: int) -> dict:
    rng = np.random.default_rng(seed + 1)
    draw = lambda b: episodes[int(rng.integers(len(episodes)))]  # noqa: E731  (the paper's uniform draw)
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(res, res)), envs, draw, lib, fields=store)
    for sid in sorted({e.scene_id for e in episodes}):  # scene meshes and grids load once per process, not per goal
        lib.get(sid)
        env._slot_of(sid)
    acts = rng.integers(0, 4, size=(steps, envs))
    t0 = time.perf_counter()
    env.reset()
    finished = 0
    for a in acts:
        _, _, te, tr, _ = env.step(a)
        finished += int(te.sum() + tr.sum())
    dt = time.perf_counter() - t0
    return {"cold_steps_per_s": steps * envs / dt, "cold_episodes_finished": finished,
            "cold_fields_computed": env.fields.computed}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="proc://train/0?seed=0")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--episodes", type=int, default=64, help="warm episode pool size (its fields are cached)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dataset", help="built dataset whose train split and field store the cold run uses")
    ap.add_argument("--cold-goals", type=int, default=8000, help="train pairs of the cold split built without --dataset")
    ap.add_argument("--cold-scenes", type=int, default=4)
    ap.add_argument("--cold-steps", type=int, default=400)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes for building the cold split")
    ap.add_argument("--profile", action="store_true", help="add profile_32_us: the 32x32 step's parts")
    args = ap.parse_args()

    lib = SceneLibrary()
    main_run = warm_ratio(lib, args.scene, args.envs, args.steps, args.res, args.episodes, args.seed)
    r32 = main_run if args.res == 32 else warm_ratio(lib, args.scene, args.envs, args.steps, 32, args.episodes, args.seed)
    episodes, store, info = cold_store(args)
    cold = cold_steps_per_s(lib, episodes, store, args.envs, args.cold_steps, args.res, args.seed)
    if "_tmp" in info:
        shutil.rmtree(info.pop("_tmp"), ignore_errors=True)
    row = {"scene": args.scene, "envs": args.envs, "resolution": args.res, "steps": main_run["steps"],
           "episodes_finished": main_run["episodes_finished"], "cpu_count": os.cpu_count(),
           "episode_sample_ms": round(main_run["sample_ms"], 2), "grid_shape": main_run["grid_shape"],
           "sim_steps_per_s": round(main_run["sim"], 1), "embree_frames_per_s": round(main_run["embree"], 1),
           "ratio": round(main_run["sim"] / main_run["embree"], 3),
           "sim_steps_per_s_32": round(r32["sim"], 1), "embree_frames_per_s_32": round(r32["embree"], 1),
           "ratio_32": round(r32["sim"] / r32["embree"], 3),
           "cpu_ratio": round(main_run["cpu_ratio"], 3), "cpu_ratio_32": round(r32["cpu_ratio"], 3),
           **info, "cold_steps_per_s": round(cold["cold_steps_per_s"], 1),
           "cold_episodes_finished": cold["cold_episodes_finished"], "cold_fields_computed": cold["cold_fields_computed"],
           "cold_ratio": round(cold["cold_steps_per_s"] / main_run["sim"], 3)}
    if args.profile:
        row["profile_32_us"] = profile_step(lib, args.scene, args.envs, args.steps, 32, args.episodes, args.seed)
    print(json.dumps(row))


if __name__ == "__main__":
    main()
