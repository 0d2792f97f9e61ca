"""The service on a dataset's training split, its workers' goal fields cold (computed on the hot path) and warm
(the learner's field store: opened in place, or fetched over zenoh), in one run.

    python bench/fields.py --dataset DIR [--updates 4] [--warmup 1] [--workers 2] [--envs 8] [--T 64] [--res 32]

Modes, each a fresh Learner (this process, router) + `--workers` spawned nav-actor workers on DIR's train split:
  warm     the learner serves DIR's field store; workers open it in place (DIR is visible here)
  fetched  the same, but workers fetch it over zenoh into a fresh local cache (NAVFLEET_FIELDS_FETCH=1)
  cold     the learner serves no store: every new goal is fast-marched on the worker's hot path
Last line, JSON: per mode sps (env steps / cycle wall time over the timed updates), the first update's
fields_computed and fields_fetched (summed over the workers' chunks), and sps_warm / sps_cold.
`bench/e2e.py --dataset DIR` reports the warm and cold service beside the single trainer and the component costs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")



def run_mode(a, mode: str, episodes) -> dict:
    """One mode through bench/e2e.py's service run (the same Learner + spawned workers; one epoch an update)."""
    from bench.e2e import distributed

    b = argparse.Namespace(**{**vars(a), "epochs": 1, "policy_lag": None, "learner_threads": 1, "scene": None})
    sps, split = distributed(b, episodes, store=mode != "cold", fetch=mode == "fetched")
    return {"sps": sps, "first_update": {k: split[k] for k in ("fields_computed", "fields_fetched")},
            "collect_s": split["collect_s"]}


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
    a.dataset = Path(a.dataset)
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
