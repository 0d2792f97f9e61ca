"""One actor worker process: B envs + a local policy copy, talking to the learner over zenoh.

PPO loop (DD-PPO's, one rollout per policy version):
    wait for weights(k) (newest on the weights key; a query to the learner's queryable when joining late)
    -> collect T steps with collect_rollout exactly like the local trainer (stopping early when the learner
       says "preempt version k" and >= min_steps are done) -> publish one chunk of version k -> repeat.
Episodes continue across rollouts (state carries over) as in the local trainer. With --record-paths DIR
(WorkerArgs.record_paths) the env is stepped through a PathRecorder (nav_common.agent.path_record: it reads poses
and draws nothing, so the chunks are the same) and every ended episode's path is appended to DIR/<worker id>.jsonl
after each rollout.
Policy lag (the weights' meta "lag", the learner's --service.policy_lag): with lag 1 the worker starts its next
rollout at once with the newest weights it has, as long as the learner will train on that rollout: every
version is collected once, except the learner's first ("start"), which it trains on twice (updates 1 and 2 of
an incarnation), so a worker collects it twice: always, even when version start + 1 has already arrived (taking
it would leave update 2 without this worker's chunk), unless the learner restarted or is past update 2.
Otherwise it waits for newer weights, as with lag 0.

BC: replay the shortest-path expert on the episodes the learner assigns to this worker and publish one
trajectory message per episode: its actions and poses (the learner renders the observations on demand).

Run only as a spawned process (`worker_main`): it opens its own zenoh session, and closes it (tokens
undeclared) on SIGINT/SIGTERM or when the learner says stop.
"""
from __future__ import annotations

import os
import secrets
import signal
import time
import zlib
from dataclasses import dataclass
import sys

import numpy as np
import torch

from nav_common.agent.device import resolve as resolve_device
from nav_common.agent.path_record import PathRecorder
from nav_common.agent.policy import Policy, import_weights
from nav_common.agent.rollout import ActorState, RolloutStorage, collect_rollout
from nav_common.sim.env import PointNavBatchEnv
from nav_common.sim.scenes import SceneLibrary
from nav_common.transport import keys
from nav_common.transport.bus import Bus, BusError, zenoh_config
from nav_common.transport.messages import actor_expect, storage_arrays, weights_from_arrays
from nav_common.transport.runspec import RunSpec, decode_spec, plain_metrics, worker_seeds
from nav_common.transport.wire import Message, Rejections, decode, encode
from nav_common.data.field_service import fields_counts, worker_fields
from nav_common.sim.expert import demonstrate


@dataclass
class WorkerArgs:
    run: str
    worker_id: str
    index: int  # its place on its host (names it); its streams come from its id and the learner's join entropy
    endpoint: str | None = None
    zenoh_config: str | None = None
    user: str | None = None
    password: str | None = None
    connect_timeout: float = 30.0  # keep retrying the router this long at start
    max_versions: int = 0  # exit after this many rollouts (0 = until told to stop)
    step_delay_s: float = 0.0  # sleep before every env step: makes this worker a straggler (tests, benchmarks)
    lose_chunks: tuple[int, ...] = ()  # fault injection: these rollouts (0-based) are collected but never sent
    device: str = "cpu"  # --device of the actor's policy (cuda for GPU simulator nodes)
    record_paths: str | None = None  # PPO: append every ended training episode's path to <this>/<worker id>.jsonl
    nice: int = 0  # added to the worker's niceness at start: on a machine it shares with the learner, the update
    #                is the critical path (nav-train gives 5: bench/e2e.py's sps_distributed +20-35 % on 2 cores)


class _Stop(Exception):
    pass


class _Respec(Exception):
    """Weights from a new learner incarnation (--resume): re-read the run spec before anything else."""


