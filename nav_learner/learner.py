"""nav-learner: the synchronous PPO / BC learner of the distributed service (hosts the zenoh router).

One PPO update (DD-PPO's loop):
    put weights(k) on nav/<run>/weights (and keep them for the queryable late joiners ask)
    -> gather version-k chunks from the live workers (liveliness; nav_learner.barrier), with straggler
       preemption on the control key and a deadline for chunks that never come (--service.barrier_timeout_s)
       -> drop + count other versions and malformed messages -> pad partial columns (valid mask)
    -> ppo_update (nav_learner.ppo, the same pure function as the local trainer) -> k + 1 -> put weights(k+1)
       at once, so workers collect k + 1 while this process logs, checkpoints and evaluates.
--service.policy_lag 1 (the default) overlaps collection with the update: update k + 1 trains on version
k - 1's chunks while the workers collect version k's (see nav_actors.worker); 0 is DD-PPO's synchronous loop.
BC (nav_learner.bc_service): assign the fixed training episodes to the live workers, receive one expert trajectory
per episode as poses and actions (~40 bytes per step; observations rendered per minibatch), then train epochs
over exactly that set.

Every update is logged to <out>/log.jsonl and TensorBoard (<out>/tb) and published on nav/<run>/metrics/learner
(SPS, policy lag, drops and rejections by reason, live workers, losses, episode SR/SPL/return; actors publish
their own rollouts on metrics/<worker>); with --service.eval_every the learner evaluates held-out splits
(nav_learner.periodic_eval: <out>/eval.jsonl; nav-train leaves it off and runs nav-eval instead). Checkpoints go to <out>/checkpoints
every --service.checkpoint_every updates and at exit, are announced on nav/<run>/checkpoint, and --service.resume continues
from the latest one with the same update and env-step counters.
"""
from __future__ import annotations

import json
import os
import sys
import time
import uuid
import zlib
from pathlib import Path

# Before torch loads OpenMP: its default (active) wait policy spins threads at every barrier; on a machine
# whose cores are busy (actor workers, other jobs) a 2-thread ppo_update then ran 10-25x slower than 1 thread.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from nav_common.agent.checkpoint import checkpoint_path, list_checkpoints, load_checkpoint, save_checkpoint
from nav_common.agent.policy import export_weights
from nav_common.config import to_dict
from nav_common.errors import CheckpointError
from nav_common.sim.episode import Episode
from nav_common.transport import keys
from nav_common.transport.bus import Bus, zenoh_config
from nav_common.transport.messages import learner_expect, obs_spec_of, weights_arrays
from nav_common.transport.runspec import RunSpec, encode_spec, refusal, spec_meta
from nav_common.transport.wire import encode
from nav_learner.resume import prune_checkpoints
from nav_learner.barrier import Barrier
from nav_learner.gather import Gather, assemble
from nav_learner.inbox import Inbox
from nav_learner.join import JoinDesk
from nav_learner.policy_init import make_policy, process_settings
from nav_learner.train_log import Logger, episode_stats
from nav_learner.ppo import load_optimizer_state, make_optimizer, ppo_update
from nav_learner.service_config import ServiceConfig, parse_args, parser, save_config  # noqa: F401 (re-exported)
from nav_learner.train_config import TrainConfig
from nav_common.data.field_service import FieldServer, chunk_field_counts, dataset_of
from nav_learner.update_rules import NanGuard, annealed_lr

HISTORY_ROWS = 1000  # rows kept in memory (history, eval_history): log.jsonl / eval.jsonl keep them all


