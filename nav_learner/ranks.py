"""Data-parallel learners: `nav-learner --ranks R` (DD-PPO's arrangement) over torch.distributed.

The process group is NCCL when the learner's device is CUDA (one GPU per rank: LOCAL_RANK under torchrun, else
the rank) and gloo on CPU (`rank_main`); `dp_ppo_update` keeps every tensor on the policy's device.

R learner processes (spawned; or one per process under torchrun: RANK / WORLD_SIZE / MASTER_ADDR / MASTER_PORT
are honoured) hold identical weights. Rank 0 is the learner the actors know: it hosts the router (or joins
--service.connect), publishes weights, the run spec, checkpoints, metrics and log.jsonl. Ranks > 0 join rank
0's router as clients (tcp/<MASTER_ADDR or 127.0.0.1>:<port of --service.endpoint>, or --service.connect),
gather only their shard's chunks and write nothing but <out>/rank<r>/ (TensorBoard). Each version, rank 0
assigns the live workers round-robin (sorted ids) and broadcasts the assignment (JSON bytes in a uint8 tensor:
no pickle); each rank gathers its shard's version-k chunks, and all run `dp_ppo_update` in lockstep. The step
is the single learner's (Learner.step_ppo): RankLearner overrides its hooks (gather, agree, ppo_step,
shard_fields), so a rank's row has the single learner's keys: `workers`, `num_valid`, `env_steps` and the
update's metrics over all ranks (explained_variance aside), the rest this rank's (`rank_worker_ids`: its
shard's workers, in place of worker_ids).

`dp_ppo_update` is `ppo_update` on the union of the ranks' batches, to float error - the same loop
(nav_learner.ppo._update) with a `DataParallel`: every rank draws the same minibatch partition of the GLOBAL env
columns (same generator; rank r's columns are [offset_r, offset_r + n_r) in rank order), and one all-reduce
per step sums the ranks' gradients and metrics weighted by their valid steps in the minibatch and divides by
the total, which is the gradient of the global masked mean; clipping and Adam then see the same gradient
everywhere. Advantage normalisation (off by default) uses all-reduced moments.

Each rank gathers with the single learner's loop (nav_learner.barrier collect: deadline, recollect, silent
workers) restricted to its shard, and its preemption names its shard's workers (others' workers ignore it).
Deviations from DD-PPO (habitat-lab ddppo): straggler preemption is counted per shard (habitat counts done
workers over all ranks with a TCPStore); every rank subscribes to all chunks and ignores other shards' (R x
the chunk traffic into the learner host; fine for a few ranks on one node); a worker that joins mid-version
takes part from the next version on (its chunk is not used even if it comes, so no rank double-counts it).
"""
from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import replace
from datetime import timedelta

import torch
import torch.distributed as dist
import torch.nn as nn

from nav_common.agent.rollout import RolloutBatch
from nav_learner.gather import Gather
from nav_learner.learner import HISTORY_ROWS, Learner
from nav_learner.ppo import PPOConfig, ppo_update

_METRICS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")


def _allreduce(x: torch.Tensor, op=dist.ReduceOp.SUM) -> torch.Tensor:
    dist.all_reduce(x, op=op)
    return x