class Worker:
    def __init__(self, args: WorkerArgs, bus: Bus):
        self.args, self.bus, self.stop = args, bus, False
        self.rejections = Rejections()
        self.weights_sub = bus.ring(keys.weights(args.run))
        self.control_sub = bus.fifo(keys.control(args.run), 256)
        self.pub = bus.publisher(keys.chunk(args.run, args.worker_id))
        self.metrics_pub = bus.publisher(keys.metrics(args.run, args.worker_id), drop=True)
        self.incarnation, self.nonce, self.entropy = None, secrets.token_hex(8), 0
        self.spec, self.episodes = self._fetch_spec()
        torch.manual_seed(self.spec.seed)
        self.policy = Policy(self.spec.policy)  # critic present iff the learner's algo is PPO (spec.policy.critic)
        self.policy.to(resolve_device(args.device))  # weights are imported onto it (import_weights)
        self.expect = actor_expect(args.run, self.policy.state_dict())
        self.version, self.seq, self.preempt_at, self.recollect = -1, 0, None, False
        self.preempts: dict[tuple[int, int], int] = {}  # (version, use) -> min_steps, for rollouts not begun
        self.rollouts = 0
        self.sent = 0  # chunks put (and lost_chunks, which count as sent): the learner's ledger
        self.lag, self.start_version, self.uses = 0, -1, 0  # policy lag; rollouts collected with self.version
        self.assigned: list[str] = []
        self.demo_noise = 0.0  # BC: the learner's bc.demo_noise, sent with each assignment
        bus.token(keys.alive(args.run, "actor", args.worker_id))  # last: we are ready when seen alive

    # ---- messages from the learner ----------------------------------------------------------------------
    def _fetch_spec(self) -> tuple[RunSpec, list]:
        """The run spec and this join's entropy, asked for under this worker's id and per-process nonce; a
        refused id (another live worker holds it: nav_learner.join) is asked again until connect_timeout, as a
        restarted worker's old token may still be within its lease."""
        deadline = time.monotonic() + self.args.connect_timeout
        refused = None
        while not self.stop:
            buf = self.bus.query(keys.spec(self.args.run), timeout=1.0,
                                 params={"worker": self.args.worker_id, "nonce": self.nonce})
            if buf is not None:
                msg = decode(buf, actor_expect(self.args.run))
                refused = msg.meta.get("refused")
                if refused is None:
                    self.incarnation = msg.meta.get("incarnation")
                    entropy = msg.meta.get("entropy", 0)
                    self.entropy = entropy if isinstance(entropy, int) and not isinstance(entropy, bool) else 0
                    return decode_spec(msg)
                time.sleep(1.0)
            if time.monotonic() > deadline:
                if refused is not None:
                    raise ValueError(f"the learner refused this worker: {refused}")
                raise TimeoutError(f"no learner answered on {keys.spec(self.args.run)} within "
                                   f"{self.args.connect_timeout:.0f} s (is nav-learner running for this run?)")
        raise _Stop

    def poll_control(self) -> None:
        while (s := self.control_sub.try_recv()) is not None:
            msg = self.rejections.decode_or_count(s.payload.to_bytes(), self.expect)
            if msg is None:
                continue
            cmd = msg.meta.get("cmd")
            if cmd == "stop":
                self.stop = True
            elif cmd == "preempt":
                self._note_preempt(msg)
            elif (cmd == "recollect" and msg.version == self.version
                  and self.args.worker_id in msg.meta.get("workers", [])):
                self.recollect = True  # the learner never got our chunk of this version: collect it again
            elif cmd == "assign" and msg.meta.get("worker") == self.args.worker_id:
                self.assigned += [str(e) for e in msg.meta.get("episodes", [])]
                self.demo_noise = float(msg.meta.get("noise", 0.0))

    def _note_preempt(self, msg: Message) -> None:
        """Level-triggered (habitat's counter, not a one-shot): a preempt names the version and which collection
        of it (`use`: 2 = lag 1's second rollout of the start version) and, from a rank of --ranks, the shard's
        workers; one that comes before this worker loaded that version is kept until its rollout starts."""
        use, ws = msg.meta.get("use", 1), msg.meta.get("workers")
        if not isinstance(use, int) or isinstance(use, bool) or (ws is not None and (
                not isinstance(ws, list) or self.args.worker_id not in ws)):
            return
        if (msg.version, use) > (self.version, self.uses):
            self.preempts[(msg.version, use)] = int(msg.meta.get("min_steps", 1))
        elif (msg.version, use) == (self.version, self.uses):
            self.preempt_at = int(msg.meta.get("min_steps", 1))

    def _fresh(self, msg: Message | None) -> bool:
        """Newer weights than ours, or any weights from a restarted (resumed) learner."""
        if msg is None or msg.kind != "weights":  # a control or spec message put on the weights key
            return False
        inc = msg.meta.get("incarnation")
        return msg.version > self.version or (inc is not None and inc != self.incarnation)

    def may_reuse(self) -> bool:
        """Policy lag 1: the learner's first version of its incarnation is trained on twice (see the docstring)."""
        return self.version >= 0 and self.version == self.start_version and self.uses <= self.lag

    def _moved_on(self, msg: Message) -> bool:
        """The learner restarted, or already trained on the start version twice (its update 2 is done)."""
        return msg.meta.get("incarnation") != self.incarnation or msg.version >= self.start_version + 2

    def next_weights(self, block: bool = True) -> Message | None:
        """Weights newer than self.version: the newest on the ring subscriber, else a query every second;
        block=False returns None at once when none has arrived."""
        last_query = 0.0 if block else time.monotonic()
        while True:
            self.poll_control()
            if self.stop:
                raise _Stop
            if self.recollect and block:
                return None  # collect again with the weights we have
            s = self.weights_sub.try_recv()
            if s is not None:
                msg = self.rejections.decode_or_count(s.payload.to_bytes(), self.expect)
                if self._fresh(msg):
                    return msg
            elif not block:
                return None
            elif time.monotonic() - last_query > 1.0:
                last_query = time.monotonic()
                buf = self.bus.query(keys.weights(self.args.run), timeout=1.0)
                msg = self.rejections.decode_or_count(buf, self.expect) if buf is not None else None
                if self._fresh(msg):
                    return msg
            else:
                time.sleep(0.002)

    def take(self, msg: Message) -> None:
        inc = msg.meta.get("incarnation")
        if inc is not None and self.incarnation is not None and inc != self.incarnation:
            raise _Respec  # a restarted learner: its spec first (run_ppo)
        import_weights(self.policy, weights_from_arrays(msg.arrays))
        self.version, self.incarnation = msg.version, msg.meta.get("incarnation", self.incarnation)
        lag, start = msg.meta.get("lag", 0), msg.meta.get("start", -1)
        ok = lambda v: isinstance(v, int) and not isinstance(v, bool)  # noqa: E731 (meta from the wire)
        self.lag, self.start_version, self.uses = min(max(lag, 0), 1) if ok(lag) else 0, start if ok(start) else -1, 0

    # ---- PPO ---------------------------------------------------------------------------------------------
    def run_ppo(self) -> None:
        """Rollouts until told to stop; a learner restarted (--resume: a new incarnation) is followed by
        re-reading its run spec (it may differ) and rebuilding the envs and the policy from it."""
        while True:
            try:
                return self._ppo()
            except _Respec:
                self.spec, self.episodes = self._fetch_spec()
                self.policy = Policy(self.spec.policy).to(resolve_device(self.args.device))
                self.expect = actor_expect(self.args.run, self.policy.state_dict())
                self.version, self.start_version, self.uses, self.preempts = -1, -1, 0, {}
                self.sent = 0  # the ledger is per incarnation (nav_learner.ledger)

    def _ppo(self) -> None:
        spec, a = self.spec, self.args
        rng, action_seed = worker_seeds(spec.seed, a.worker_id, self.entropy)  # never two workers alike
        eps = self.episodes
        self.fields = worker_fields(self.bus, a.run, {e.scene_id for e in eps})
        self.env = env = PointNavBatchEnv(spec.env, spec.num_envs, lambda b: eps[int(rng.integers(len(eps)))],
                                          SceneLibrary(spec.scene_dir), fields=self.fields.store)
        gen = torch.Generator().manual_seed(action_seed)
        state = storage = None
        # --record-paths: the env seen through a recorder (its poses read, its episode source wrapped, nothing drawn)
        rec = PathRecorder(env, f"{a.record_paths}/{a.worker_id}.jsonl") if a.record_paths else None
        acting = rec or env

        def should_stop(t: int) -> bool:
            if a.step_delay_s:
                time.sleep(a.step_delay_s)
            self.poll_control()
            return self.stop or (self.preempt_at is not None and t >= self.preempt_at)

        while not a.max_versions or self.rollouts < a.max_versions:
            t_wait = time.perf_counter()
            if self.may_reuse():  # collect the start version again, as the learner expects, unless it moved on
                msg = self.next_weights(block=False)
                if msg is not None and not self._moved_on(msg):
                    msg = None  # (version start + 1: its rollout is what the next update after this one wants)
            else:
                msg = self.next_weights()
            if msg is not None:
                self.take(msg)
            self.uses += 1
            wait_s = time.perf_counter() - t_wait  # idle: no weights the learner would train on yet
            if state is None:
                state = ActorState.initial(self.policy, acting.reset())
                storage = RolloutStorage.like(spec.rollout_steps, state.obs, state.hidden)
            self.preempt_at = self.preempts.pop((self.version, self.uses), None)  # came before this rollout began
            self.preempts = {k: v for k, v in self.preempts.items() if k > (self.version, self.uses)}
            t0 = time.perf_counter()
            if rec is not None:
                rec.version = self.version
            state, bootstrap, ended, returns = collect_rollout(self.policy, acting, storage, state, gen, should_stop)
            if self.stop:
                raise _Stop
            if rec is not None:
                rec.flush()  # once per rollout: the episodes that ended in it
            collect_s = time.perf_counter() - t0
            ended = [plain_metrics(m) for m in ended]
            # sent_at: the chunk-path clock; wait_s: this worker idle before the rollout (no usable weights)
            self.sent += 1  # a chunk lost on the way (lose_chunks: a transport loss) must show in the ledger
            meta = {"steps": storage.step, "episodes": ended, "returns": returns, "collect_s": collect_s,
                    "wait_s": wait_s, "rejected": dict(self.rejections), "sent_at": time.time(), "sent": self.sent,
                    "incarnation": self.incarnation,  # the learner drops another incarnation's chunks
                    **fields_counts(env, self.fields)}
            if self.rollouts not in a.lose_chunks:
                self.pub.put(encode("chunk", a.run, a.worker_id, self.version, self.seq,
                                    storage_arrays(storage, bootstrap), meta))
            self.seq += 1
            self.recollect = False  # a request that came during the rollout asked for the chunk just sent
            self.rollouts += 1
            self.publish_metrics(ended, returns, storage.step * spec.num_envs, collect_s)

    def publish_metrics(self, ended: list[dict], returns: list[float], steps: int, collect_s: float) -> None:
        """This worker's rollout on nav/<run>/metrics/<worker>: ended episodes' SR/SPL/return, its SPS."""
        row = {"row": "actor", "worker": self.args.worker_id, "version": self.version, "steps": steps,
               "collect_s": collect_s, "sps": steps / max(collect_s, 1e-9), "episodes": len(ended),
               "rejected": sum(self.rejections.values()), "chunks_sent": self.sent, "incarnation": self.incarnation}
        row.update(fields_counts(getattr(self, "env", None), getattr(self, "fields", None)))
        if ended:
            row.update(success=float(np.mean([e.get("success", 0.0) for e in ended])),
                       spl=float(np.mean([e.get("spl", 0.0) for e in ended])),
                       episode_return=float(np.mean(returns)))
        self.metrics_pub.put(encode("metrics", self.args.run, self.args.worker_id, self.version, self.seq,
                                    meta=row))

    # ---- BC ----------------------------------------------------------------------------------------------
    def run_bc(self) -> None:
        spec, a = self.spec, self.args
        by_id = {e.episode_id: e for e in self.episodes}
        scenes = SceneLibrary(spec.scene_dir)
        self.fields = worker_fields(self.bus, a.run, {e.scene_id for e in self.episodes})  # as the PPO workers
        computed = 0
        while not self.stop:
            self.poll_control()
            if not self.assigned:
                time.sleep(0.01)
                continue
            ep = by_id[self.assigned.pop(0)]
            # noisy demos: seeded by (run seed, episode id), so a demo does not depend on which worker made it
            rng = np.random.default_rng([spec.seed, zlib.crc32(ep.episode_id.encode())])
            # dynamics only, as build_trajectories: the learner renders observations on demand
            demo = demonstrate(ep, scenes, spec.env, render=False, noise=self.demo_noise, rng=rng,
                               fields=self.fields.store)
            computed += demo.fields_computed
            arrays = {"actions": np.asarray(demo.actions, np.int64),
                      "positions": np.asarray(demo.positions, np.float64), "yaws": np.asarray(demo.yaws, np.float64)}
            self.pub.put(encode("trajectory", a.run, a.worker_id, 0, self.seq, arrays,
                                {"episode_id": ep.episode_id, "metrics": plain_metrics(demo.metrics),
                                 "fields_computed": computed, "fields_fetched": int(self.fields.fetched)}))
            self.seq += 1
        raise _Stop


def worker_main(args: WorkerArgs) -> None:
    """Entry point of a spawned worker process; a failure is one line on stderr and exit code 2."""

    torch.set_num_threads(1)
    if args.nice:
        os.nice(args.nice)  # lower priority only (a positive increment needs no privilege)
    try:
        bus = Bus.open(zenoh_config("client", args.endpoint, args.zenoh_config, args.user, args.password),
                       retry_s=args.connect_timeout)
    except BusError as e:
        print(f"nav-actor {args.worker_id}: error: {e}", file=sys.stderr)
        sys.exit(2)
    worker = None

    def on_signal(signum, frame):
        if worker is not None:
            worker.stop = True
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_signal)
    try:
        worker = Worker(args, bus)
        worker.run_ppo() if worker.spec.algo == "ppo" else worker.run_bc()
    except (_Stop, KeyboardInterrupt):
        pass
    except (TimeoutError, ValueError) as e:  # no learner, or a spec this build cannot run
        print(f"nav-actor {args.worker_id}: error: {e}", file=sys.stderr)
        sys.exit(2)
    finally:
        bus.close()
