"""Simulator throughput against raw Embree for the same rays, measured in one process and one run.

    python bench/sim.py [--scene proc://train/0?seed=0] [--envs 16] [--steps 400] [--res 64]

Last line: JSON with sim_steps_per_s (batched env, depth only), embree_frames_per_s (the same
number of rays per frame cast straight through Embree against the same scene) and their ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import sample_episode
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="proc://train/0?seed=0")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--episodes", type=int, default=64, help="episode pool size (distance fields are cached)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    lib = SceneLibrary()
    grid = lib.get(args.scene).grid
    rng = np.random.default_rng(args.seed)
    counter = iter(range(10**9))
    pool = []
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(args.res, args.res)), args.envs,
                           lambda b: pool[next(counter) % len(pool)], lib)
    # Steady state of training: every goal's distance field is already in the env's cache (datasets
    # repeat their pairs); the one-off cost per field is reported separately.
    t0 = time.perf_counter()
    pool += [sample_episode(grid, args.scene, rng, str(i), cache=env.fields, island=grid.largest_island())
             for i in range(args.episodes)]
    sample_ms = (time.perf_counter() - t0) * 1e3 / args.episodes
    env.reset()
    # A forward-biased random walk: the mix of moves, turns, collisions and resets a learner sees.
    p = np.array([0.02, 0.68, 0.15, 0.15])
    acts = rng.choice(4, size=(args.steps + 50, args.envs), p=p)
    for a in acts[:50]:
        env.step(a)
    # Interleave the two measurements in rounds so that load from elsewhere hits both alike.
    n = args.envs * args.res * args.res
    rounds = 10
    per = max(1, args.steps // rounds)
    sim_dt = ray_dt = 0.0
    episodes = 0
    for r in range(rounds):
        t0 = time.perf_counter()
        for a in acts[50 + r * per: 50 + (r + 1) * per]:
            _, _, te, tr, _ = env.step(a)
            episodes += int(te.sum() + tr.sum())
        sim_dt += time.perf_counter() - t0
        origins = np.ascontiguousarray(env.renderer._origins[:n])  # the rays of the last sim step
        dirs = np.ascontiguousarray(env.renderer._dirs[:n])
        t0 = time.perf_counter()
        for _ in range(per):
            env.renderer.cast(origins, dirs)
        ray_dt += time.perf_counter() - t0
    sim_sps = rounds * per * args.envs / sim_dt
    embree_fps = rounds * per * args.envs / ray_dt
    print(json.dumps({"scene": args.scene, "envs": args.envs, "resolution": args.res, "steps": rounds * per,
                      "episodes_finished": episodes, "cpu_count": os.cpu_count(),
                      "episode_sample_ms": round(sample_ms, 2), "grid_shape": list(grid.spec.shape),
                      "sim_steps_per_s": round(sim_sps, 1), "embree_frames_per_s": round(embree_fps, 1),
                      "ratio": round(sim_sps / embree_fps, 3)}))


if __name__ == "__main__":
    main()
