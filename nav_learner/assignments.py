"""BC collection's episode assignments, with deadlines: which worker owes which episodes, and when to give up.

Pure (no transport, a caller-supplied clock). Each live worker holds at most `window` episodes at a time and is
topped up as it delivers, so one message costs O(window), not a rebuild of the pending list (8,000 episodes in
the paper's BC set). A worker that delivers nothing for the deadline (PPO's auto rule, nav_learner.barrier:
10 s + 3x the median seconds per delivered episode; `first_s` before any came) loses its episodes back to the
front of the queue and gets no new ones until it delivers again: so a hung worker, a lost or rejected
trajectory, or a token with no worker behind it never wedges collection. A late delivery of a reassigned
episode is used if it is still missing, else dropped as a duplicate.
"""
from __future__ import annotations

from collections import deque
from statistics import median


class Assignments:
    def __init__(self, episode_ids: list[str], window: int = 8, timeout_s: float | None = None,
                 first_s: float = 120.0):
        self.todo = set(episode_ids)
        self.queue: deque[str] = deque(episode_ids)  # not owed by anyone (may hold done ids: skipped lazily)
        self.done: set[str] = set()
        self.owed: dict[str, dict[str, None]] = {}  # worker -> its episodes, in assignment order
        self.owner: dict[str, str] = {}  # episode -> the worker it is assigned to now
        self.last: dict[str, float] = {}  # worker -> when it last delivered (or was first assigned)
        self.silent: set[str] = set()  # overdue: nothing new until it delivers again
        self.per_episode: deque[float] = deque(maxlen=64)  # seconds between a worker's deliveries
        self.window, self.timeout_s, self.first_s = window, timeout_s, first_s
        self.reassigned = self.duplicates = 0

    def complete(self) -> bool:
        return len(self.done) == len(self.todo)

    def deadline_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 10.0 + 3.0 * median(self.per_episode) if self.per_episode else self.first_s

    def top_up(self, worker: str, now: float) -> list[str]:
        """New episodes for `worker` (up to its window; none while it is silent); the caller sends them."""
        if worker in self.silent:
            return []
        mine = self.owed.setdefault(worker, {})
        if len(mine) > self.window // 2:
            return []
        new = []
        while self.queue and len(mine) < self.window:
            e = self.queue.popleft()
            if e in self.done or e in self.owner:
                continue
            mine[e] = None
            self.owner[e] = worker
            new.append(e)
        if new and worker not in self.last:
            self.last[worker] = now
        return new

    def deliver(self, worker: str, episode: str, now: float) -> bool:
        """A trajectory for `episode` from `worker`: True when it is used (first one), False: not ours or a duplicate."""
        if episode not in self.todo:
            return False
        if episode in self.done:
            self.duplicates += 1
            return False
        self.done.add(episode)
        owner = self.owner.pop(episode, None)
        if owner is not None:
            self.owed.get(owner, {}).pop(episode, None)
        if worker in self.last:
            self.per_episode.append(max(0.0, now - self.last[worker]))
        self.last[worker] = now
        self.silent.discard(worker)
        return True

    def release(self, worker: str) -> int:
        """`worker` left (or is overdue): its episodes go back to the front of the queue; how many."""
        mine = self.owed.pop(worker, {})
        back = [e for e in mine if e not in self.done]
        for e in back:
            self.owner.pop(e, None)
        self.queue.extendleft(reversed(back))
        self.last.pop(worker, None)
        return len(back)

    def overdue(self, now: float) -> list[str]:
        """Workers owing episodes that delivered nothing for the deadline; their episodes are released and
        they are silent until they deliver again."""
        limit = self.deadline_s()
        late = [w for w, mine in self.owed.items() if mine and now - self.last.get(w, now) > limit]
        for w in late:
            self.reassigned += self.release(w)
            self.silent.add(w)
        return late
