"""The service on a dataset's training split, its workers' goal fields cold (computed on the hot path) and warm
(the learner's field store: opened in place, or fetched over zenoh), in one run.

    python bench/fields.py --dataset DIR [--updates 4] [--warmup 1] [--workers 2] [--envs 8] [--T 64] [--res 32]

Modes, each a fresh Learner (this process, router) + `--workers` spawned nav-actor workers on DIR's train split:
  warm     the learner serves DIR's field store; workers open it in place (DIR is visible here)
  fetched  the same, but workers fetch it over zenoh into a fresh local cache (NAVFLEET_FIELDS_FETCH=1)
  cold     the learner serves no store: every new goal is fast-marched on the worker's hot path
Last line, JSON: per mode sps (env steps / cycle wall time over the timed updates), the first update's
fields_computed and fields_fetched (summed over the workers' chunks) and the last's, and sps_warm / sps_cold.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402


def run_mode(a, mode: str, episodes) -> dict:
    from nav_actors.main import reap, spawn_workers
    from nav_actors.worker import WorkerArgs
    from nav_common.agent.policy import PolicyConfig
    from nav_common.sim.env import EnvConfig
    from nav_common.sim.render import CameraSpec
    from nav_common.transport.bus import free_port
    from nav_learner.learner import Learner
    from nav_learner.ppo import PPOConfig
    from nav_learner.service_config import ServiceConfig
    from nav_learner.train_config import TrainConfig

    cfg = TrainConfig(seed=0, num_envs=a.envs, num_updates=a.updates + a.warmup, progress=False, log_every=10 ** 6,
                      dataset=None if mode == "cold" else str(a.dataset), scenes=[],
                      env=EnvConfig(camera=CameraSpec(a.res, a.res), max_steps=500),
                      policy=PolicyConfig(depth=(a.res, a.res), hidden=a.hidden),
                      ppo=PPOConfig(rollout_steps=a.T, epochs=1, num_minibatches=2, lr=1e-3))
    endpoint, run = f"tcp/127.0.0.1:{free_port()}", f"fields{os.getpid()}{mode}"
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["NAVFLEET_FIELD_CACHE"] = str(Path(tmp) / "cache")  # a fresh cache: fetched really fetches
        os.environ["NAVFLEET_FIELDS_FETCH"] = "1" if mode == "fetched" else "0"
        learner = Learner(cfg, ServiceConfig(run=run, endpoint=endpoint, out=tmp, checkpoint_every=0,
                                             min_workers=a.workers), episodes)
        procs = []
        try:
            procs = spawn_workers(a.workers, WorkerArgs(run, "", 0, endpoint, connect_timeout=120), prefix="f")
            t = threading.Thread(target=learner.run)
            t.start()
            t.join()
        finally:
            learner.stopping = True
            reap(procs)
    rows = learner.history
    timed = rows[a.warmup:]
    pick = lambda r: {k: r.get(k) for k in ("fields_computed", "fields_fetched")}  # noqa: E731
    return {"sps": sum(r["num_valid"] for r in timed) / sum(r["cycle_s"] for r in timed),
            "first_update": pick(rows[0]), "last_update": pick(rows[-1]),
            "collect_s": float(np.mean([r["collect_s"] for r in timed]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="a nav-dataset build folder with a field store")
    ap.add_argument("--updates", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=1, help="untimed first updates (spawn, imports)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--T", type=int, default=64)
    ap.add_argument("--res", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--modes", nargs="+", default=["warm", "fetched", "cold"], choices=["warm", "fetched", "cold"])
    a = ap.parse_args()
    from nav_common.data.dataset import read_split

    episodes = read_split(a.dataset, "train")
    load0 = os.getloadavg()[0]
    row = {m: run_mode(a, m, episodes) for m in a.modes}
    if "warm" in row and "cold" in row:
        row["sps_warm_over_cold"] = row["warm"]["sps"] / row["cold"]["sps"]
    row.update(train_episodes=len(episodes), goals=len({(e.scene_id, *e.goal_position) for e in episodes}),
               workers=a.workers, envs_per_worker=a.envs, T=a.T, res=a.res, updates=a.updates, warmup=a.warmup,
               cores=os.cpu_count(), loadavg_1min=[load0, os.getloadavg()[0]])
    print(json.dumps(row))


if __name__ == "__main__":
    main()
