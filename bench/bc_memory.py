"""Peak memory of BC at a dataset's size with observations rendered on demand (nav_common.data.demos).

    python bench/bc_memory.py --dataset DIR [--splits train,train_aug] [--cache DIR] [--max-batches 0]

Builds (or reads from the cache) the expert trajectories of the splits, then runs one BC epoch with the
trainer's default config (64x64 depth, batch 16): the epoch in its seeded order (--max-batches > 0 stops
early), then the minibatch of the 16 longest trajectories (the worst case), then the same padded to the env's
500-step cap (a bound for any minibatch of any dataset); ru_maxrss is read after each. Last line: JSON with the
trajectory store's RAM and disk bytes, what rendering up front would hold (float32 obs), and peak RSS.
"""
from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import torch
from nav_common.data.dataset import read_split
from nav_common.data.demos import DemoObservations, Trajectories, build_trajectories
from nav_common.sim.scenes import SceneLibrary
from nav_learner.bc import bc_update, iterate_minibatches, padded_batch
from nav_learner.local_trainer import make_policy
from nav_learner.ppo import make_optimizer
from nav_learner.train_config import TrainConfig


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--splits", default="train")
    ap.add_argument("--cache", help="trajectory cache folder (default: DATASET/demos)")
    ap.add_argument("--max-batches", type=int, default=0, help="stop the epoch after this many minibatches (0: all)")
    args = ap.parse_args()

    torch.set_num_threads(1)
    cfg = TrainConfig(algo="bc", progress=False)
    cache = Path(args.cache or Path(args.dataset) / "demos")
    scenes, parts, t0 = SceneLibrary(), [], time.perf_counter()
    for split in args.splits.split(","):
        parts.append(build_trajectories(read_split(args.dataset, split), scenes, cfg.env, cache / split))
    build_s = time.perf_counter() - t0
    tr = Trajectories.concat(parts)
    steps = int(tr.lengths().sum())
    cam = cfg.env.camera
    frame_bytes = cam.height * cam.width * 4 + 2 * 4  # float32 depth + pointgoal, as rendered up front
    rss_data = rss_mb()

    data = DemoObservations(tr, scenes, cfg.env)
    policy = make_policy(cfg, critic=False)
    opt = make_optimizer(policy, cfg.bc.lr, cfg.bc.adam_eps)
    worst = np.argsort(tr.lengths())[-cfg.bc.batch_size:]
    t1 = time.perf_counter()
    n, rss_trace = 0, []
    for batch in iterate_minibatches(data, cfg.bc.batch_size, np.random.default_rng(cfg.seed)):
        bc_update(policy, opt, batch, cfg.bc)
        n += 1
        if n % 25 == 0:
            rss_trace.append(round(rss_mb()))
        if args.max_batches and n >= args.max_batches:
            break
    epoch_s, epoch_peak = time.perf_counter() - t1, peak_mb()
    bc_update(policy, opt, padded_batch(*data.padded(worst)), cfg.bc)
    worst_peak = peak_mb()
    # The bound for ANY minibatch: the same 16, padded to the env's step cap (no episode is longer).
    obs, actions, lengths = data.padded(worst)
    cap = cfg.env.max_steps - len(actions)
    grow = lambda a: np.concatenate([a, np.zeros((cap,) + a.shape[1:], a.dtype)])  # noqa: E731
    bc_update(policy, opt, padded_batch({k: grow(v) for k, v in obs.items()}, grow(actions), lengths), cfg.bc)
    del obs, actions
    bound_peak = peak_mb()
    print(json.dumps({
        "trajectories": len(tr), "steps": steps, "mean_len": round(steps / len(tr), 1),
        "max_len": int(tr.lengths().max()), "store_ram_mb": round(tr.nbytes() / 2**20, 2),
        "store_disk_mb": round(sum(f.stat().st_size for f in cache.rglob("*.npz")) / 2**20, 2),
        "upfront_float32_gb": round(steps * frame_bytes / 2**30, 2), "build_s": round(build_s, 1),
        "rss_after_load_mb": round(rss_data), "peak_rss_worst_batch_mb": round(worst_peak),
        "worst_batch_steps": int(tr.lengths()[worst].max()), "peak_rss_any_batch_bound_mb": round(bound_peak),
        "bound_batch_steps": cfg.env.max_steps, "batches": n,
        "epoch_batches": -(-len(tr) // cfg.bc.batch_size), "epoch_s": round(epoch_s, 1),
        "rss_trace_mb": rss_trace, "peak_rss_epoch_mb": round(epoch_peak)}))


if __name__ == "__main__":
    main()
