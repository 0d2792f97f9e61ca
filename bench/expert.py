"""Shortest-path expert quality on generated episodes: success rate and SPL (the BC data's ceiling).

    python bench/expert.py [--scenes 8] [--episodes 25] [--family train] [--seed 0]

Last line: JSON with episodes, success, spl, min_spl, mean steps and collisions, ms per episode.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import sample_episode
from nav_common.sim.expert import demonstrate
from nav_common.sim.scenes import SceneLibrary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=25, help="per scene")
    ap.add_argument("--family", default="train", choices=("train", "val"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    lib, rows, expert_s = SceneLibrary(), [], 0.0
    for s in range(args.scenes):
        sid = f"proc://{args.family}/{s}?seed=0"
        grid = lib.get(sid).grid
        rng = np.random.default_rng([args.seed, s])
        for i in range(args.episodes):
            ep = sample_episode(grid, sid, rng, str(i), island=grid.largest_island())
            t0 = time.perf_counter()
            rows.append(demonstrate(ep, lib, EnvConfig(), render=False).metrics)
            expert_s += time.perf_counter() - t0
    col = lambda k: np.array([r[k] for r in rows], float)  # noqa: E731
    print(json.dumps({"family": args.family, "scenes": args.scenes, "episodes": len(rows),
                      "success": round(float(col("success").mean()), 4), "spl": round(float(col("spl").mean()), 4),
                      "min_spl": round(float(col("spl").min()), 4), "steps": round(float(col("steps").mean()), 1),
                      "collisions": round(float(col("collisions").mean()), 2),
                      "ms_per_episode": round(1e3 * expert_s / len(rows), 1)}))


if __name__ == "__main__":
    main()
