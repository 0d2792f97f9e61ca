"""The chunk ledger: every chunk a worker says it sent is used by an update or dropped for a counted reason.

Workers count the chunks they put (`chunks_sent` on their metrics rows, `sent` in each chunk's meta: the count
including that chunk); the learner counts the chunks its updates used, and its drop / rejection counters say
why the others were not. lost = sent - used - dropped - rejected: a chunk that vanished between a worker and an
update (a transport loss, a barrier bug) shows here instead of being invisible. A worker's sent count is the
highest it reported either way: its metrics are best-effort (a dashboard stream), its chunks carry it too.
"""
from __future__ import annotations

import json
from pathlib import Path


def _count(v) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


class Ledger:
    def __init__(self) -> None:
        self.sent: dict[str, int] = {}  # worker -> chunks it says it sent
        self.used = 0

    def saw(self, worker: str, meta: dict, key: str) -> None:
        """A chunk's meta (key "sent") or an actor's metrics row (key "chunks_sent") from `worker`."""
        n = _count(meta.get(key))
        if n is not None and n > self.sent.get(worker, 0):
            self.sent[worker] = n

    def summary(self, dropped: dict[str, int], rejected: dict[str, int]) -> dict:
        sent = sum(self.sent.values())
        d, r = sum(dropped.values()), sum(rejected.values())
        return {"chunks_sent": sent, "chunks_used": self.used, "chunks_dropped": d, "chunks_rejected": r,
                "chunks_lost": sent - self.used - d - r, "dropped": dict(dropped), "rejected": dict(rejected),
                "sent_by_worker": dict(sorted(self.sent.items()))}

    def write(self, path: Path, dropped: dict[str, int], rejected: dict[str, int]) -> dict:
        s = self.summary(dropped, rejected)
        path.write_text(json.dumps(s, indent=1) + "\n")
        return s
