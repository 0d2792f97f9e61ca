"""Learner throughput with 1 vs R data-parallel ranks (nav_learner.ranks.dp_ppo_update, gloo on loopback).

    python bench/ranks.py [--ranks 2] [--envs 16] [--T 64] [--res 32] [--hidden 128] [--epochs 4] [--rounds 3]

The same global batch (envs x T samples of the e2e benchmark's shape) is updated by one process with
ppo_update, and by R spawned ranks with dp_ppo_update on envs / R columns each (torch threads 1 per process),
in --rounds interleaved rounds after one warm-up update. Prints one JSON line: samples/s of the update for
each, the speed-up (R ranks over 1), and the parallel efficiency (speed-up / R). Gradient all-reduce cost is
included; chunk gathering is not (the learner's update alone).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402
import torch.distributed as dist

from nav_common.agent.policy import Policy, PolicyConfig  # noqa: E402
from nav_common.agent.rollout import RolloutBatch  # noqa: E402
from nav_learner.ppo import PPOConfig, make_optimizer, ppo_update  # noqa: E402
from nav_learner.ranks import dp_ppo_update
from nav_common.transport.bus import free_port


def make_batch(envs: int, T: int, res: int, hidden: int, seed: int = 0) -> RolloutBatch:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g)  # noqa: E731
    return RolloutBatch(
        obs={"depth": r(T, envs, res, res, 1), "pointgoal_with_gps_compass": r(T, envs, 2) * 5},
        prev_actions=torch.randint(0, 4, (T, envs), generator=g), masks=(r(T, envs) > 0.02).float(),
        actions=torch.randint(0, 4, (T, envs), generator=g), old_log_probs=torch.full((T, envs), -1.386),
        old_values=r(T, envs), rewards=r(T, envs) - 0.5, dones=r(T, envs) > 0.98, truncated=r(T, envs) > 2,
        bootstrap_value=r(envs), hidden=torch.zeros(1, envs, hidden), truncation_values=None)


def _setup(a):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(a.res, a.res), hidden=a.hidden, critic=True))
    cfg = PPOConfig(rollout_steps=a.T, epochs=a.epochs, num_minibatches=2)
    return policy, make_optimizer(policy, cfg.lr, cfg.adam_eps), cfg


def one_rank_seconds(a) -> float:
    policy, opt, cfg = _setup(a)
    batch = make_batch(a.envs, a.T, a.res, a.hidden)
    gen = torch.Generator().manual_seed(1)
    ppo_update(policy, opt, batch, cfg, gen)  # warm-up
    t0 = time.perf_counter()
    ppo_update(policy, opt, batch, cfg, gen)
    return time.perf_counter() - t0


def _rank(rank: int, world: int, init: str, a, q) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    try:
        policy, opt, cfg = _setup(a)
        per = a.envs // world
        batch = make_batch(a.envs, a.T, a.res, a.hidden).select_envs(torch.arange(rank * per, (rank + 1) * per))
        gen = torch.Generator().manual_seed(1)
        dp_ppo_update(policy, opt, batch, cfg, gen)  # warm-up
        dist.barrier()
        t0 = time.perf_counter()
        dp_ppo_update(policy, opt, batch, cfg, gen)
        dist.barrier()
        if rank == 0:
            q.put(time.perf_counter() - t0)
    finally:
        dist.destroy_process_group()


def ranks_seconds(a) -> float:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    init = f"tcp://127.0.0.1:{free_port()}"
    procs = [ctx.Process(target=_rank, args=(r, a.ranks, init, a, q)) for r in range(a.ranks)]
    for p in procs:
        p.start()
    try:
        return q.get(timeout=600)
    finally:
        for p in procs:
            p.join(60)
            if p.is_alive():
                p.kill()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--T", type=int, default=64)
    ap.add_argument("--res", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    if a.envs % a.ranks:
        raise SystemExit("--envs must be a multiple of --ranks")
    one, many = [], []
    for _ in range(a.rounds):
        one.append(one_rank_seconds(a))
        many.append(ranks_seconds(a))
    med = lambda x: sorted(x)[len(x) // 2]  # noqa: E731
    samples = a.envs * a.T
    s1, sr = samples / med(one), samples / med(many)
    print(json.dumps({"samples_per_update": samples, "ranks": a.ranks, "sps_1_rank": round(s1, 1),
                      f"sps_{a.ranks}_ranks": round(sr, 1), "speedup": round(sr / s1, 3),
                      "efficiency": round(sr / s1 / a.ranks, 3), "update_s_1": [round(x, 3) for x in one],
                      f"update_s_{a.ranks}": [round(x, 3) for x in many], "cpus": os.cpu_count(),
                      "load_avg": round(os.getloadavg()[0], 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
