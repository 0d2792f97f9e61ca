"""The PPO barrier the learner owns: the gather loop of one policy version, with DD-PPO's preemption, policy lag 1's
held-over chunks and pipeline restart, and the deadline for chunks that never come. Used by the single learner
and, restricted to a shard, by each rank of --ranks (one loop, parameterised). The barrier's per-version rules
are nav_learner.gather (pure); chunks come from nav_learner.inbox; control messages go out through `control`.

Which version update u trains on (want): policy lag L: version u - L, never older than this incarnation's first
weights (start_version) or the version a lag-1 pipeline restarted at, which lag 1 thus trains on twice
(nav_actors.worker reuses first weights once to match, a recollect request the restart version).
"""
from __future__ import annotations

import time
from collections import deque
from typing import Callable

import numpy as np

from nav_learner.gather import Gather
from nav_learner.inbox import Inbox

UNSEEN_S = 15.0  # --ranks: past zenoh's default 10 s lease
FIRST_DEADLINE_S = 60.0  # auto deadline of an incarnation's first version, before any rollout time is known:
#   first rollouts include compilation and scene loading and vary a lot between workers (a rule from the first
#   chunk's time cut slow starters on a loaded machine); its only job there is that a ghost never wedges it


class Barrier:
    def __init__(self, svc, rollout_steps: int, inbox: Inbox, control: Callable[..., None], start_version: int):
        self.svc, self.rollout_steps, self.inbox, self.control = svc, rollout_steps, inbox, control
        self.start_version = start_version  # this incarnation's first weights (policy lag: trained on twice)
        self.ahead: dict[str, object] = {}  # policy lag 1: chunks one version ahead, for the next gather
        self.silent: set[str] = set()  # live, but overdue at the last barrier and silent since: not waited for
        self.recent_collect_s: deque[float] = deque(maxlen=32)  # rollout times: the auto deadline
        self.recollects = 0

    def want(self, u: int) -> int:
        """The version update u + 1 trains on (see the module docstring)."""
        return max(self.start_version, u - self.svc.policy_lag)

    def poll_left(self) -> set[str]:
        left = self.inbox.poll_left()
        self.silent -= left
        return left

    def collect(self, update: int, expected: set[str], shard: set[str] | None = None,
                stopping: Callable[[], bool] = lambda: False) -> Gather:
        """The gather of the version update `update` + 1 trains on (one learner, or one rank of --ranks: `shard` =
        its workers; other shards' chunks are not its business)."""
        want, live = self.want, self.inbox.live
        g = Gather(want(update), expected, self.rollout_steps, self.svc.preempt_frac, self.svc.min_steps_frac,
                   next_version=want(update + 1) if self.svc.policy_lag else None, started=time.monotonic(),
                   timeout_s=self.timeout())
        # which collection of the version this is: lag 1 trains on its start version twice (the worker counts too)
        use = 2 if self.svc.policy_lag and update == self.start_version + 1 else 1
        held, self.ahead = self.ahead, {}
        for w, m in sorted(held.items()):
            self._add(g, w, m)
        if held:
            g.timeout_s = self.timeout()  # (the held chunks' rollout times count)
        # a rank may end with no chunks (its shard empty or gone): the ranks update in lockstep regardless
        done = g.complete if shard is None else lambda: g.expected <= set(g.chunks)
        while not done() and not stopping():
            for w in self.poll_left():
                g.leave(w)
            if shard is not None and time.monotonic() - g.started > UNSEEN_S:
                for w in g.expected - set(g.chunks) - live.members:
                    g.leave(w)  # assigned by rank 0, but gone before this rank saw it join
            if not g.expected and not g.chunks and shard is None:
                if self.ahead and g.next_version != g.version:
                    self._restart_pipeline(g)
                else:  # nobody was there when the version started
                    g.expected |= live.members
            got = self.inbox.recv({want(update), want(update + 1)})
            if got and (shard is None or got[0] in shard):
                self._add(g, *got)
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
        g.expected = set(self.inbox.live.members) - self.silent
        for w, m in sorted(held.items()):
            self._add(g, w, m)
        self.control(g.version, cmd="recollect", workers=sorted(held))
        self.recollects += 1

    def timeout(self) -> float | None:
        """--service.barrier_timeout_s; auto: 10 s + 3x the median rollout time of recent chunks, FIRST_DEADLINE_S
        for an incarnation's first version (with no chunk at all it only asks for the version again: harmless to
        a worker still collecting its first rollout)."""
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

    def _add(self, g: Gather, worker: str, msg) -> None:
        self.silent.discard(worker)
        why = g.add(worker, msg)
        if why in ("ok", "ahead"):  # rollout times: the auto deadline
            self.recent_collect_s.append(float(msg.meta.get("collect_s", 0.0)))
        if why == "ahead":
            if worker in self.ahead:
                self.inbox.dropped["duplicate"] += 1
            self.ahead[worker] = msg
        elif why != "ok":
            self.inbox.dropped[why] += 1

    def drop_held(self) -> int:
        """The run stopped: the held-over chunks are dropped (at_stop); how many."""
        n, self.ahead = len(self.ahead), {}
        self.inbox.dropped["at_stop"] += n
        return n
