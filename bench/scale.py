"""Planning past this machine: predicted steps/s of the synchronous service for A actor cores, L learner ranks and
given links, from the component costs (as bench/e2e.py measures them) and the real wire sizes.

    python bench/scale.py                                   # 256 actor cores, the update on ONE CPU core
    python bench/scale.py --measure                         # measure t_sim / t_infer / t_train here first
    python bench/gpu.py --device cuda > gpu.json            # on the learner's card, then:
    python bench/scale.py --gpu-json gpu.json [--policy-preset paper --res 256] --actor-cores 256 --rack-size 32
    python bench/scale.py --actor-cores 512 --ranks 4 --gpu-speedup 30 --link-gbps 25   # an assumed factor

The learner's update rate comes from a measurement: bench/gpu.py's samples/s on the card (--gpu-json, scaled to
--epochs), or else one CPU core's t_train; --gpu-speedup G only as a stated assumption (the JSON says which).

The model (one DD-PPO update; every worker = one core with B envs, torch threads 1; S = A * B * T steps):
    t_bcast  = weights_bytes * fan-out / learner-router bandwidth   (fan-out: workers, or rack routers)
    t_collect= B * T * (t_sim + t_infer)                             (all workers in parallel)
    t_ingest = S * chunk_bytes_per_step / min(router bandwidth, learner link)   (chunks are put at the END of a
               rollout, so in the synchronous loop they cross the learner's router on the critical path)
    t_update = S * t_train / (L * gpu_speedup * rank_efficiency) + all-reduce (2 (L-1)/L * grad bytes per
               minibatch step over the inter-rank link)
    SPS      = S / (t_bcast + t_collect + t_ingest + t_update)
It bends where one term starts growing with A while t_collect stays flat: t_update (learner-bound once
A * t_train / (L * g) > t_sim + t_infer), t_ingest (router fan-in: ~1.0-1.8 GB/s per zenoh router process on
TCP, docs/service.md), t_bcast (weights x workers). The JSON names the dominant term (`bound`) for each point.
Defaults: costs measured at 64x64 depth, CNN + GRU-256 (t_sim 620 us, t_infer 250 us in the loop, t_train 680 us
per sample for 2 epochs, one core each); wire sizes are measured by encoding a real chunk and weights.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

if not __package__:  # run as `python bench/scale.py`: the checkout's packages without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@dataclass
class Costs:
    t_sim: float = 620e-6  # s per env step, one core (batched env, B envs)
    t_infer: float = 250e-6  # s per env step inside the acting loop
    t_train: float = 680e-6  # s per sample of ppo_update, one CPU core, all epochs
    chunk_bytes_per_step: float = 4_150.0  # encoded chunk / (T * B): 64x64 uint8 depth (16,500 as float32)
    weights_bytes: float = 4.0e6
    grad_bytes: float = 4.0e6
    grad_steps: int = 4  # epochs x minibatches per update


def wire_sizes(res: int, hidden: int, T: int, B: int, epochs: int, minibatches: int,
               depth_dtype: str = "uint8", preset: str = "") -> dict:
    """Encoded sizes of one real chunk (T x B, depth res x res in `depth_dtype`, the run's --policy.depth_dtype)
    and of the weights message; `preset` "paper": PolicyConfig.preset("paper") (ResNet-50 + 2x LSTM-512; its
    own hidden size), else SimpleCNN + GRU-`hidden`."""
    import numpy as np
    import torch

    from nav_common.agent.policy import Policy, PolicyConfig, export_weights
    from nav_common.agent.rollout import RolloutStorage
    from nav_common.transport.messages import storage_arrays, weights_arrays
    from nav_common.transport.wire import encode

    torch.manual_seed(0)
    cfg = (PolicyConfig.preset(preset, depth=(res, res), critic=True) if preset
           else PolicyConfig(depth=(res, res), hidden=hidden, critic=True))
    policy = Policy(cfg)
    spec = {"depth": ((res, res, 1), np.dtype(depth_dtype)), "pointgoal_with_gps_compass": ((2,), np.dtype(np.float32))}
    st = RolloutStorage(T, B, spec, (policy.num_recurrent_layers, cfg.hidden))
    st.step = T
    chunk = encode("chunk", "run", "w0", 0, 0, storage_arrays(st, np.zeros(B, np.float32)), {"steps": T})
    weights = encode("weights", "run", "learner", 0, 0, weights_arrays(export_weights(policy)))
    grad = sum(p.numel() for p in policy.parameters()) * 4
    return {"chunk_bytes_per_step": len(chunk) / (T * B), "weights_bytes": float(len(weights)),
            "grad_bytes": float(grad), "grad_steps": epochs * minibatches}


def predict(c: Costs, actor_cores: int, B: int, T: int, ranks: int = 1, gpu_speedup: float = 1.0,
            rank_efficiency: float = 1.0, router_gbps: float = 8.0, learner_link_gbps: float = 100.0,
            rank_link_gbps: float = 100.0, rack_size: int = 0) -> dict:
    """Predicted SPS and the seconds of each term of one update (bandwidths in Gbit/s; 1 GB/s = 8 Gbit/s)."""
    S = actor_cores * B * T
    Bps = lambda gbps: gbps * 1e9 / 8  # noqa: E731
    fanout = -(-actor_cores // rack_size) if rack_size else actor_cores  # racks: the learner sends each rack one
    terms = {
        "bcast_s": c.weights_bytes * fanout / min(Bps(router_gbps), Bps(learner_link_gbps)),
        "collect_s": B * T * (c.t_sim + c.t_infer),
        "ingest_s": S * c.chunk_bytes_per_step / min(Bps(router_gbps), Bps(learner_link_gbps)),
        "update_s": S * c.t_train / (ranks * gpu_speedup * (rank_efficiency if ranks > 1 else 1.0))
        + (c.grad_steps * 2 * (ranks - 1) / ranks * c.grad_bytes / Bps(rank_link_gbps) if ranks > 1 else 0.0),
    }
    cycle = sum(terms.values())
    return {"actor_cores": actor_cores, "ranks": ranks, "gpu_speedup": gpu_speedup, "steps_per_update": S,
            "sps": round(S / cycle, 1), "cycle_s": round(cycle, 4), **{k: round(v, 4) for k, v in terms.items()},
            "bound": max(terms, key=terms.get).removesuffix("_s"),
            "actor_bound_sps": round(actor_cores / (c.t_sim + c.t_infer), 1)}


def gpu_update_cost(path: Path, model: str, epochs: int) -> tuple[float, str]:
    """(seconds per sample of the update at `epochs`, where from) out of bench/gpu.py's JSON: its samples/s was
    measured at its own --epochs, and the update's cost is linear in the epochs."""
    try:
        g = json.loads(path.read_text())
        row = g["models"][model]
        return epochs / (row["samples_per_s"] * row["epochs"]), f"bench/gpu.py on {g['device_name']} ({g['device']})"
    except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError) as e:
        raise SystemExit(f"--gpu-json {path}: not a bench/gpu.py output with model {model!r} ({e}); make one with "
                         f"`python bench/gpu.py --device cuda --models {model} > {path}`") from None


