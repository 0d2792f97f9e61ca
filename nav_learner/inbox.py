"""The learner's inbox: chunks in (received, validated, from live workers only), liveliness, the chunk ledger.

One component the single learner, each rank of --ranks and BC collection all read from:
- Receiving: zenoh's receive threads hand every chunk-key message to a callback that appends to a deque under a
  lock and returns at once. A bounded zenoh FifoChannel blocks zenoh's receive thread when full (zenoh #1876 /
  #2709): on the router-hosting learner that starves keep-alives (workers' leases run out during a long update)
  and queries (late joiners, weights). Past `capacity` messages or `max_bytes` the newest is dropped and counted
  (overflow: a drop by reason in the ledger; the barrier's deadline asks for the version again).
- Validation (nav_common.transport.wire, by reason), the sender named by the key and the header, the incarnation
  the chunk was collected for, and liveliness: a usable chunk from a worker with no token is dropped as unknown.
- The ledger (nav_learner.ledger): the workers' chunks_sent from their metrics rows and each chunk's meta.
"""
from __future__ import annotations

import threading
import time
from collections import Counter, deque
from typing import Callable

from nav_common.transport import keys
from nav_common.transport.bus import Bus, LiveSet
from nav_common.transport.wire import Expect, Rejections
from nav_learner.join import JoinDesk
from nav_learner.ledger import Ledger


class Inbox:
    def __init__(self, bus: Bus, run: str, expect: Expect, incarnation: str, desk: JoinDesk,
                 note: Callable[[str], None], capacity: int = 256, max_bytes: int = 2 << 30):
        self.expect, self.incarnation, self.desk, self.note = expect, incarnation, desk, note
        self.capacity, self.max_bytes = capacity, max_bytes
        self._q: deque[tuple[str, bytes]] = deque()
        self._bytes = 0
        self._lock = threading.Lock()
        self.overflow = 0
        self.rejected, self.dropped = Rejections(), Counter()
        self.metrics_rejected = Rejections()  # (not the ledger's: only chunk-key messages count there)
        self.ledger = Ledger()
        self.chunk_path_s = 0.0  # encode + transport + decode seconds of the chunks of the current update
        self.t_listen = time.time()  # when the current gather started listening
        self.live = LiveSet(bus, keys.all_alive(run, "actor"), lambda k: keys.parse_alive(k)[2])
        self._left: set[str] = set()  # left while recv looked (poll_left hands them on)
        self.worker_metrics = bus.ring(keys.all_metrics(run), 4096)  # the workers' chunks_sent; a ring never blocks
        self.sub = bus.subscribe(keys.chunks(run), self._on_sample)

    # ---- receiving (a zenoh thread) ------------------------------------------------------------------------
    def _on_sample(self, sample) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            if len(self._q) >= self.capacity or self._bytes + len(payload) > self.max_bytes:
                self.overflow += 1
                return
            self._q.append((str(sample.key_expr), payload))
            self._bytes += len(payload)

    def _pop(self) -> tuple[str, bytes] | None:
        with self._lock:
            if not self._q:
                return None
            key, payload = self._q.popleft()
            self._bytes -= len(payload)
            return key, payload

    def __len__(self) -> int:
        return len(self._q)

    # ---- the learner's side ----------------------------------------------------------------------------------
    def recv(self, usable: set[int]):
        """(worker, Message) for the next valid message, None when none waits, False for one that was counted
        (rejected or dropped). `usable`: the versions the caller may use (liveliness is checked for those)."""
        got = self._pop()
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
        if msg is None:
            return False
        if msg.sender != worker:  # a chunk key and its header must name the same worker
            self.rejected["sender"] += 1
            return False
        if msg.kind == "chunk":
            if msg.meta.get("incarnation", self.incarnation) != self.incarnation:
                self.dropped["incarnation"] += 1  # collected for the learner before a restart: not ours
                return False  # (nor in our ledger: the worker counts its chunks per incarnation)
            self.ledger.saw(worker, msg.meta, "sent")
        if msg.version in usable and worker not in self.live.members:
            self.look()  # its token came before the chunk but sits in another queue
            if worker not in self.live.members:
                self.dropped["unknown"] += 1  # usable, but no liveliness token: not our actor (others: stale)
                return False
        if msg.kind == "chunk":
            # The chunk path on the critical path: worker encode + put -> here while this process listened
            # (a chunk that arrived while it evaluated or updated cost nobody a wait), plus decoding.
            sent = float(msg.meta.get("sent_at", time.time()))
            self.chunk_path_s += max(0.0, time.time() - max(sent, self.t_listen)) + time.perf_counter() - t0
        return worker, msg

    def look(self) -> None:
        """Apply pending liveliness changes now; the leaves are handed on by poll_left."""
        self._left |= self.live.poll()[1]

    def poll_left(self) -> set[str]:
        """Apply pending liveliness changes; the workers that left since the last call (recv's looks included).
        Also: frees their ids (the join desk), says pending join refusals, reads the workers' metrics."""
        self.look()
        left, self._left = self._left, set()
        for w in left:
            self.desk.left(w)
        for text in self.desk.pop_refusals():
            self.note(text)
        self.read_worker_metrics()
        return left

    def read_worker_metrics(self) -> None:
        """The actors' metrics rows: their chunks_sent counts, for the ledger."""
        while (s := self.worker_metrics.try_recv()) is not None:
            msg = self.metrics_rejected.decode_or_count(s.payload.to_bytes(), self.expect)
            if (msg is not None and msg.kind == "metrics" and msg.meta.get("row") == "actor"
                    and msg.meta.get("incarnation", self.incarnation) == self.incarnation):
                self.ledger.saw(msg.sender, msg.meta, "chunks_sent")

    def drops(self) -> dict[str, int]:
        """Dropped chunks by reason, inbox overflow included."""
        return {**self.dropped, **({"overflow": self.overflow} if self.overflow else {})}

    def drain(self, seconds: float) -> int:
        """Read whatever still arrives for `seconds` (the run has stopped); how many messages came."""
        n, deadline = 0, time.monotonic() + seconds
        while time.monotonic() < deadline:
            got = self.recv(set())
            if got:
                n += 1
            elif got is None:
                time.sleep(0.005)
        return n

    def close_ledger(self) -> dict:
        """The ledger of this incarnation (another's chunks are counted apart: other_incarnation)."""
        self.read_worker_metrics()
        drops = self.drops()
        other = drops.pop("incarnation", 0)
        return {**self.ledger.summary(drops, self.rejected), "other_incarnation": other}
