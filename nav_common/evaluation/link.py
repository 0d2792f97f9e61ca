"""nav-eval's zenoh side (--connect / --zenoh-config): the learner's checkpoint announcements in, eval lines out.

In: nav/<run>/checkpoint carries one message per saved checkpoint (kind "checkpoint", meta {"path", "update",
"env_steps"}; nav_common/transport/messages.py). A thread drains a bounded FIFO subscriber into the watcher's
announcement queue as (update, path) items, so a new checkpoint wakes the watcher at once instead of at its next
folder scan. An announced path that does not exist here (nav-eval on another machine, the run folder mounted
elsewhere) is replaced by the same checkpoint's name under the watched run folder.
Announcements that fail the checks (nav_common.transport.messages.eval_expect) are counted by reason: in every
published eval line (rejected_<reason>) and in one stderr line at exit.
Out: every eval.jsonl line (its scalar fields) on nav/<run>/metrics/eval with row="eval", best effort (a slow
dashboard never stalls the evaluator), which is where nav-train's dashboard reads eval SR per split.
"""
from __future__ import annotations

import os
import queue
import threading
from pathlib import Path
import sys

from nav_common.agent.checkpoint import checkpoint_path
from nav_common.transport import keys
from nav_common.transport.bus import Bus, zenoh_config
from nav_common.transport.messages import eval_expect
from nav_common.transport.wire import Rejections, encode


class EvalLink:
    def __init__(self, run: str, run_dir: str | Path, endpoint: str | None = None, config_path: str | None = None,
                 retry_s: float = 60.0):
        self.run, self.run_dir = keys.check_id(run, "--run"), Path(run_dir)
        self.announcements: queue.Queue = queue.Queue()
        self.rejected = Rejections()
        self.expect = eval_expect(run)  # update == version, path named ckpt-<update>.pt
        self.bus = Bus.open(zenoh_config("client", endpoint, config_path), retry_s=retry_s)
        self.sub = self.bus.fifo(keys.checkpoint(run), capacity=64)
        self.pub = self.bus.publisher(keys.metrics(run, "eval"), drop=True)
        self.bus.token(keys.alive(run, "eval", str(os.getpid())))  # declared after the subscriber: alive = listening
        self.seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, name="nav-eval-announcements", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._stop.is_set():
            s = self.sub.try_recv()
            if s is None:
                self._stop.wait(0.02)
                continue
            msg = self.rejected.decode_or_count(s.payload.to_bytes(), self.expect)
            if msg is None:
                continue
            step, path = int(msg.meta["update"]), Path(str(msg.meta.get("path", "")))
            if not path.is_file():
                path = checkpoint_path(self.run_dir, step)
            self.announcements.put((step, path))

    def publish(self, line: dict) -> None:
        meta = {k: v for k, v in line.items() if isinstance(v, (int, float, str)) and not isinstance(v, bool)}
        self.seq += 1
        meta.update({f"rejected_{k}": v for k, v in self.rejected.items()})  # dropped announcements, by reason
        self.pub.put(encode("metrics", self.run, "eval", int(line.get("step", 0)), self.seq,
                            meta={"row": "eval", "update": int(line.get("step", 0)), **meta}))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.close()
        if self.rejected:  # visible in the log of whoever ran nav-eval
            print(f"nav-eval: rejected {sum(self.rejected.values())} messages on {keys.checkpoint(self.run)}: "
                  + ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())), file=sys.stderr, flush=True)