class DataParallel:
    """What makes nav_learner.ppo's update loop (ppo._update) this rank's part of the update on the union of all
    ranks' columns, over the default process group: the global column count and this rank's offset in it,
    advantage moments over all ranks, this rank's columns of a global minibatch, the gradient/metric all-reduce."""

    def __init__(self, local_envs: int, device):
        world, rank = dist.get_world_size(), dist.get_rank()
        counts = torch.zeros(world, dtype=torch.int64, device=device)
        counts[rank] = local_envs
        counts = _allreduce(counts).tolist()
        self.offset, self.mine, self.num_envs = sum(counts[:rank]), counts[rank], sum(counts)
        self.device, self.first = device, True

    def moments(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std of the advantages over all ranks' valid steps (`a`: this rank's)."""
        a = a.double()
        n, s, ss = _allreduce(torch.stack([torch.tensor(float(a.numel()), dtype=torch.float64, device=self.device),
                                           a.sum(), (a * a).sum()]))
        mean = s / n
        std = (ss / n - mean * mean).clamp(min=0).sqrt() if n > 1 else torch.ones((), dtype=torch.float64)
        return mean.float(), std.float()

    def local(self, gidx: torch.Tensor) -> torch.Tensor:
        """This rank's columns (local indices, maybe none) of the minibatch `gidx` of global columns."""
        return gidx[(gidx >= self.offset) & (gidx < self.offset + self.mine)] - self.offset

    def all_reduce(self, params: list[torch.Tensor], m: dict | None, n_local: torch.Tensor) -> dict:
        """This rank's minibatch gradient (in .grad) and metrics `m` (None: no column here) become the whole
        minibatch's, in one all-reduce: sum_r n_r x_r / sum_r n_r with n_r rank r's valid steps in it (each rank's
        loss is a masked mean over its n_r steps, so this is the masked mean over the union);
        ratio_max_abs_dev: the max over ranks on the first step (the one reported)."""
        n = n_local.to(self.device, torch.float32)
        stats = (torch.stack([m[k] for k in _METRICS]).to(self.device) if m is not None
                 else torch.zeros(len(_METRICS), device=self.device))
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = _allreduce(torch.cat([g.reshape(-1) for g in grads] + [stats, torch.ones(1, device=self.device)]) * n)
        flat = flat[:-1] / flat[-1].clamp(min=1)
        i = 0
        for p in params:
            p.grad = flat[i:i + p.numel()].view_as(p)
            i += p.numel()
        out = dict(zip(_METRICS, flat[i:]))
        dev = m["ratio_max_abs_dev"].to(self.device) if m is not None else torch.zeros((), device=self.device)
        if self.first:
            dev, self.first = _allreduce(dev.clone(), dist.ReduceOp.MAX), False
        out["ratio_max_abs_dev"] = dev
        return out

    def sum(self, x: torch.Tensor) -> float:
        return float(_allreduce(x.to(self.device, torch.float32).reshape(1))[0])


def _no_columns(rollout_steps: int) -> RolloutBatch:
    """The batch of a rank without chunks this update: no env column (it still joins every all-reduce)."""
    z = torch.zeros(rollout_steps, 0)
    return RolloutBatch(obs={}, prev_actions=z.long(), masks=z, actions=z.long(), old_log_probs=z, old_values=z,
                        rewards=z, dones=z.bool(), truncated=z.bool(), bootstrap_value=torch.zeros(0),
                        hidden=torch.zeros(1, 0, 1))


def dp_ppo_update(policy: nn.Module, optimizer: torch.optim.Optimizer, batch: RolloutBatch | None, cfg: PPOConfig,
                  generator: torch.Generator | None = None, amp: bool = False) -> dict[str, float]:
    """One PPO update of this rank's shard (`batch`, or None for no columns) in lockstep with the other ranks of
    the default process group; afterwards every rank holds the weights ppo_update would give on the union batch
    (ranks' columns concatenated in rank order) with the same generator state. Returns the global metrics
    (explained_variance: this rank's shard's). ppo_update itself, with a DataParallel."""
    batch = batch if batch is not None else _no_columns(cfg.rollout_steps)
    dp = DataParallel(batch.num_envs, next(policy.parameters()).device)  # a GPU rank trains on its device
    return ppo_update(policy, optimizer, batch, cfg, generator, amp=amp, dp=dp)


def broadcast_json(obj, src: int = 0):
    """`obj` (rank src's) on every rank, as JSON bytes in a uint8 tensor (torch's broadcast_object_list pickles)."""
    data = json.dumps(obj).encode() if dist.get_rank() == src else b""
    n = torch.tensor([len(data)], dtype=torch.int64)
    dist.broadcast(n, src)
    buf = torch.frombuffer(bytearray(data), dtype=torch.uint8) if data else torch.zeros(int(n), dtype=torch.uint8)
    dist.broadcast(buf, src)
    return json.loads(bytes(buf.tolist()).decode())


