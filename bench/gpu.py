"""The PPO update alone on a device: samples/s, per-stage ms and peak memory, for the benchmark model and for the
paper preset (DD-PPO's ResNet-50 + 2-layer LSTM-512) at 256x256, on whatever --device it is given.

    python bench/gpu.py [--device auto|cpu|cuda|cuda:N] [--models bench,paper] [--amp] [--compile] [--reference]
                        [--T 64 --envs 16 --epochs 4 --minibatches 2] [--paper-T 32 --paper-envs 8] [--reps 3]

Per model, on a fixed synthetic batch (random depth in [0, 1], 10 % episode starts; the update's cost does not
depend on the values): `samples_per_s` of ppo_update itself (epochs included: T x envs / seconds, median of
--reps after one warm-up; cpu_us_per_sample: the process's CPU time, the cost on a shared CPU box without the
wait for a core), and one instrumented pass of the same steps (ppo_loss, backward, clip + Adam) split
into stages (ms, summed over the update, device-synchronised): h2d (batch to the device), forward (policy +
loss), backward, optimizer (clip + step), export (weights to CPU numpy once, as the learner publishes them).
Peak memory: torch.cuda.max_memory_allocated on CUDA; on CPU the process's peak RSS (ru_maxrss, MiB).
Last line, JSON: {"device", "device_name", "torch", "threads", "models": {name: {...}}}.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

from nav_common.agent.device import prepare, resolve  # noqa: E402
from nav_common.agent.policy import Policy, PolicyConfig, export_weights  # noqa: E402
from nav_common.agent.rollout import RolloutBatch  # noqa: E402
from nav_learner.ppo import PPOConfig, advantages_and_returns, make_optimizer, minibatch_env_indices, ppo_loss  # noqa: E402
from nav_learner.ppo import ppo_update  # noqa: E402


def synthetic_batch(policy: Policy, T: int, N: int, seed: int = 0) -> RolloutBatch:
    g = torch.Generator().manual_seed(seed)
    H, W = policy.cfg.depth
    masks = (torch.rand(T, N, generator=g) > 0.1).float()
    obs = {"depth": torch.rand(T, N, H, W, 1, generator=g), "pointgoal_with_gps_compass": torch.randn(T, N, 2, generator=g)}
    if policy.cfg.rgb:
        obs["rgb"] = torch.randint(0, 256, (T, N, H, W, 3), generator=g, dtype=torch.uint8)
    return RolloutBatch(obs=obs, prev_actions=torch.randint(0, 4, (T, N), generator=g), masks=masks,
                        actions=torch.randint(0, 4, (T, N), generator=g), old_log_probs=torch.full((T, N), -1.386),
                        old_values=torch.randn(T, N, generator=g), rewards=torch.randn(T, N, generator=g),
                        dones=torch.roll(masks == 0, -1, 0), truncated=torch.zeros(T, N, dtype=torch.bool),
                        bootstrap_value=torch.zeros(N), hidden=policy.initial_hidden(N).cpu(),
                        truncation_values=torch.zeros(T, N))


def _sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def stages(policy, opt, batch: RolloutBatch, cfg: PPOConfig, dev, reference: bool, amp: bool) -> dict:
    """One update's steps, timed stage by stage (the same functions ppo_update runs)."""
    ms = dict.fromkeys(("h2d", "forward", "backward", "optimizer", "export"), 0.0)
    policy.set_fast(not reference)

    def tick(key, t0):
        _sync(dev)
        t = time.perf_counter()
        ms[key] += (t - t0) * 1000
        return t

    t = time.perf_counter()
    b = batch.to(dev)
    t = tick("h2d", t)
    adv, ret = advantages_and_returns(b, cfg)
    params = [p for p in policy.parameters() if p.requires_grad]
    for _ in range(cfg.epochs):
        for idx in minibatch_env_indices(b.num_envs, cfg.num_minibatches, torch.Generator().manual_seed(0)):
            idx = idx.to(dev)
            t = time.perf_counter()
            loss, _ = ppo_loss(policy, b.select_envs(idx), adv[:, idx], ret[:, idx], cfg, reference, amp)
            t = tick("forward", t)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            t = tick("backward", t)
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm, foreach=None if reference else True)
            opt.step()
            t = tick("optimizer", t)
    export_weights(policy)
    tick("export", t)
    policy.set_fast(True)
    return {k: round(v, 2) for k, v in ms.items()}


