"""The learner's side of the PPO barrier: chunks in (validated, from live workers only), liveliness, and the
gather loop of one policy version with DD-PPO's preemption, policy lag 1's held-over chunks, and the deadline
(nav_learner.gather has the barrier's rules, pure). A mixin of nav_learner.learner.Learner, which owns the
state it reads: bus subscribers (chunks, live), svc/cfg, ahead, silent, _left, recent_collect_s, recollects.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from nav_common.transport import keys
from nav_learner.gather import Gather

UNSEEN_S = 15.0  # --ranks: past zenoh's default 10 s lease
FIRST_DEADLINE_S = 120.0  # auto deadline before an incarnation has seen any chunk (a first rollout's scene
#                           loading and compilation included)


class Barrier:
    def _recv(self):
        """(worker, Message) for the next valid message, None when none waits; malformed ones are counted."""
        got = self.chunks.try_recv()
        if got is None:
            return None
        key, payload = got
        try:
            worker = keys.worker_of_chunk(key)
        except ValueError:
            self.rejected["key"] += 1
            return False
        t0 = time.perf_counter()
        msg = self.rejected.decode_or_count(payload, self.expect)
        if msg is not None and msg.sender != worker:  # a chunk key and its header must name the same worker
            self.rejected["sender"] += 1
            return False
        if msg is not None and msg.kind == "chunk":
            self.ledger.saw(worker, msg.meta, "sent")
            if msg.meta.get("incarnation", self.incarnation) != self.incarnation:
                self.dropped["incarnation"] += 1  # collected for the learner before a restart: not ours
                return False
        usable = {self.want(self.update), self.want(self.update + 1)} if self.cfg.algo == "ppo" else {self.update}
        if msg is not None and msg.version in usable and worker not in self.live.members:
            self._left |= self.live.poll()[1]  # its token came before the chunk but sits in another queue: look
            if worker not in self.live.members:
                self.dropped["unknown"] += 1  # usable, but no liveliness token: not our actor (others: stale)
                return False
        if msg is not None and msg.kind == "chunk":
            # The chunk path on the critical path: worker encode + put -> here while this process listened
            # (a chunk that arrived while it evaluated or updated cost nobody a wait), plus decoding.
            sent = float(msg.meta.get("sent_at", time.time()))
            self.chunk_path_s += max(0.0, time.time() - max(sent, self.t_listen)) + time.perf_counter() - t0
        return (worker, msg) if msg is not None else False

    def await_workers(self) -> None:
        """Block until --service.min_workers actors are live (the first version also waits <= 120 s for
        --service.start_workers), or the budget ends; past --service.worker_wait_s say once, in the log and on
        the dashboard, what is missing and what to change."""
        first = not self.history and time.monotonic() < self.t_run + 120
        need = max(self.svc.min_workers, self.svc.start_workers if first else 0)
        t0, warned = time.monotonic(), False
        while len(self.live.members) < need and not self._out_of_budget(self.t_run):
            self._left |= self.live.poll()[1]  # kept for poll_left (the barrier, the join desk)
            while self.refusals:
                self.warn(self.refusals.popleft())
            time.sleep(0.01)
            if first and time.monotonic() > self.t_run + 120:
                need = self.svc.min_workers
            if not warned and time.monotonic() - t0 > self.svc.worker_wait_s:
                warned = True
                flag = "--service.min_workers" if need <= self.svc.min_workers else "--service.start_workers"
                self.warn(f"{len(self.live.members)} of {need} actor workers live after {self.svc.worker_wait_s:g} s "
                          f"and the update waits for {flag} {need}: start more (nav-actor --workers N --connect "
                          f"{self.svc.connect or self.svc.endpoint} --run {self.svc.run}) or lower {flag}")

    def read_worker_metrics(self) -> None:
        """The actors' metrics rows: their chunks_sent counts, for the ledger."""
        while (s := self.worker_metrics.try_recv()) is not None:
            msg = self.rejected.decode_or_count(s.payload.to_bytes(), self.expect)
            if msg is not None and msg.kind == "metrics" and msg.meta.get("row") == "actor":
                self.ledger.saw(msg.sender, msg.meta, "chunks_sent")

    def warn(self, text: str) -> None:
        """One line on stderr (learner.log under nav-train) and a note on the dashboard (metrics key)."""
        print(f"nav-learner: warning: {text}", file=sys.stderr, flush=True)
        self.publish_metrics({"text": text}, "note")

    def gather(self) -> Gather:
        self.await_workers()
        self.t_listen = time.time()
        if self._out_of_budget(self.t_run):
            return Gather(self.update, set(), self.cfg.ppo.rollout_steps)  # nothing gathered: step_ppo stops
        return self.collect(set(self.live.members) - self.silent)

    def collect(self, expected: set[str], shard: set[str] | None = None) -> Gather:
        """The gather loop of one version (one learner, or one rank of --ranks: `shard` = its workers; other
        shards' chunks are not its business): preemption, policy lag 1's held-over chunks, the deadline."""
        want = self.want
        g = Gather(want(self.update), expected, self.cfg.ppo.rollout_steps,
                   self.svc.preempt_frac, self.svc.min_steps_frac,
                   next_version=want(self.update + 1) if self.svc.policy_lag else None, started=time.monotonic(),
                   timeout_s=self.barrier_timeout())
        # which collection of the version this is: lag 1 trains on its start version twice (the worker counts too)
        use = 2 if self.svc.policy_lag and self.update == self.start_version + 1 else 1
        auto_deadline = self.svc.barrier_timeout_s == 0 and not self.recent_collect_s
        held, self.ahead = self.ahead, {}
        for w, m in sorted(held.items()):
            self._add(g, w, m)
        g.timeout_s = self.barrier_timeout()  # (the held chunks' rollout times count)
        # a rank may end with no chunks (its shard empty or gone): the ranks update in lockstep regardless
        done = g.complete if shard is None else lambda: g.expected <= set(g.chunks)
        while not done() and not self.stopping:
            for w in self.poll_left():
                g.leave(w)
            if shard is not None and time.monotonic() - g.started > UNSEEN_S:
                for w in g.expected - set(g.chunks) - self.live.members:
                    g.leave(w)  # assigned by rank 0, but gone before this rank saw it join
            if not g.expected and not g.chunks and shard is None:
                if self.ahead and g.next_version != g.version:
                    self._restart_pipeline(g)
                else:  # nobody was there when the version started
                    g.expected |= self.live.members
            got = self._recv()
            if got and (shard is None or got[0] in shard):
                self._add(g, *got)
                if auto_deadline:  # an incarnation's first chunks: the rollout time is known from now on
                    g.timeout_s = self.barrier_timeout()
            elif got is None:
                time.sleep(0.0005)
            if g.should_preempt():
                g.preempted = True
                who = {} if shard is None else {"workers": sorted(shard)}  # per shard: not every rank's workers
                self.control(g.version, cmd="preempt", min_steps=g.min_steps, use=use, **who)
            if late := g.overdue(time.monotonic()):
                self._overdue(g, late)
        return g

    def _restart_pipeline(self, g: Gather) -> None:
        """Lag 1, and version k - 1 cannot come (every worker that owed it has sent k: its chunk was lost): train
        this update on k and the next one on k again, as at a start; the workers that sent k collect it again."""
        self.start_version = g.version = g.next_version  # want(): k for this update and the next
        held, self.ahead = self.ahead, {}
        g.expected = set(self.live.members) - self.silent
        for w, m in sorted(held.items()):
            self._add(g, w, m)
        self.control(g.version, cmd="recollect", workers=sorted(held))
        self.recollects += 1

    def barrier_timeout(self) -> float | None:
        """--service.barrier_timeout_s; auto: 10 s + 3x the median rollout time of recent chunks (this gather's
        own once they come), FIRST_DEADLINE_S before any chunk of the incarnation came (then the deadline only
        asks for the version again: harmless to a worker still collecting its first rollout)."""
        t = self.svc.barrier_timeout_s
        if t != 0:
            return t if t > 0 else None
        return 10.0 + 3.0 * float(np.median(self.recent_collect_s)) if self.recent_collect_s else FIRST_DEADLINE_S

    def _overdue(self, g: Gather, late: set[str]) -> None:
        if g.chunks:  # go on without them; they are not waited for again until they deliver something
            for w in late:
                g.leave(w)
            g.timed_out |= late
            self.silent |= late
        else:  # nothing to train on: a lost chunk, most likely; ask for this version again
            self.control(g.version, cmd="recollect", workers=sorted(late))
            self.recollects += 1
            g.started = time.monotonic()

    def poll_left(self) -> set[str]:
        """Apply pending liveliness changes; the workers that left since the last call (_recv's look included)."""
        left, self._left = self._left | self.live.poll()[1], set()
        self.silent -= left
        for w in left:
            self.desk.left(w)
        self.read_worker_metrics()
        while self.refusals:
            self.warn(self.refusals.popleft())
        return left

    def _add(self, g: Gather, worker: str, msg) -> None:
        self.silent.discard(worker)
        why = g.add(worker, msg)
        if why in ("ok", "ahead"):  # rollout times: the barrier's auto deadline
            self.recent_collect_s.append(float(msg.meta.get("collect_s", 0.0)))
        if why == "ahead":
            if worker in self.ahead:
                self.dropped["duplicate"] += 1
            self.ahead[worker] = msg
        elif why != "ok":
            self.dropped[why] += 1