def assign(workers: list[str], world: int) -> list[list[str]]:
    """Round-robin over the sorted ids: shard r gets workers r, r + world, ..."""
    ws = sorted(workers)
    return [ws[r::world] for r in range(world)]


def rank0_endpoint(svc) -> str:
    """Where ranks > 0 find rank 0's router: its first listen endpoint (--service.endpoint, or the zenoh file's),
    a wildcard host replaced by MASTER_ADDR (torchrun) or loopback."""
    from nav_common.transport.bus import zenoh_config

    cfg = zenoh_config("router", svc.endpoint, svc.zenoh_config)
    eps = json.loads(cfg.get_json("listen/endpoints"))
    ep = (eps.get("router", []) if isinstance(eps, dict) else eps)[0]
    proto, addr = ep.split("/", 1)
    host, port = addr.rsplit(":", 1)
    if host in ("0.0.0.0", "[::]", "::"):
        host = os.environ.get("MASTER_ADDR", "127.0.0.1")
    return f"{proto}/{host}:{port}"


class RankLearner(Learner):
    """One rank of a data-parallel learner (see the module docstring)."""

    def __init__(self, cfg, svc, episodes, rank: int, world: int):
        self.rank, self.world = rank, world
        # DD-PPO's ranks update synchronously: this learner's gather trains version k only, so policy lag
        # (--service.policy_lag, default 1 for one learner) is turned off here rather than half-supported.
        svc = replace(svc, policy_lag=0)
        if rank > 0:  # a client of rank 0's router; no evaluation, its own output folder
            resume, run_out = svc.resume, svc.out
            svc = replace(svc, connect=svc.connect or rank0_endpoint(svc), zenoh_config=None, eval_every=0,
                          out=os.path.join(svc.out, f"rank{rank}"), resume=False, checkpoint_every=0)
            cfg = replace(cfg, wandb=None)  # one W&B run per training run: rank 0's (its rows are the run's)
        if rank > 0:
            dist.barrier()  # rank 0's router is up (it opened its session first)
        super().__init__(cfg, svc, episodes)
        if rank == 0:
            dist.barrier()
        # One run, one incarnation: workers stamp their chunks with the one in rank 0's weights, and every rank's
        # inbox drops another incarnation's chunks (a rank with its own would drop its whole shard and wait).
        inc = torch.tensor([int(self.incarnation, 16)], dtype=torch.int64, device=next(self.policy.parameters()).device)
        dist.broadcast(inc, src=0)
        self.incarnation = self.inbox.incarnation = f"{int(inc.item()):012x}"
        if rank > 0:
            self.weights_msg = None  # its queryable stays silent: weights come from rank 0 only
            self.serves_spec = False  # and rank 0 alone admits workers (nav_learner.join)
            if resume:  # the same checkpoint as rank 0: weights, Adam moments, counters, RNG
                from pathlib import Path
                own, self.out = self.out, Path(run_out)
                self._resume()
                self.out = own
        with torch.no_grad():  # identical start (seeded anyway; a resumed rank 0 wins)
            for p in self.policy.state_dict().values():
                dist.broadcast(p, 0)

    def publish_weights(self) -> None:
        if self.rank == 0:
            super().publish_weights()

    def publish_metrics(self, row: dict, what: str) -> None:
        if self.rank == 0:
            super().publish_metrics(row, what)

    def save(self):
        return super().save() if self.rank == 0 else None

    def log_row(self, log, row: dict) -> dict:
        if self.rank == 0:
            return super().log_row(log, row)
        self.history.append(row)
        del self.history[:-HISTORY_ROWS]  # as Learner._log: a bounded tail
        return row

    def out_of_budget(self, t_start: float) -> bool:
        flag = torch.tensor([int(self.budget_spent(t_start))])
        return bool(_allreduce(flag, dist.ReduceOp.MAX)[0])  # every rank leaves the loop at the same update

    # ---- Learner.step_ppo's hooks --------------------------------------------------------------------------
    def gather(self) -> Gather:
        """Rank 0 waits for --service.min_workers (Learner.await_workers), assigns the live set to shards and
        broadcasts it; each rank then gathers its shard's version-k chunks with the barrier's loop (its deadline,
        recollect and silent handling)."""
        if self.rank == 0:
            self.await_workers()
        shards = broadcast_json(assign(list(self.live.members), self.world) if self.rank == 0 else None)
        self.inbox.look()
        mine = set(shards[self.rank])
        self.inbox.t_listen = time.time()
        return self.barrier.collect(self.update, mine - self.barrier.silent, shard=mine,
                                    stopping=lambda: self.stopping)

    def agree(self, stopping: bool, chunks: int) -> tuple[bool, int]:
        """One all-reduce: any rank's stop is every rank's (all skip this update together), and the update's
        workers are all ranks' (a rank whose shard sent nothing still takes part)."""
        stop, workers = _allreduce(torch.tensor([int(stopping), chunks], dtype=torch.int64)).tolist()
        self.stopping = self.stopping or stop > 0
        return stop > 0, workers

    def ppo_step(self, batch) -> dict:
        return dp_ppo_update(self.policy, self.optimizer, batch, self.cfg.ppo, self.mb_gen, amp=self.cfg.amp)

    def shard_fields(self, g: Gather) -> dict:
        """This rank's workers (rank 0's shard in log.jsonl): `workers` counts all ranks'."""
        return {"ranks": self.world, "rank_worker_ids": ",".join(sorted(g.chunks))}


