"""End to end: the single-process trainer against the distributed service, same env, model and env steps.

    python bench/e2e.py [--updates 6] [--workers 2] [--envs 8] [--res 32] [--hidden 128] [--learner-threads N]
                        [--policy-lag 0|1] [--compare-lag 0|1] [--compare-threads N] [--dataset DIR]

Measured in one run, in this order: component costs on one core each (t_sim: s per env step of the batched
env; t_infer: s per env step of Policy.act at batch B; t_train: s per sample of ppo_update, epochs included),
(a) nav_learner.local_trainer.train_ppo with workers x B envs in one process (torch threads 1), (b) the
service: the Learner (router, torch threads = --learner-threads, default 1 as nav-train) in this process and
`--workers` spawned nav-actor workers of B envs each. Both do --warmup + --updates updates of T x workers x B
steps; the warm-up ones (spawn, imports, cold distance-field caches) are not timed.

Runs --rounds interleaved rounds of (components, single, service) and reports medians. Last line, JSON:
t_train, t_train_reference (the same update, same data, every speed-up off) and update_speedup (their ratio;
*_cpu: the same in thread CPU time),
sps_single, sps_distributed, pipeline_bound_sps = cores / (t_sim + t_infer + t_train),
ratio = sps_distributed / pipeline_bound_sps, chunk_path_share (per update: one chunk's worker-put -> learner
receive + decode seconds, over the update's wall time; chunks of the workers travel in parallel), where
the distributed update's time goes (per cycle: the learner waiting for chunks `gather_s`, ppo_update and
weights out `update_s`, the rest `other_s`; on the workers' side `collect_s` per rollout and `actor_wait_s`,
the time a worker waited for weights it may collect with), and sync_bound_sps = 1 / ((t_sim + t_infer) /
workers + t_train_learner): the best a synchronous loop (--policy-lag 0) can do (workers idle during the
update, the learner idle during collection), t_train_learner being t_train with the learner's threads.
--policy-lag 1 overlaps the two; --compare-lag L also runs the service with lag L (keys suffixed _lag<L>).

--dataset DIR trains on a `nav-dataset build` folder's train split instead of --scene: the service runs warm (the
learner serves DIR's goal-field store, as nav-train does; the single trainer opens it too) and, in the same round,
cold (no store: every new goal fast-marched on a worker's hot path), reported as sps_distributed_cold beside
sps_distributed, with the workers' fields_computed / fields_fetched summed over the first update's chunks (the
first rollouts).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as nav-learner does, before torch loads OpenMP

import numpy as np  # noqa: E402
import torch  # noqa: E402

from nav_common.agent.policy import Policy, PolicyConfig  # noqa: E402
from nav_common.agent.rollout import ActorState, RolloutStorage, collect_rollout  # noqa: E402
from nav_common.data.dataset import read_split  # noqa: E402
from nav_common.data.fields import open_field_store  # noqa: E402
from nav_common.sim.env import EnvConfig, PointNavBatchEnv  # noqa: E402
from nav_common.sim.episode import EpisodeRules  # noqa: E402
from nav_common.sim.render import CameraSpec  # noqa: E402
from nav_common.sim.scenes import SceneLibrary  # noqa: E402
from nav_learner.local_trainer import sample_episodes, train_ppo  # noqa: E402
from nav_learner.ppo import PPOConfig, make_optimizer, ppo_update  # noqa: E402
from nav_learner.service_config import ServiceConfig  # noqa: E402
from nav_learner.train_config import TrainConfig  # noqa: E402
from nav_actors.main import reap, spawn_workers
from nav_actors.worker import WorkerArgs
from nav_common.transport.bus import free_port
from nav_learner.learner import Learner
from nav_common.heap import retain_freed_memory
from bench.reference_update import ReferenceUpdate, save_case


def make_cfg(a, num_envs: int) -> TrainConfig:
    source = {"dataset": str(a.dataset), "scenes": []} if a.dataset else {"scenes": [a.scene]}
    return TrainConfig(seed=0, num_envs=num_envs, num_updates=a.updates + a.warmup, progress=False, **source,
                       log_every=10 ** 6, env=EnvConfig(camera=CameraSpec(a.res, a.res), max_steps=150),
                       policy=PolicyConfig(depth=(a.res, a.res), hidden=a.hidden),
                       ppo=PPOConfig(rollout_steps=a.T, epochs=a.epochs, num_minibatches=2, lr=1e-3))


class TimedEnv:
    """The batched env with its step() time summed: t_sim inside the real acting loop."""

    def __init__(self, env):
        self.env, self.num_envs, self.seconds = env, env.num_envs, 0.0

    def step(self, actions):
        t0 = time.perf_counter()
        out = self.env.step(actions)
        self.seconds += time.perf_counter() - t0
        return out


def components(a, episodes, scenes) -> dict:
    """t_sim, t_infer, t_train on one thread (the per-process setting of workers), measured in the real
    acting loop (collect_rollout, the initial policy, the run's episodes and resets) after a warm-up rollout:
    t_sim = env.step seconds per env step, t_infer = the rest of the loop (Policy.act, storage, truncation
    values) per env step, t_train = ppo_update seconds per sample of a workers x B batch, t_train_reference = the same
    update on the same batch with every speed-up off (ppo_update(reference=True), per-parameter Adam, glibc's heap
    defaults: a sibling process, bench/reference_update.py), timed alternately with t_train, 5 each, medians;
    update_speedup = t_train_reference / t_train in wall time, update_speedup_cpu the same in thread CPU time (what
    the timed thread itself ran: a shared box's other processes can deschedule it, they cannot add to that)."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    policy = Policy(make_cfg(a, a.envs).policy)
    big = make_cfg(a, a.envs * a.workers)
    fields = open_field_store(a.dataset) if a.dataset else None
    env = TimedEnv(PointNavBatchEnv(big.env, a.envs, lambda b: episodes[int(rng.integers(len(episodes)))],
                                    scenes, fields=fields))
    state = ActorState.initial(policy, env.env.reset())
    storage = RolloutStorage.like(a.T, state.obs, state.hidden)
    gen = torch.Generator().manual_seed(0)
    state, *_ = collect_rollout(policy, env, storage, state, gen)  # warm-up: distance fields, allocations
    env.seconds, t0, reps = 0.0, time.perf_counter(), max(2, a.workers)
    for _ in range(reps):
        state, *_ = collect_rollout(policy, env, storage, state, gen)
    n = reps * a.T * a.envs
    t_sim, t_infer = env.seconds / n, (time.perf_counter() - t0 - env.seconds) / n
    # A learner batch (workers x B envs, T steps) and the update on it.
    env = PointNavBatchEnv(big.env, big.num_envs, lambda b: episodes[int(rng.integers(len(episodes)))], scenes,
                           fields=fields)
    state = ActorState.initial(policy, env.reset())
    storage = RolloutStorage.like(a.T, state.obs, state.hidden)
    _, boot, _, _ = collect_rollout(policy, env, storage, state, gen)
    batch, opt = storage.to_batch(boot), make_optimizer(policy, 1e-3)
    retain_freed_memory()  # the learner's default (TrainConfig.retain_heap); the reference's process keeps glibc's
    with tempfile.TemporaryDirectory() as tmp:
        save_case(Path(tmp) / "case.pt", policy, batch, big.ppo)  # before the warm-up: the same weights
        with ReferenceUpdate(Path(tmp) / "case.pt") as ref:
            ppo_update(policy, opt, batch, big.ppo, torch.Generator().manual_seed(0))  # warm-up
            fast, ref_ = [], []  # (wall, thread CPU) of each timed update
            for _ in range(5):  # alternated, so a drift in the box's load hits both alike
                t0, c0 = time.perf_counter(), time.thread_time()
                ppo_update(policy, opt, batch, big.ppo, torch.Generator().manual_seed(0))
                fast.append((time.perf_counter() - t0, time.thread_time() - c0))
                ref_.append(ref.seconds())
    per = 1.0 / (a.T * big.num_envs)
    t_train, t_train_cpu = (float(np.median([f[i] for f in fast])) * per for i in (0, 1))
    t_train_reference, t_train_reference_cpu = (float(np.median([r[i] for r in ref_])) * per for i in (0, 1))
    torch.set_num_threads(a.learner_threads)  # the same update with the learner's threads
    t0 = time.perf_counter()
    for _ in range(2):
        ppo_update(policy, opt, batch, big.ppo, torch.Generator().manual_seed(0))
    t_learner = (time.perf_counter() - t0) / (2 * a.T * big.num_envs)
    torch.set_num_threads(1)
    return {"t_sim": t_sim, "t_infer": t_infer, "t_train": t_train, "t_train_reference": t_train_reference,
            "update_speedup": t_train_reference / t_train, "t_train_cpu": t_train_cpu,
            "t_train_reference_cpu": t_train_reference_cpu, "update_speedup_cpu": t_train_reference_cpu / t_train_cpu,
            "t_train_learner": t_learner}


def single(a, episodes, scenes) -> float:
    torch.set_num_threads(1)
    fields = open_field_store(a.dataset) if a.dataset else None
    _, hist = train_ppo(make_cfg(a, a.envs * a.workers), episodes, scenes, fields=fields)
    timed = hist[a.warmup:]
    return sum(r["num_valid"] for r in timed) / sum(r["collect_s"] + r["update_s"] for r in timed)


def distributed(a, episodes, store: bool = True, fetch: bool = False) -> tuple[float, dict]:
    """The service (Learner here, `--workers` spawned nav-actor workers); with --dataset, `store` False serves no
    field store (cold), `fetch` True makes the workers fetch it over zenoh into a fresh cache instead of opening
    DIR in place. Returns (env steps / cycle wall time over the timed updates, the per-cycle split)."""

    cfg = make_cfg(a, a.envs)
    cfg.torch_threads = a.learner_threads
    if not store:
        cfg.dataset = None  # the episodes stay the dataset's; their scenes are built from their ids
    lag = a.policy_lag if a.policy_lag is not None else ServiceConfig.policy_lag
    endpoint, run = f"tcp/127.0.0.1:{free_port()}", f"e2e{os.getpid()}{int(store)}{int(fetch)}"
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["NAVFLEET_FIELD_CACHE"] = str(Path(tmp) / "cache")  # fresh: cold caches, a fetch really fetches
        os.environ["NAVFLEET_FIELDS_FETCH"] = "1" if fetch else "0"
        learner = Learner(cfg, ServiceConfig(run=run, endpoint=endpoint, out=tmp, checkpoint_every=0,
                                             min_workers=a.workers, policy_lag=lag), episodes)
        procs = []
        try:
            procs = spawn_workers(a.workers, WorkerArgs(run, "", 0, endpoint, connect_timeout=120, nice=a.actor_nice),
                                  prefix="e")
            t = threading.Thread(target=learner.run)
            t.start()
            t.join()
        finally:
            learner.stopping = True
            reap(procs)
    timed = learner.history[a.warmup:]
    wall = sum(r["cycle_s"] for r in timed)
    per = lambda k: float(np.mean([r[k] for r in timed]))  # noqa: E731
    split = {"cycle_s": per("cycle_s"), "gather_s": per("gather_s"), "update_s": per("update_s"),
             "other_s": per("cycle_s") - per("gather_s") - per("update_s"), "collect_s": per("collect_s"),
             "actor_wait_s": per("actor_wait_s"), "chunk_path_s": per("chunk_path_s"),
             "policy_lag": per("policy_lag"), "dropped": float(timed[-1]["dropped"])}
    for k in ("fields_computed", "fields_fetched"):  # the workers' counters over the first update's chunks
        split[k] = float(learner.history[0].get(k, 0))
    return sum(r["num_valid"] for r in timed) / wall, split


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="proc://train/1?seed=0&size=0.6")
    ap.add_argument("--updates", type=int, default=8, help="timed updates")
    ap.add_argument("--warmup", type=int, default=2, help="untimed first updates (spawn, imports, caches)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--envs", type=int, default=8, help="B envs per worker")
    ap.add_argument("--T", type=int, default=64)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--res", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--learner-threads", type=int, default=1, help="the learner's torch threads (nav-train's 1)")
    ap.add_argument("--actor-nice", type=int, default=5, help="the workers' niceness increment (nav-train's 5)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the JSON gives medians")
    ap.add_argument("--policy-lag", type=int, default=None, choices=(0, 1),
                    help="the service's --service.policy_lag (default: nav-learner's default)")
    ap.add_argument("--compare-lag", type=int, default=None, choices=(0, 1),
                    help="also run the service with this policy lag (keys suffixed _lag<L>)")
    ap.add_argument("--compare-threads", type=int, default=0,
                    help="also run the service with this many learner threads (sps_distributed_threads<N>)")
    ap.add_argument("--dataset", type=Path, default=None,
                    help="a nav-dataset build folder: train on its train split, warm (field store) and cold")
    a = ap.parse_args()
    scenes = SceneLibrary()
    if a.dataset:
        if not (a.dataset / "dataset.json").is_file():
            ap.error(f"--dataset {a.dataset}: no dataset.json there; build one with `nav-dataset build --out DIR`")
        episodes = read_split(a.dataset, "train")
    else:
        episodes = sample_episodes(scenes, [a.scene], 100, 0, EpisodeRules(max_geodesic=5.0))
    load0 = os.getloadavg()[0]
    cores = os.cpu_count() or 1
    rounds = []
    for _ in range(a.rounds):  # interleaved: a shared machine's load drifts; each round is one comparison
        comp = components(a, episodes, scenes)
        r = {**comp, "sps_single": single(a, episodes, scenes)}
        r["sps_distributed"], r["split"] = distributed(a, episodes)
        if a.dataset:
            r["sps_distributed_cold"], r["split_cold"] = distributed(a, episodes, store=False)
        if a.compare_threads:
            b = argparse.Namespace(**{**vars(a), "learner_threads": a.compare_threads})
            r[f"sps_distributed_threads{a.compare_threads}"], other = distributed(b, episodes)
            r[f"update_s_threads{a.compare_threads}"] = other["update_s"]
        if a.compare_lag is not None:
            b = argparse.Namespace(**{**vars(a), "policy_lag": a.compare_lag})
            r[f"sps_distributed_lag{a.compare_lag}"], r[f"split_lag{a.compare_lag}"] = distributed(b, episodes)
        r["pipeline_bound_sps"] = cores / (comp["t_sim"] + comp["t_infer"] + comp["t_train"])
        # What a synchronous loop allows at best: collection spread over the workers, then the update.
        r["sync_bound_sps"] = 1.0 / ((comp["t_sim"] + comp["t_infer"]) / a.workers + comp["t_train_learner"])
        r["ratio"] = r["sps_distributed"] / r["pipeline_bound_sps"]
        if a.compare_lag is not None:
            r[f"ratio_lag{a.compare_lag}"] = r[f"sps_distributed_lag{a.compare_lag}"] / r["pipeline_bound_sps"]
        r["chunk_path_share"] = r["split"]["chunk_path_s"] / r["split"]["cycle_s"]
        rounds.append(r)
    med = lambda k: float(np.median([r[k] for r in rounds]))  # noqa: E731
    keys_ = [k for k in rounds[0] if not k.startswith("split")]
    row = {k: med(k) for k in ("sps_single", "sps_distributed", "pipeline_bound_sps", "ratio", "chunk_path_share",
                               "t_train", "t_train_reference", "update_speedup", "update_speedup_cpu")}
    row.update({k: med(k) for k in keys_ if k not in row})
    row["speedup_vs_single"] = row["sps_distributed"] / row["sps_single"]
    if a.dataset:
        row["sps_warm_over_cold"] = row["sps_distributed"] / row["sps_distributed_cold"]
        row.update(dataset=str(a.dataset), train_episodes=len(episodes),
                   goals=len({(e.scene_id, *e.goal_position) for e in episodes}))
    row["ratio_to_sync_bound"] = row["sps_distributed"] / row["sync_bound_sps"]
    for sk in (k for k in rounds[0] if k.startswith("split")):  # split, split_lag<L>
        name = "distributed_update" + sk[5:]
        row[name] = {k: float(np.median([r[sk][k] for r in rounds])) for k in rounds[0][sk]}
    row.update({"rounds": a.rounds, "ratio_per_round": [r["ratio"] for r in rounds], "cores": cores,
                "learner_threads": a.learner_threads,
                "policy_lag": a.policy_lag if a.policy_lag is not None else ServiceConfig.policy_lag,
                "workers": a.workers, "envs_per_worker": a.envs, "T": a.T,
                "epochs": a.epochs, "res": a.res, "hidden": a.hidden, "loadavg_1min": [load0, os.getloadavg()[0]]})
    rnd = lambda v: round(v, 7) if isinstance(v, float) else v  # noqa: E731
    print(json.dumps({k: ({kk: rnd(vv) for kk, vv in v.items()} if isinstance(v, dict) else
                          [rnd(x) for x in v] if isinstance(v, list) else rnd(v)) for k, v in row.items()}))


if __name__ == "__main__":
    main()
