"""nav-train's live dashboard: a zenoh client reading nav/<run>/metrics/* (learner rows: train, and eval when
the learner evaluates itself; nav-eval's rows on metrics/eval; actor rows: one per rollout), rendered as a rich
table with eval SR per split; plain lines when the output is not a terminal. nav-eval's rows are also read from
<out>/eval.jsonl (read_eval_file): the final checkpoint is evaluated after the learner, which hosts the router,
has exited, so its row only reaches nav-train through the file. A learner's "note" row (e.g. too few live
workers) is shown as a note."""
from __future__ import annotations

import json
import queue
import time
from pathlib import Path
from rich.console import Console
from rich.live import Live
from rich.table import Table

from nav_common.files import read_jsonl
from nav_common.transport import keys
from nav_common.transport.bus import Bus, BusError, zenoh_config
from nav_common.transport.wire import Expect, Rejections


def _f(v, fmt=".3g") -> str:
    return "-" if v is None else (format(v, fmt) if isinstance(v, (int, float)) else str(v))


class Dashboard:
    def __init__(self, run: str, endpoint: str | None, out: Path, args, live: bool = True, connect_s: float = 60.0):
        self.run, self.out, self.args = run, Path(out), args
        self.console = Console()
        self.live = None  # before anything that may note(): a failed connect below notes
        self.train: dict = {}
        self.workers: dict[str, dict] = {}
        self.evals: list[dict] = []
        self.notes: list[str] = []
        self.rejected = Rejections()
        self.expect = Expect(run, {"metrics": None})
        self.t0 = time.monotonic()
        self.last_line = self.last_render = 0.0
        # Samples arrive on zenoh's thread into this queue; poll() sleeps in get(timeout) instead of spinning on
        # try_recv (the launcher shares the cores with the learner). Full: newest rows dropped (metrics only).
        self.inbox: queue.Queue[bytes] = queue.Queue(maxsize=1024)
        self.bus = None
        try:
            if endpoint is not None:  # None: the learner never came up (nav-train reports why)
                self.bus = Bus.open(zenoh_config("client", endpoint), retry_s=connect_s)
                self.bus._keep(self.bus.session.declare_subscriber(keys.all_metrics(run), self._on_sample))
        except BusError as e:  # the run goes on; only the dashboard is blind
            self.note(f"dashboard: {e}")
        if live and self.console.is_terminal:
            self.live = Live(self.render(), console=self.console, auto_refresh=False, transient=False)
            self.live.start()

    def _on_sample(self, sample) -> None:
        try:
            self.inbox.put_nowait(sample.payload.to_bytes())
        except queue.Full:
            pass

    def note(self, text: str) -> None:
        self.notes.append(text)
        if self.live is None:
            self.console.print(f"nav-train: {text}", highlight=False, markup=False, soft_wrap=True)

    def poll(self, until: float) -> None:
        """Handle the rows that arrive until `until` (monotonic), asleep in between; redraw at most once a second."""
        while True:
            left = until - time.monotonic()
            try:
                payload = self.inbox.get(timeout=left) if left > 0 else self.inbox.get_nowait()
            except queue.Empty:
                break
            msg = self.rejected.decode_or_count(payload, self.expect)
            if msg is None:
                continue
            m, what = msg.meta, msg.meta.get("row")
            if what == "train":
                self.train = m
            elif what == "eval":
                self.add_eval(m)
            elif what == "note":
                self.note(f"learner: {m.get('text')}")
            elif what == "actor":
                self.workers[str(m.get("worker"))] = m
        now = time.monotonic()
        if self.live is not None:
            if now - self.last_render >= 1.0:
                self.last_render = now
                self.live.update(self.render(), refresh=True)
        elif self.train and now - self.last_line > 15:
            self.last_line = now
            t = self.train
            self.console.print(f"update {t.get('update')} steps {t.get('env_steps')} sps {_f(t.get('sps'))} "
                               f"workers {t.get('live_workers')} train SR {_f(t.get('success'))}",
                               highlight=False, markup=False, soft_wrap=True)

    def add_eval(self, m: dict) -> None:
        """One nav-eval row (from the bus or eval.jsonl), once; rows kept in step order."""
        key = (m.get("split"), m.get("step"), m.get("checkpoint"), m.get("tag"))
        if key in {(e.get("split"), e.get("step"), e.get("checkpoint"), e.get("tag")) for e in self.evals}:
            return
        self.evals.append(m)
        self.evals.sort(key=lambda e: e.get("step", 0))
        if self.live is None:
            self.console.print(f"eval {m['split']:<13} update {m.get('update', m.get('step', '-')):>4} "
                               f"step {m.get('env_steps', m['step']):>8}: "
                               f"success {m['success']:.3f} spl {m['spl']:.3f} ({m['episodes']} episodes)",
                               highlight=False, markup=False, soft_wrap=True)

    def read_eval_file(self) -> None:
        """nav-eval's rows in <out>/eval.jsonl that the bus did not bring."""
        try:
            lines = (self.out / "eval.jsonl").read_text().splitlines()
        except OSError:
            return
        for x in lines:
            try:
                r = json.loads(x)
            except ValueError:  # a line being written
                continue
            if isinstance(r, dict) and {"split", "step", "success", "spl", "episodes"} <= set(r):
                self.add_eval(r)

    def _eval_cell(self, split: str) -> str:
        rows = [e for e in self.evals if e.get("split") == split]
        if not rows:
            return "-"
        first, last = rows[0], rows[-1]
        best = max(r["success"] for r in rows)
        return f"{last['success']:.2f} (SPL {last['spl']:.2f}; first {first['success']:.2f}, best {best:.2f})"

    def render(self):
        t, a = self.train, self.args
        elapsed = time.monotonic() - self.t0
        budget = []
        if a.minutes:
            budget.append(f"{elapsed / 60:.1f} / {a.minutes:g} min")
        if a.steps:
            budget.append(f"{t.get('env_steps', 0)} / {a.steps} steps")
        tab = Table(title=f"nav-train {self.out}  [{', '.join(budget)}]", show_header=False, expand=False)
        tab.add_column(style="bold")
        tab.add_column()
        drops = {k[8:]: v for k, v in t.items() if k.startswith("dropped_")}
        rejs = {k[9:]: v for k, v in t.items() if k.startswith("rejected_")}
        rows = [
            ("update / env steps", f"{_f(t.get('update'))} / {_f(t.get('env_steps'), 'd')}"),
            ("SPS (cycle: gather + update)", f"{_f(t.get('sps'), '.0f')}  ({_f(t.get('gather_s'))} s + "
                                             f"{_f(t.get('update_s'))} s)"),
            ("live workers / in update", f"{_f(t.get('live_workers'))} / {_f(t.get('workers'))}"),
            ("policy lag (versions)", _f(t.get("policy_lag"))),
            ("chunks dropped", ", ".join(f"{k} {v}" for k, v in drops.items()) or "0"),
            ("messages rejected", ", ".join(f"{k} {v}" for k, v in rejs.items()) or "0"),
            ("losses (policy / value / entropy)", f"{_f(t.get('policy_loss'))} / {_f(t.get('value_loss'))} / "
                                                  f"{_f(t.get('entropy'))}"),
            ("train episodes: SR / SPL / return", f"{_f(t.get('success'))} / {_f(t.get('spl'))} / "
                                                  f"{_f(t.get('episode_return'))}  ({_f(t.get('episodes'))} ended)"),
        ]
        splits = sorted({str(e.get("split")) for e in self.evals}, key=lambda x: (x != "unseen_pairs", x))
        rows += [(f"eval SR {sp}" + (" (held-out)" if sp.startswith("unseen") else ""), self._eval_cell(sp))
                 for sp in splits or ["unseen_pairs"]]
        for w, m in sorted(self.workers.items()):
            rows.append((f"  actor {w}", f"v{m.get('version')}  {_f(m.get('sps'), '.0f')} steps/s  "
                                         f"SR {_f(m.get('success'))}"))
        for k, v in rows + [("note", n) for n in self.notes[-3:]]:
            tab.add_row(k, v)
        return tab

    def summary(self) -> None:
        """The learning curve from eval.jsonl, and where things are."""
        path = self.out / "eval.jsonl"
        rows = read_jsonl(path)  # (nav-eval may be appending a line right now)
        held = [r for r in rows if r["split"] == "unseen_pairs"]
        # every writer's rows: step = update, env_steps = env steps
        curve = "  ".join(f"{r.get('env_steps', r['step'])}:{r['success']:.2f}" for r in held)
        self.console.print(f"held-out success by env step: {curve or '(no evaluation)'}", highlight=False, soft_wrap=True,
                           markup=False)
        self.console.print(f"run folder {self.out}: log.jsonl, eval.jsonl, tb/, checkpoints/, eval/, learner.log, "
                           f"actors.log, evaluator.log", highlight=False, markup=False, soft_wrap=True)

    def close(self) -> None:
        if self.live is not None:
            self.live.update(self.render(), refresh=True)
            self.live.stop()
        if self.bus is not None:
            self.bus.close()