# ---- processes ------------------------------------------------------------------------------------------------
def _load(argv: list[str]):
    from nav_common.sim.scenes import SceneLibrary
    from nav_learner.episodes import sample_episodes
    from nav_learner.service_config import parse_args

    cfg, svc = parse_args(argv)
    if cfg.episode_file:
        from nav_common.data.dataset import read_episodes_file
        return cfg, svc, read_episodes_file(cfg.episode_file)
    return cfg, svc, sample_episodes(SceneLibrary(cfg.scene_dir), cfg.scenes, cfg.episodes_per_scene, cfg.seed,
                                     cfg.rules, "train")


def rank_main(rank: int, world: int, argv: list[str], init: str, backend: str | None = None) -> None:
    """One rank: process group (NCCL on GPUs, gloo on CPU), RankLearner, run, leave the group."""
    from nav_common.agent.device import for_rank  # one GPU per rank
    cfg, svc, episodes = _load(argv)
    cfg.device = str(for_rank(cfg.device, rank))
    backend = backend or ("nccl" if cfg.device.startswith("cuda") else "gloo")
    dist.init_process_group(backend, init_method=init, rank=rank, world_size=world, timeout=timedelta(hours=12))
    learner = None
    try:
        learner = RankLearner(cfg, svc, episodes, rank, world)
        signal.signal(signal.SIGTERM, lambda *_: setattr(learner, "stopping", True))
        signal.signal(signal.SIGINT, lambda *_: setattr(learner, "stopping", True))
        learner.run()
    finally:
        dist.destroy_process_group()


def check(cfg, svc) -> None:
    if svc.ranks < 1:
        raise ValueError("--service.ranks must be >= 1")
    if svc.ranks > 1 and cfg.algo != "ppo":
        raise ValueError("--service.ranks > 1 is PPO only (BC trains one learner on a fixed demo set)")


def run_ranks(argv: list[str], ranks: int) -> int:
    """Spawn `ranks` rank processes on this machine (or, under torchrun, be the one rank it started)."""
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ:  # torchrun / SLURM srun set these
        rank_main(int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), argv, "env://")
        return 0
    import torch.multiprocessing as tmp

    from nav_common.transport.bus import free_port
    init = f"tcp://127.0.0.1:{free_port()}"
    ctx = tmp.start_processes(rank_main, args=(ranks, argv, init), nprocs=ranks, join=False, start_method="spawn")

    def forward(signum, frame):  # a SIGTERM to this process reaches every rank: they stop together
        for p in ctx.processes:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    try:
        while not ctx.join(timeout=1.0):
            pass
    except tmp.ProcessRaisedException as e:  # the failing rank's own last line (its error), not a traceback
        lines = [x for x in str(e).splitlines() if x.strip()]
        raise RuntimeError(f"learner rank {e.error_index} failed: {lines[-1].strip()}") from None
    return 0
