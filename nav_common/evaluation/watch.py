"""Watch a run for checkpoints: each one handled exactly once, in step order, resumable after a restart.

Two inputs name checkpoints, and whichever comes first wins:
  - the run's checkpoint folder `{run}/checkpoints/ckpt-{update:06d}.pt`, scanned every `poll_s` seconds;
  - an announcement queue of (update, path) items: whoever listens to the learner (a zenoh subscriber) puts
    them there, and an item wakes the watcher at once instead of at the next scan.

Order: the watcher keeps the highest step it has handled (`last`). Each round it takes every known checkpoint
above `last` whose file exists, smallest first; a checkpoint that shows up below `last` (announced late, or
copied in afterwards) is reported and never evaluated, so results are always in step order.

Exactly once across restarts: after `process(step, path)` returns, the step is recorded in a state file in the
run folder (`eval/state-<tag>.json`, written atomically; the tag hashes the evaluation settings, so another split
or seed keeps its own progress). A crash inside `process` leaves the step unrecorded and it is redone on restart;
the results writer makes that redo idempotent (see output.py). A checkpoint that cannot be read
(CheckpointError) is reported, recorded as skipped, and watching goes on.
"""
from __future__ import annotations

import json
import queue
import threading
import time
from pathlib import Path
from typing import Callable

from nav_common.agent.checkpoint import list_checkpoints
from nav_common.errors import CheckpointError
from nav_common.files import atomic_write


class WatchState:
    """{"last": highest handled step, "done": {step: "ok" | "skipped: why"}, "settings": what the tag hashes}."""

    def __init__(self, path: Path, settings: dict | None = None):
        self.path, self.settings = Path(path), settings or {}
        self.last, self.done = -1, {}
        if self.path.is_file():
            try:
                d = json.loads(self.path.read_text())
                self.last, self.done = int(d["last"]), {int(k): str(v) for k, v in d["done"].items()}
            except (ValueError, KeyError, TypeError, AttributeError) as e:
                raise CheckpointError(f"watch state {self.path} is unreadable ({type(e).__name__}): delete it to "
                                      "start over") from None

    def mark(self, step: int, status: str) -> None:
        self.done[step], self.last = status, max(self.last, step)
        body = {"last": self.last, "done": {str(k): v for k, v in sorted(self.done.items())}, "settings": self.settings}
        atomic_write(self.path, (json.dumps(body, indent=1) + "\n").encode())


def watch(run_dir: str | Path, process: Callable[[int, Path], None], *, state_path: str | Path,
          announcements: "queue.Queue | None" = None, poll_s: float = 2.0, stop: threading.Event | None = None,
          idle_exit_s: float | None = None, report: Callable[[str], None] = print, settings: dict | None = None) -> list[int]:
    """Call `process(step, path)` once per checkpoint of the run, in step order, until `stop` is set or nothing new
    came for `idle_exit_s` seconds (None: forever). Returns the steps processed by this call."""
    folder = Path(run_dir) / "checkpoints"
    state = WatchState(Path(state_path), settings)
    stop = stop or threading.Event()
    known: dict[int, Path] = {}
    reported: set[int] = set()
    handled: list[int] = []
    idle_since = time.monotonic()

    def take(item) -> None:
        step, path = item
        known.setdefault(int(step), Path(path))

    while not stop.is_set():
        if announcements is not None:  # drain what arrived while we were busy
            while True:
                try:
                    take(announcements.get_nowait())
                except queue.Empty:
                    break
        for step, path in list_checkpoints(folder):
            known.setdefault(step, path)
        for step in sorted(s for s in known if s <= state.last and s not in state.done and s not in reported):
            reported.add(step)
            report(f"checkpoint {known[step]} (step {step}) came after step {state.last} was evaluated: not evaluated")
        todo = sorted(s for s in known if s > state.last and known[s].is_file())
        for step in todo:
            if stop.is_set():
                break
            try:
                process(step, known[step])
                state.mark(step, "ok")
                handled.append(step)
            except CheckpointError as e:
                report(f"skipped checkpoint {known[step]}: {e}")
                state.mark(step, f"skipped: {e}")
            idle_since = time.monotonic()
        if stop.is_set() or (idle_exit_s is not None and time.monotonic() - idle_since >= idle_exit_s):
            break
        wait = poll_s if idle_exit_s is None else min(poll_s, max(0.0, idle_exit_s - (time.monotonic() - idle_since)))
        if announcements is None:
            stop.wait(wait)
        else:  # in slices, so a stop set meanwhile (SIGTERM) is seen within 0.5 s
            end = time.monotonic() + wait
            while not stop.is_set():
                try:
                    take(announcements.get(timeout=max(1e-3, min(0.5, end - time.monotonic()))))
                    break
                except queue.Empty:
                    if time.monotonic() >= end:
                        break
    return handled