def run_model(name: str, pcfg: PolicyConfig, T: int, N: int, a, dev: torch.device) -> dict:
    torch.manual_seed(0)
    policy = prepare(Policy(pcfg), str(dev), a.compile)
    cfg = PPOConfig(rollout_steps=T, epochs=a.epochs, num_minibatches=a.minibatches, lr=1e-3)
    opt = make_optimizer(policy, cfg.lr, reference=a.reference)
    batch = synthetic_batch(policy, T, N)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    run = lambda: ppo_update(policy, opt, batch, cfg, torch.Generator().manual_seed(0),  # noqa: E731
                             reference=a.reference, amp=a.amp)
    run()  # warm-up (allocator, kernels, compile)
    secs, cpu = [], []
    for _ in range(a.reps):
        _sync(dev)
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        _sync(dev)
        secs.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    s = statistics.median(secs)
    row = {"policy": {"encoder": pcfg.encoder, "rnn": pcfg.rnn, "layers": pcfg.rnn_layers, "hidden": pcfg.hidden,
                      "depth": list(pcfg.depth)},
           "params": sum(p.numel() for p in policy.parameters()), "samples": T * N, "T": T, "envs": N,
           "epochs": a.epochs, "minibatches": a.minibatches, "update_s": round(s, 4),
           "samples_per_s": round(T * N / s, 2), "us_per_sample": round(s / (T * N) * 1e6, 1),
           # this process's CPU seconds: on a shared CPU box the cost without the wait for a core
           "cpu_us_per_sample": round(statistics.median(cpu) / (T * N) * 1e6, 1),
           "stages_ms": stages(policy, opt, batch, cfg, dev, a.reference, a.amp)}
    if dev.type == "cuda":
        row["peak_mem_mib"] = round(torch.cuda.max_memory_allocated(dev) / 2 ** 20, 1)
    else:
        row["peak_rss_mib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto")
    ap.add_argument("--models", default="bench,paper", help="comma list of bench, paper")
    ap.add_argument("--T", type=int, default=64)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--paper-T", type=int, default=32, help="the paper preset's rollout (habitat: 128)")
    ap.add_argument("--paper-envs", type=int, default=8)
    ap.add_argument("--paper-res", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--minibatches", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (CPU)")
    ap.add_argument("--amp", action="store_true", help="bf16 autocast of the forward")
    ap.add_argument("--compile", action="store_true", help="torch.compile the encoder")
    ap.add_argument("--reference", action="store_true", help="every speed-up of the update off")
    a = ap.parse_args()
    try:
        dev = resolve(a.device)
    except ValueError as e:
        print(e, file=sys.stderr)
        return 2
    torch.set_num_threads(a.threads)
    models = {"bench": (PolicyConfig(depth=(32, 32), hidden=128), a.T, a.envs),
              "paper": (PolicyConfig.preset("paper", depth=(a.paper_res, a.paper_res)), a.paper_T, a.paper_envs)}
    out = {"device": str(dev), "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
           "torch": torch.__version__, "threads": torch.get_num_threads(), "amp": a.amp, "compile": a.compile,
           "reference": a.reference, "loadavg_1min": os.getloadavg()[0], "models": {}}
    for name in a.models.split(","):
        if name not in models:
            print(f"--models: unknown model {name!r} (bench, paper)", file=sys.stderr)
            return 2
        out["models"][name] = run_model(name, *models[name], a, dev)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
