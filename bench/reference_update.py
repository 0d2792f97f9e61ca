"""bench/e2e.py's t_train_reference: the reference PPO update timed in a process of its own.

Why a process: the learner keeps freed memory in its heap (nav_common/heap.py), a process-wide glibc setting that
cannot be switched back to glibc's dynamic default once set. So the reference (every speed-up off, glibc's
defaults) runs in a spawned sibling holding the same policy weights and the same batch (a torch file loaded with
weights_only=True), and the two are timed alternately, never at the same time, one thread each: a drift in the
box's load hits both alike, as the interleaving in one process did before.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import time
from dataclasses import fields
from pathlib import Path

import torch


def save_case(path: Path, policy, batch, ppo_cfg) -> None:
    from nav_common.config import to_dict

    b = {f.name: getattr(batch, f.name) for f in fields(batch) if getattr(batch, f.name) is not None}
    torch.save({"state": policy.state_dict(), "policy": json.dumps(to_dict(policy.cfg)),
                "ppo": json.dumps(to_dict(ppo_cfg)), "batch": b}, path)


def _serve(conn, path: str) -> None:
    torch.set_num_threads(1)
    from nav_common.agent.policy import Policy, PolicyConfig
    from nav_common.agent.rollout import RolloutBatch
    from nav_common.config import from_dict
    from nav_learner.ppo import PPOConfig, make_optimizer, ppo_update

    case = torch.load(path, weights_only=True)
    policy = Policy(from_dict(PolicyConfig, json.loads(case["policy"])))
    policy.load_state_dict(case["state"])
    cfg, batch = from_dict(PPOConfig, json.loads(case["ppo"])), RolloutBatch(**case["batch"])
    opt = make_optimizer(policy, cfg.lr, reference=True)
    ppo_update(policy, opt, batch, cfg, torch.Generator().manual_seed(0), reference=True)  # warm-up
    conn.send_bytes(b"ready")
    while conn.recv_bytes() == b"go":
        t0, c0 = time.perf_counter(), time.thread_time()
        ppo_update(policy, opt, batch, cfg, torch.Generator().manual_seed(0), reference=True)
        conn.send_bytes(json.dumps([time.perf_counter() - t0, time.thread_time() - c0]).encode())


class ReferenceUpdate:
    """with ReferenceUpdate(case_file) as ref: ref.seconds() -> (wall, thread CPU) seconds of one reference update."""

    def __init__(self, case: Path):
        self.conn, child = mp.get_context("spawn").Pipe()
        self.proc = mp.get_context("spawn").Process(target=_serve, args=(child, str(case)), daemon=True)

    def __enter__(self) -> "ReferenceUpdate":
        self.proc.start()
        try:
            ready = self.conn.poll(600) and self.conn.recv_bytes() == b"ready"
        except (EOFError, OSError):  # it died loading the case
            ready = False
        if not ready:
            self.__exit__()  # not left behind
            raise RuntimeError("the reference-update process did not start")
        return self

    def seconds(self) -> tuple[float, float]:
        self.conn.send_bytes(b"go")
        wall, cpu = json.loads(self.conn.recv_bytes())
        return float(wall), float(cpu)

    def __exit__(self, *exc) -> None:
        try:
            self.conn.send_bytes(b"stop")
        except OSError:
            pass
        self.proc.join(30)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