class Learner:
    rank, world = 0, 1  # one learner; a RankLearner (--ranks) sets its own before this __init__ runs

    def __init__(self, cfg: TrainConfig, svc: ServiceConfig, episodes: list[Episode]):
        self.cfg, self.svc, self.episodes = cfg, svc, episodes
        self.out = Path(svc.out)
        self.incarnation = uuid.uuid4().hex[:12]
        self.stopping = False
        process_settings(cfg)
        self.policy = make_policy(cfg, critic=cfg.algo == "ppo")
        ppo_or_bc = cfg.ppo if cfg.algo == "ppo" else cfg.bc
        self.optimizer = make_optimizer(self.policy, ppo_or_bc.lr, ppo_or_bc.adam_eps)
        self.mb_gen = torch.Generator().manual_seed(cfg.seed + 1)
        self.update = self.env_steps = 0
        self.t_cycle = time.perf_counter()
        cam = cfg.env.camera
        self.obs_spec = obs_spec_of((cam.height, cam.width), cam.rgb, cfg.policy.depth_dtype)
        self.spec = RunSpec(svc.run, cfg.algo, cfg.seed, cfg.num_envs, cfg.ppo.rollout_steps, cfg.scene_dir,
                            cfg.env, self.policy.cfg)
        if svc.resume:
            self._resume()
        mode, ep = ("client", svc.connect) if svc.connect else ("router", svc.endpoint)
        self.bus = Bus.open(zenoh_config(mode, ep, svc.zenoh_config, svc.user, svc.password, svc.users_file))
        b, r = self.bus, svc.run
        self.weights_msg: bytes | None = None
        self.desk = JoinDesk(cfg.seed, self.update, r)
        self.serves_spec = True  # False on ranks > 0: rank 0 alone admits workers
        self._spec_meta = spec_meta(self.spec, episodes, self.incarnation)
        b.serve_latest(keys.weights(r), lambda: self.weights_msg)
        # workers' goal fields; one server per run (with --ranks, rank 0's: rank > 0 are clients of its router)
        served = dataset_of(cfg.dataset, cfg.episode_file) if self.rank == 0 else None
        self.field_server = FieldServer(b, r, served)
        self.weights_pub, self.control_pub = b.publisher(keys.weights(r)), b.publisher(keys.control(r))
        self.ckpt_pub = b.publisher(keys.checkpoint(r))
        self.metrics_pub = b.publisher(keys.metrics(r, "learner"), drop=True)  # a slow dashboard never stalls us
        self.expect = learner_expect(r, self.obs_spec, (self.policy.num_recurrent_layers, self.policy.cfg.hidden),
                                     self.policy.cfg.num_actions, cfg.ppo.rollout_steps, 4096, cfg.env.max_steps)
        # chunks in (zenoh's threads never wait for an update), validated, liveliness, the ledger; the barrier
        self.inbox = Inbox(b, r, self.expect, self.incarnation, self.desk, self.warn)
        self.barrier = Barrier(svc, cfg.ppo.rollout_steps, self.inbox, self.control, start_version=self.update)
        b.serve(keys.spec(r), self._answer_join)  # after what its answer reads
        self.nan_guard, self.failed = NanGuard(svc.nan_limit), None
        b.token(keys.alive(r, "learner", "0"))
        self.seq = 0
        self.history: list[dict] = []  # the newest HISTORY_ROWS rows, one per update / epoch, as logged
        self.evaluator = None
        if svc.eval_every and svc.eval_data:
            from nav_learner.periodic_eval import PeriodicEval, load_eval_splits
            self.evaluator = PeriodicEval(load_eval_splits(svc.eval_data, svc.eval_splits, svc.eval_episodes),
                                          cfg.env, cfg.scene_dir, self.out, cfg.eval.num_envs, cfg.eval.seed,
                                          cfg.eval.deterministic)
        self.eval_history: list[dict] = []

    # the inbox's and the barrier's state, as the learner's (its rows, the tests and the dashboard read them)
    live = property(lambda self: self.inbox.live)
    dropped = property(lambda self: self.inbox.dropped)
    rejected = property(lambda self: self.inbox.rejected)
    ledger = property(lambda self: self.inbox.ledger)
    ahead = property(lambda self: self.barrier.ahead)
    start_version = property(lambda self: self.barrier.start_version)

    # ---- checkpoints ---------------------------------------------------------------------------------------
    def save(self) -> Path:
        """The one checkpoint format (nav_common.agent.checkpoint, what nav-eval reads); what only a resumed
        learner needs (optimizer, RNG states, the full run config) goes in `extra`."""
        extra = {"optimizer": self.optimizer.state_dict(), "config": to_dict(self.cfg),
                 "rng": {"torch": torch.get_rng_state(), "minibatch": self.mb_gen.get_state()}}
        path = save_checkpoint(checkpoint_path(self.out, self.update), policy_state=self.policy.state_dict(),
                               policy_config=to_dict(self.policy.cfg), env_config=to_dict(self.cfg.env),
                               algo=self.cfg.algo, update=self.update, env_steps=self.env_steps, extra=extra)
        self.seq += 1
        self.ckpt_pub.put(encode("checkpoint", self.svc.run, "learner", self.update, self.seq,
                                 meta={"path": str(path.resolve()), "update": self.update,
                                       "env_steps": self.env_steps}))
        prune_checkpoints(self.out, self.svc.keep_checkpoints)  # nav_learner/resume.py
        return path

    def _resume(self) -> None:
        """Continue from the newest intact checkpoint: a torn or corrupt newest file (checksum) is reported in
        one line and the one before it is used."""
        found = list_checkpoints(self.out / "checkpoints")
        if not found:
            raise ValueError(f"--service.resume: no checkpoint in {self.out / 'checkpoints'} (drop --service.resume to start fresh)")
        for _, path in reversed(found):
            try:
                ck = load_checkpoint(path)
                self.policy.load_state_dict(ck.policy_state)
                load_optimizer_state(self.optimizer, ck.extra["optimizer"])
                rng = ck.extra["rng"]
            except (CheckpointError, KeyError, RuntimeError, ValueError) as e:
                print(f"nav-learner: warning: --service.resume skips {path.name}: {str(e).splitlines()[0]}", file=sys.stderr,
                      flush=True)
                continue
            self.update, self.env_steps = ck.update, ck.env_steps
            torch.set_rng_state(rng["torch"])
            self.mb_gen.set_state(rng["minibatch"])
            return
        raise ValueError(f"--service.resume: no intact checkpoint in {self.out / 'checkpoints'} (drop --service.resume to start "
                         "fresh)")

    # ---- messages --------------------------------------------------------------------------------------------
    def _answer_join(self, params: dict[str, str]) -> bytes | None:
        """The run spec for a joining worker (a zenoh query thread): with fresh entropy for its streams, or a
        one-line refusal when its id is held by another live process (nav_learner.join)."""
        if not self.serves_spec:
            return None
        worker, nonce = params.get("worker", ""), params.get("nonce", "")
        entropy = self.desk.join(worker, nonce, self.inbox.live.members) if worker else 0
        if entropy is None:  # (said on stderr by the learner's thread: the inbox's poll_left)
            return refusal(self.svc.run, self.desk.refusal(worker))
        return encode_spec(self.spec, None, self.incarnation, entropy, self._spec_meta)

    def publish_weights(self) -> None:
        self.seq += 1
        self.weights_msg = encode("weights", self.svc.run, "learner", self.update, self.seq,
                                  weights_arrays(export_weights(self.policy)),
                                  {"incarnation": self.incarnation, "lag": self.svc.policy_lag,
                                   "start": self.start_version})
        self.weights_pub.put(self.weights_msg)

    def control(self, version: int, **meta) -> None:
        self.seq += 1
        self.control_pub.put(encode("control", self.svc.run, "learner", version, self.seq, meta=meta))

    def publish_metrics(self, row: dict, what: str) -> None:
        meta = {k: v for k, v in row.items() if isinstance(v, (int, float, str)) and not isinstance(v, bool)}
        self.seq += 1
        self.metrics_pub.put(encode("metrics", self.svc.run, "learner", self.update, self.seq,
                                    meta={"row": what, **meta}))

    def out_of_budget(self, t_start: float) -> bool:
        return self.budget_spent(t_start)  # the run loop's test (RankLearner: any rank's answer is all's)

    def budget_spent(self, t_start: float) -> bool:
        """This process's view: stopped (a signal, NaNs), --service.minutes, or the env-step / update budget."""
        c = self.cfg
        if self.stopping or (self.svc.minutes and time.monotonic() - t_start > 60 * self.svc.minutes):
            return True
        if c.algo == "ppo":
            return self.env_steps >= c.total_env_steps if c.total_env_steps > 0 else self.update >= c.num_updates
        return self.update >= c.bc.epochs

    # ---- waiting for workers, and the gather (nav_learner.barrier) --------------------------------------------
    def await_workers(self) -> None:
        """Block until --service.min_workers actors are live (the first version also waits <= 120 s for
        --service.start_workers), or the budget ends; past --service.worker_wait_s say once, in the log and on
        the dashboard, what is missing and what to change."""
        first = not self.history and time.monotonic() < self.t_run + 120
        need = max(self.svc.min_workers, self.svc.start_workers if first else 0)
        t0, warned = time.monotonic(), False
        while len(self.live.members) < need and not self.budget_spent(self.t_run):  # (rank 0 alone waits)
            self.inbox.look()
            for text in self.desk.pop_refusals():
                self.warn(text)
            time.sleep(0.01)
            if first and time.monotonic() > self.t_run + 120:
                need = self.svc.min_workers
            if not warned and time.monotonic() - t0 > self.svc.worker_wait_s:
                warned = True
                flag = "--service.min_workers" if need <= self.svc.min_workers else "--service.start_workers"
                self.warn(f"{len(self.live.members)} of {need} actor workers live after {self.svc.worker_wait_s:g} s "
                          f"and the update waits for {flag} {need}: start more (nav-actor --workers N --connect "
                          f"{self.svc.connect or self.svc.endpoint} --run {self.svc.run}) or lower {flag}")

    def warn(self, text: str) -> None:
        """One line on stderr (learner.log under nav-train) and a note on the dashboard (metrics key)."""
        print(f"nav-learner: warning: {text}", file=sys.stderr, flush=True)
        self.publish_metrics({"text": text}, "note")

    def gather(self) -> Gather:
        self.await_workers()
        self.inbox.t_listen = time.time()
        if self.out_of_budget(self.t_run):
            return Gather(self.update, set(), self.cfg.ppo.rollout_steps)  # nothing gathered: step_ppo stops
        return self.barrier.collect(self.update, set(self.live.members) - self.barrier.silent,
                                    stopping=lambda: self.stopping)

    def anneal(self) -> None:
        if self.cfg.anneal_lr:  # over all workers' env steps (nav_learner.update_rules)
            c = self.cfg
            for grp in self.optimizer.param_groups:
                grp["lr"] = annealed_lr(c.ppo.lr, self.update, self.env_steps, c.num_updates, c.total_env_steps)

    def guard(self, metrics: dict, saved) -> None:
        """Undo a non-finite update (counted); stop after --service.nan_limit in a row, in one line."""
        if not self.nan_guard.check(metrics, self.policy, self.optimizer, saved):
            metrics["nan_skipped"] = 1
            if self.nan_guard.exhausted():
                self.failed = (f"{self.nan_guard.in_a_row} updates in a row had a non-finite loss or weights "
                               f"(each undone): training diverged; lower --ppo.lr or check the rewards")
                print(f"nav-learner: error: {self.failed}", file=sys.stderr, flush=True)
                self.stopping = True

    # ---- PPO (the barrier: nav_learner.barrier) --------------------------------------------------------
    def step_ppo(self) -> dict:
        """Gather version k, update, publish weights(k + 1) at once (workers start collecting k + 1 while this
        process logs, checkpoints and evaluates), return the update's row. Also each --ranks rank's: its hooks."""
        t0 = time.perf_counter()
        self.inbox.chunk_path_s = 0.0
        g = self.gather()
        stop, workers = self.agree(self.stopping, len(g.chunks))
        if stop or not workers:  # stopped, or the budget ended while waiting for workers
            self.dropped["at_stop"] += len(g.chunks)
            return {}
        t1 = time.perf_counter()
        chunks = [g.chunks[w] for w in sorted(g.chunks)]
        batch = assemble(chunks, self.cfg.ppo.rollout_steps) if chunks else None  # None: a rank's empty shard
        self.anneal()
        saved = self.nan_guard.snapshot(self.policy, self.optimizer)
        metrics = self.ppo_step(batch)  # the batch moves to the policy's device inside
        self.guard(metrics, saved)  # (--ranks: the all-reduced gradient, so every rank undoes the same update)
        self.ledger.used += len(chunks)
        lags = [self.update - m.version for m in chunks]  # --service.policy_lag in steady state
        self.update += 1
        self.publish_weights()
        t2 = time.perf_counter()
        steps = int(metrics["num_valid"])  # (--ranks: all ranks' valid steps)
        self.env_steps += steps
        cycle, self.t_cycle = t2 - self.t_cycle, t2
        ended = [e for m in chunks for e in m.meta.get("episodes", [])]
        returns = [r for m in chunks for r in m.meta.get("returns", [])]
        collect = [float(m.meta.get("collect_s", 0.0)) for m in chunks]
        idle = [float(m.meta.get("wait_s", 0.0)) for m in chunks]  # actors waiting for weights before it
        mean = lambda xs: float(np.mean(xs)) if xs else 0.0  # noqa: E731 (a rank's shard may have no chunk)
        return {"update": self.update, "env_steps": self.env_steps, **episode_stats(ended, returns), **metrics,
                "sps": steps / cycle, "cycle_s": cycle, "gather_s": t1 - t0, "update_s": t2 - t1,
                "collect_s": mean(collect), "actor_wait_s": mean(idle),
                "chunk_path_s": self.inbox.chunk_path_s / max(len(chunks), 1), "policy_lag": mean(lags),
                "policy_lag_max": max(lags, default=0), "workers": workers, **self.shard_fields(g),
                # < workers: two workers sent the same actions (shared random streams: nav_learner.join)
                "distinct_chunks": len({zlib.crc32(m.arrays["actions"].tobytes()) for m in chunks}),
                "live_workers": len(self.live.members), "preempted": int(g.preempted),
                "timed_out": len(g.timed_out), "recollects": self.barrier.recollects,
                "partial_chunks": sum(int(m.meta.get("steps", 0)) < self.cfg.ppo.rollout_steps for m in chunks),
                "dropped": sum(self.dropped.values()) + self.inbox.overflow, "inbox_overflow": self.inbox.overflow,
                "rejected": sum(self.rejected.values()),
                "refused_ids": self.desk.refused, "nan_skipped_total": self.nan_guard.skipped,
                "chunks_sent": sum(self.ledger.sent.values()), "chunks_used": self.ledger.used,
                **chunk_field_counts(chunks),
                **{f"dropped_{k}": v for k, v in self.dropped.items()},
                **{f"rejected_{k}": v for k, v in self.rejected.items()}}

    # step_ppo's hooks: a rank of --ranks overrides them (and gather; nav_learner.ranks.RankLearner)
    def agree(self, stopping: bool, chunks: int) -> tuple[bool, int]:
        return stopping, chunks  # after the gather: (stop now, the workers whose chunks this update trains on)

    def ppo_step(self, batch) -> dict:
        return ppo_update(self.policy, self.optimizer, batch, self.cfg.ppo, self.mb_gen, amp=self.cfg.amp)

    def shard_fields(self, g: Gather) -> dict:
        return {"worker_ids": ",".join(sorted(g.chunks))}  # the row's fields that say whose chunks it trained on

    # ---- BC: nav_learner.bc_service -------------------------------------------------------------------------
    def train_bc(self, log: Logger, t_start: float) -> list[dict]:
        from nav_learner.bc_service import train_bc

        return train_bc(self, log, t_start)

    # ---- the loop ----------------------------------------------------------------------------------------------
    def log_row(self, log: Logger, row: dict) -> dict:
        log.log(self.env_steps or self.update, row)
        with open(self.out / "log.jsonl", "a") as f:
            f.write(json.dumps({k: v for k, v in row.items() if isinstance(v, (int, float, str))}) + "\n")
        self.history.append(row)
        del self.history[:-HISTORY_ROWS]  # a row per update for days would grow RSS for ever
        every = self.svc.checkpoint_every
        if every and self.update % every == 0:
            self.save()
        return row

    def evaluate(self, log: Logger) -> None:
        """The periodic evaluation: eval.jsonl, TensorBoard eval_<split>/*, and the metrics key."""
        if self.evaluator is None:
            return
        self.policy.eval()
        for row in self.evaluator.run(self.policy, self.update, self.env_steps):
            log.log(self.env_steps, {k: v for k, v in row.items() if k != "split"}, prefix=f"eval_{row['split']}")
            self.publish_metrics(row, "eval")
            self.eval_history.append(row)
            del self.eval_history[:-HISTORY_ROWS]
        self.policy.train()
        self.last_eval = self.update

    def close_ledger(self, drain_s: float = 0.5) -> dict:
        """The chunks still arriving (in flight when the run stopped) and those held over are dropped as
        at_stop; the workers' last counts read; <out>/ledger.json written (nav_learner.ledger)."""
        self.barrier.drop_held()
        self.dropped["at_stop"] += self.inbox.drain(drain_s)
        led = self.inbox.close_ledger()
        try:
            (self.out / "ledger.json").write_text(json.dumps(led, indent=1) + "\n")
        except OSError as e:  # a full disk: the checkpoint's error is the one to report, not this
            print(f"nav-learner: warning: {self.out / 'ledger.json'} not written ({e.strerror or e})", file=sys.stderr)
        return led

    def run(self) -> list[dict]:
        self.out.mkdir(parents=True, exist_ok=True)
        save_config(self.out / "config.json", self.cfg, self.svc)
        total = self.cfg.updates() if self.cfg.algo == "ppo" else self.cfg.bc.epochs
        log = Logger(TrainConfig(**{**self.cfg.__dict__, "log_dir": str(self.out / "tb")}), total, self.cfg.algo)
        t_start, history, self.last_eval = time.monotonic(), [], -1
        self.t_run = t_start
        try:
            if self.cfg.algo == "bc":
                history = self.train_bc(log, t_start)
            else:
                self.publish_weights()  # version k = self.update (0, or the resumed update)
                if self.update == 0 and self.svc.checkpoint_every:
                    self.save()  # the untrained policy: the start of nav-eval's curve
                self.t_cycle = time.perf_counter()
                self.evaluate(log)  # the starting point of the curve; workers collect meanwhile
            while self.cfg.algo == "ppo" and not self.out_of_budget(t_start):
                row = self.step_ppo()
                if row:
                    self.log_row(log, row)  # kept in self.history (bounded), not in a second list
                    self.publish_metrics(row, "train")
                    if self.svc.eval_every and self.update % self.svc.eval_every == 0:
                        self.evaluate(log)
            if self.svc.stop_actors:  # the budget is spent: free the CPU for the final evaluation
                self.control(self.update, cmd="stop")
            if not self.stopping and self.last_eval != self.update:
                self.evaluate(log)
        finally:
            try:
                try:
                    try:
                        log.close()  # TensorBoard's flush fails on a full disk too: never skip what follows
                    finally:
                        self.save()  # its error (the previous checkpoint is intact) is the one reported
                finally:  # the actors are told even when the last checkpoint failed (a full disk)
                    if self.svc.stop_actors:
                        self.control(self.update, cmd="stop")
                    self.close_ledger()  # (also gives the reliable stop a moment before the session closes)
            finally:
                self.bus.close()
        return history or self.history  # BC: its epochs; PPO: the newest HISTORY_ROWS updates
