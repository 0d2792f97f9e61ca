"""The learner's own bounded chunk inbox: zenoh's receive threads hand every chunk here and return at once.

A bounded zenoh FifoChannel blocks zenoh's receive thread when it is full (zenoh #1876 / #2709): on the
router-hosting learner that starves keep-alives (workers' leases run out during a long update) and queries
(late joiners, weights). Here the callback only appends to a deque under a lock; past `capacity` messages or
`max_bytes` the newest is dropped and counted (overflow: the ledger shows it as a drop by reason, and the
barrier's deadline asks for the version again), so receiving never waits for the update.
"""
from __future__ import annotations

import threading
from collections import deque


class Inbox:
    def __init__(self, bus, key: str, capacity: int = 256, max_bytes: int = 2 << 30):
        self.capacity, self.max_bytes = capacity, max_bytes
        self._q: deque[tuple[str, bytes]] = deque()
        self._bytes = 0
        self._lock = threading.Lock()
        self.overflow = 0
        self.sub = bus.subscribe(key, self._on_sample)

    def _on_sample(self, sample) -> None:  # a zenoh thread: never block
        payload = sample.payload.to_bytes()
        with self._lock:
            if len(self._q) >= self.capacity or self._bytes + len(payload) > self.max_bytes:
                self.overflow += 1
                return
            self._q.append((str(sample.key_expr), payload))
            self._bytes += len(payload)

    def try_recv(self) -> tuple[str, bytes] | None:
        """(key, payload) of the oldest message, None when none waits."""
        with self._lock:
            if not self._q:
                return None
            key, payload = self._q.popleft()
            self._bytes -= len(payload)
            return key, payload

    def __len__(self) -> int:
        return len(self._q)
