"""The learner's barrier for one policy version, and chunk -> RolloutBatch assembly. Pure: no transport.

DD-PPO's straggler rule (habitat-lab ppo_trainer / the paper): once >= `preempt_frac` of the workers expected
for version k have delivered, the rest are told to stop after >= `min_steps_frac` of T steps. The expected set
is the live set when the version starts; a worker that leaves (liveliness) is dropped from it, a worker that
joins meanwhile is not waited for (it takes part from the next version) but its chunk is used if it comes.
With policy lag 1 a chunk of the version the NEXT gather wants (`next_version`: version + 1, or version itself
for the learner's first version, which lag 1 trains on twice) is not dropped: add() says "ahead" and the
learner keeps it for the next gather (a fast worker's second rollout of the first version, a joiner's first).
Such a chunk also ends that worker's part in this gather: a worker's chunks arrive in order, so once it has sent
next_version it can never send this version (its chunk was lost, or it joined with newer weights); waiting for it
would stall the barrier until the worker's lease ran out, and forever while it stays alive.
A deadline bounds what liveliness cannot see (a live worker whose chunk was lost, a token that never sends):
past `timeout_s` the barrier goes on with the chunks it has (overdue(): the workers it stops waiting for); with
none at all, the learner asks the missing workers to collect the version again (nav_learner.barrier).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from nav_common.agent.rollout import RolloutBatch
from nav_common.agent.step_schema import STEP_FIELDS
from nav_common.transport.wire import Message


@dataclass
class Gather:
    version: int
    expected: set[str]
    rollout_steps: int  # T
    preempt_frac: float = 0.6
    min_steps_frac: float = 0.25
    chunks: dict[str, Message] = field(default_factory=dict)
    preempted: bool = False
    next_version: int | None = None  # policy lag 1: the next gather's version; its chunks are kept, not dropped
    started: float = 0.0  # time.monotonic() when the barrier opened
    timeout_s: float | None = None  # stop waiting for the missing workers this long after `started` (None: never)
    timed_out: set[str] = field(default_factory=set)  # the workers it stopped waiting for

    @property
    def min_steps(self) -> int:
        return max(1, math.ceil(self.min_steps_frac * self.rollout_steps))

    def add(self, worker: str, msg: Message) -> str:
        """'ok', 'ahead' (for next_version: the caller keeps it for the next gather), or why the chunk is not
        used ('kind' = not a chunk, 'stale' = another version, 'duplicate')."""
        if msg.kind != "chunk":
            return "kind"
        if msg.version == self.version and worker not in self.chunks:
            self.chunks[worker] = msg
            return "ok"
        if msg.version == self.next_version:
            if self.next_version != self.version:  # it has moved on (see the module docstring)
                self.expected.discard(worker)
            return "ahead"
        return "stale" if msg.version != self.version else "duplicate"

    def leave(self, worker: str) -> None:
        self.expected.discard(worker)

    def delivered(self) -> int:
        return len(self.expected & set(self.chunks))

    def should_preempt(self) -> bool:
        n = len(self.expected)
        return (not self.preempted and n > 0 and self.delivered() < n
                and self.delivered() >= self.preempt_frac * n)

    def overdue(self, now: float) -> set[str]:
        """The expected workers still missing once the deadline has passed (empty before it)."""
        if self.timeout_s is None or now - self.started <= self.timeout_s:
            return set()
        return self.expected - set(self.chunks)

    def complete(self) -> bool:
        return bool(self.chunks) and self.expected <= set(self.chunks)


def assemble(chunks: list[Message], rollout_steps: int) -> RolloutBatch:
    """Concatenate chunks along envs, padding shorter (preempted) ones to T' = the longest with valid=False.
    Padding is zeros (finite, as ppo_update requires) after each column's valid prefix."""
    T = max(int(m.arrays["actions"].shape[0]) for m in chunks)
    assert T <= rollout_steps

    def cat(name: str) -> np.ndarray:
        parts = []
        for m in chunks:
            a = m.arrays[name]
            if a.shape[0] < T:
                a = np.concatenate([a, np.zeros((T - a.shape[0], *a.shape[1:]), a.dtype)])
            parts.append(a)
        return np.concatenate(parts, axis=1)

    t = torch.from_numpy
    obs = {name[4:]: t(cat(name)) for name in chunks[0].arrays if name.startswith("obs/")}
    valid = np.concatenate([np.broadcast_to(np.arange(T)[:, None] < m.arrays["actions"].shape[0],
                                            (T, m.arrays["actions"].shape[1]))
                            for m in chunks], axis=1)
    return RolloutBatch(
        obs=obs, **{f.batch: t(cat(f.name)) for f in STEP_FIELDS},  # chunk key -> batch name (step_schema)
        bootstrap_value=t(np.concatenate([m.arrays["bootstrap_value"] for m in chunks])),
        hidden=t(np.concatenate([m.arrays["hidden"] for m in chunks], axis=1)),
        valid=None if valid.all() else t(np.ascontiguousarray(valid)))