def measure(res: int, hidden: int, B: int, T: int, epochs: int) -> dict:
    """bench/e2e.py's component costs on this machine (one core each)."""
    from bench.e2e import components
    from nav_common.sim.episode import EpisodeRules
    from nav_common.sim.scenes import SceneLibrary
    from nav_learner.local_trainer import sample_episodes

    a = argparse.Namespace(scene="proc://train/1?seed=0&size=0.6", updates=1, warmup=0, workers=2, envs=B, T=T,
                           epochs=epochs, res=res, hidden=hidden, learner_threads=1)
    scenes = SceneLibrary()
    eps = sample_episodes(scenes, [a.scene], 50, 0, EpisodeRules(max_geodesic=5.0))
    m = components(a, eps, scenes)
    return {k: m[k] for k in ("t_sim", "t_infer", "t_train")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actor-cores", type=int, default=256)
    ap.add_argument("--ranks", type=int, default=1, help="learner ranks (GPUs)")
    ap.add_argument("--gpu-json", type=Path, default=None,
                    help="bench/gpu.py's output on the learner's card: the update's measured samples/s")
    ap.add_argument("--gpu-speedup", type=float, default=None,
                    help="ASSUMED speed of one learner GPU over one CPU core at the update (no measurement)")
    ap.add_argument("--policy-preset", default="", choices=("", "paper"),
                    help="size the wire (and read --gpu-json's row) for this policy preset; default the CNN + GRU")
    ap.add_argument("--rank-efficiency", type=float, default=0.9, help="data-parallel efficiency per rank")
    ap.add_argument("--router-gbps", type=float, default=8.0, help="one zenoh router's throughput (~1 GB/s TCP)")
    ap.add_argument("--link-gbps", type=float, default=25.0, help="the learner host's NIC")
    ap.add_argument("--rack-size", type=int, default=0, help="workers per rack router (0: all connect directly)")
    ap.add_argument("--envs", type=int, default=16, help="B envs per worker")
    ap.add_argument("--T", type=int, default=128)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--minibatches", type=int, default=2)
    ap.add_argument("--depth-dtype", default="uint8", choices=("float32", "float16", "uint8"),
                    help="depth on the wire (--policy.depth_dtype); uint8 cuts a 64x64 chunk ~3.6x")
    ap.add_argument("--measure", action="store_true", help="measure t_sim, t_infer, t_train here (bench/e2e.py)")
    for f in ("t-sim", "t-infer", "t-train"):
        ap.add_argument(f"--{f}", type=float, help="seconds (overrides the default / measured value)")
    a = ap.parse_args()
    if a.gpu_json and a.gpu_speedup:
        ap.error("--gpu-json and --gpu-speedup: give one (a measured update rate, or an assumed factor)")
    c = Costs(**wire_sizes(a.res, a.hidden, a.T, a.envs, a.epochs, a.minibatches, a.depth_dtype, a.policy_preset))
    source = "defaults (64x64, CNN + GRU-256)"
    if a.measure:
        for k, v in measure(a.res, a.hidden, a.envs, min(a.T, 64), a.epochs).items():
            setattr(c, k, v)
        source = f"measured here (load {os.getloadavg()[0]:.1f})"
    given = [k for k in ("t_sim", "t_infer", "t_train") if getattr(a, k) is not None]
    for k in given:
        setattr(c, k, getattr(a, k))
    if given:
        source += f"; given: {', '.join(given)}"
    learner = "one CPU core (t_train; no GPU measurement given: --gpu-json)"
    speedup = a.gpu_speedup or 1.0
    if a.gpu_json:
        c.t_train, learner = gpu_update_cost(a.gpu_json, a.policy_preset or "bench", a.epochs)
    elif a.gpu_speedup:
        learner = f"ASSUMED {a.gpu_speedup:g}x one CPU core (--gpu-speedup; not measured)"
    kw = dict(B=a.envs, T=a.T, router_gbps=a.router_gbps, learner_link_gbps=a.link_gbps, rack_size=a.rack_size,
              rank_efficiency=a.rank_efficiency)
    target = predict(c, a.actor_cores, ranks=a.ranks, gpu_speedup=speedup, **kw)
    sweep = [predict(c, n, ranks=a.ranks, gpu_speedup=speedup, **kw) for n in (2, 16, 64, 256, 1024)]
    gpus = [predict(c, a.actor_cores, ranks=a.ranks, gpu_speedup=g, **kw)["sps"] for g in (10, 30, 100)]
    print(json.dumps({"costs": {**asdict(c), "source": source, "depth_dtype": a.depth_dtype,
                                "policy": a.policy_preset or "cnn+gru"},
                      "learner_update": learner, "prediction": target, "sweep": sweep,
                      # what-if only: the update at 10x / 30x / 100x one CPU core's t_train (assumed factors)
                      "sps_if_update_10_30_100x": gpus}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
