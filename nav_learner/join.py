"""Who may join the run under which worker id, and the entropy each join gets for its random streams.

Every worker draws its episodes and samples its actions from (run seed, its id, the entropy handed out here at
its join), so two workers never share a stream even when launch files give them the same index on every host
(habitat-lab offsets its seeds by rank for the same reason). An id is a worker's identity on the wire (its
chunk key, its liveliness token, its place in the barrier): a second live process with the same id would have
every second chunk dropped as a duplicate, so it is refused. A join carries a per-process nonce: the holder of
an id re-reading the spec (after the learner restarts) is the same process and is let in again.
"""
from __future__ import annotations

import threading
import time

import numpy as np

CLAIM_S = 30.0  # a claimed id whose token never appeared (the worker died while joining) is free after this


class JoinDesk:
    def __init__(self, seed: int, start_update: int, run: str = ""):
        self.seed, self.start_update, self.run = seed, start_update, run
        self.joins = self.refused = 0
        self.claims: dict[str, tuple[str, float]] = {}  # worker id -> (nonce, when it joined)
        self._lock = threading.Lock()  # join() runs on zenoh's query threads
        self._refusals: list[str] = []  # not yet said (the learner's thread says them: pop_refusals)
        self._said: set[tuple[str, str]] = set()  # a refused worker asks again every second: say it once

    def refusal(self, worker: str) -> str:
        return (f"worker id {worker!r} is already used by another live worker of run {self.run}: give every worker "
                f"a unique id (nav-actor --id-prefix, e.g. the host name)")

    def pop_refusals(self) -> list[str]:
        with self._lock:
            out, self._refusals = self._refusals, []
        return out

    def join(self, worker: str, nonce: str, live: set[str], now: float | None = None) -> int | None:
        """This join's entropy (a 63-bit int), or None: `worker` is held by another live (or joining) process."""
        now = time.monotonic() if now is None else now
        with self._lock:
            held = self.claims.get(worker)
            if held and held[0] != nonce and (worker in live or now - held[1] < CLAIM_S):
                self.refused += 1
                if (worker, nonce) not in self._said:
                    self._said.add((worker, nonce))
                    self._refusals.append(self.refusal(worker))
                return None
            self.claims[worker] = (nonce, now)
            self.joins += 1
            # deterministic per (seed, incarnation's first update, join number): a rerun draws the same streams
            ss = np.random.SeedSequence([self.seed, self.start_update, self.joins])
            return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))

    def left(self, worker: str) -> None:
        """Its token went away: the id is free."""
        with self._lock:
            self.claims.pop(worker, None)
