"""Zenoh sessions the navfleet way (eclipse-zenoh 1.10): config, reliable publishers, bounded subscribers,
liveliness, a latest-value queryable, explicit close.

Facts this module encodes (measured: docs/service.md, "Zenoh facts"):
- Chunks and weights go BLOCK + RELIABLE: the default DROP loses messages even on loopback.
- Subscribers are bounded: RingChannel(1) where only the newest value matters (weights); the learner's chunks
  go to a callback into its own bounded inbox (nav_learner.inbox): a full FifoChannel blocks zenoh's receive
  thread, starving keep-alives and queries (zenoh #1876, #2709).
- A stalled receiver gets its link closed after `.../congestion_control/block/wait_before_close` (5 s by
  default): we raise it to 60 s, above any learner update, unless the config file sets it.
- Multicast scouting is off unless the config file turns it on: on a shared machine a session must not
  discover another run's router; endpoints are explicit.
- Shared memory is off unless the config file has a `transport/shared_memory` block: a zenoh reader maps each
  sending process's segment (16 MB pool + ~1.3 MB metadata) on first use and never unmaps it, even after
  that process dies (zenoh issues #1700, #2787, open in 1.10), so a learner whose actors are replaced keeps
  growing by ~17 MB per actor it ever heard from. Over TCP a 4 MB chunk costs a few ms.
- Sessions must be opened in the process that uses them (spawn, never fork after open) and closed
  explicitly: Bus.close undeclares everything it declared, then closes the session.
"""
from __future__ import annotations

import json
import re
import socket
import threading
import time
from pathlib import Path
from typing import Callable

import zenoh

DEFAULT_PORT = 7447
WAIT_BEFORE_CLOSE_US = 60_000_000  # 60 s; zenoh's default is 5 s
_ZENOH_DEFAULT_WBC = 5_000_000


class BusError(RuntimeError):
    """A session could not be opened or configured; the message is one line saying what to fix."""


def free_port() -> int:
    """A TCP port free on loopback now (tests and nav-train pick their router port with it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _json5_code(text: str) -> str:
    """json5 text without its // and /* */ comments (a comment naming a setting does not set it); strings that
    contain // (tcp/... endpoints have none; a URL would) are kept whole."""
    return re.sub(r'"(?:\\.|[^"\\])*"|\'(?:\\.|[^\'\\])*\'|//[^\n]*|/\*.*?\*/',
                  lambda m: m.group(0) if m.group(0)[0] in "\"'" else "", text, flags=re.S)


def zenoh_config(mode: str, endpoint: str | None = None, path: str | Path | None = None,
                 user: str | None = None, password: str | None = None,
                 dictionary_file: str | Path | None = None) -> zenoh.Config:
    """A zenoh Config: the json5 file at `path` if given (its settings win), else zenoh's defaults; then
    `mode` unless the file sets one; `endpoint` ("router" listens on it, "client" connects to it) when given
    and the file names no endpoints of its own, and without a file the loopback default port; no multicast scouting unless the file turns it on;
    no shared memory unless the file has a shared_memory block;
    wait_before_close 60 s unless the file changes it; usr/pwd credentials (plus the router's user:password
    dictionary file) when given."""
    if mode not in ("router", "client", "peer"):
        raise BusError(f"zenoh mode {mode!r} must be router, client or peer")
    if path is not None:
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as e:  # zenoh raises ZError with a multi-line message
            raise BusError(f"cannot read zenoh config {path}: {str(e).splitlines()[0][:200]}") from None
    else:
        cfg = zenoh.Config()
    if json.loads(cfg.get_json("mode")) is None:
        cfg.insert_json5("mode", json.dumps(mode))
    mode = json.loads(cfg.get_json("mode"))
    if endpoint is None and path is None:
        endpoint = f"tcp/127.0.0.1:{DEFAULT_PORT}"
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    # A file that names its own endpoints wins over `endpoint` (a CLI default such as --service.endpoint).
    file_sets = path is not None and cfg.get_json(key) != zenoh.Config().get_json(key)
    if endpoint and not file_sets:
        cfg.insert_json5(key, json.dumps([endpoint]))
    if json.loads(cfg.get_json("scouting/multicast/enabled")) is None:
        cfg.insert_json5("scouting/multicast/enabled", "false")
    if path is None or "shared_memory" not in _json5_code(Path(path).read_text()):  # see the module docstring
        cfg.insert_json5("transport/shared_memory/enabled", "false")
    wbc = "transport/link/tx/queue/congestion_control/block/wait_before_close"
    if json.loads(cfg.get_json(wbc)) == _ZENOH_DEFAULT_WBC:
        cfg.insert_json5(wbc, str(WAIT_BEFORE_CLOSE_US))
    if user is not None:
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
    if dictionary_file is not None:
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary_file)))
    return cfg


def _endpoints(cfg: zenoh.Config) -> str:
    mode = json.loads(cfg.get_json("mode"))
    eps = json.loads(cfg.get_json("listen/endpoints" if mode == "router" else "connect/endpoints"))
    if isinstance(eps, dict):  # per-mode form {"router": [...], ...}
        eps = eps.get(mode, [])
    return ", ".join(eps or []) or "(none)"


class Bus:
    """One zenoh session and everything declared on it; close() releases all of it."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._declared: list = []
        self._lock = threading.Lock()
        self.closed = False

    @classmethod
    def open(cls, cfg: zenoh.Config, retry_s: float = 0.0) -> "Bus":
        """Open a session, retrying for up to `retry_s` (a client may start before its router)."""
        deadline = time.monotonic() + retry_s
        while True:
            try:
                return cls(zenoh.open(cfg))
            except zenoh.ZError as e:
                if time.monotonic() >= deadline:
                    mode = json.loads(cfg.get_json("mode"))
                    if mode == "router":
                        why = f"cannot listen on {_endpoints(cfg)} (port in use or bad endpoint?)"
                    else:
                        why = (f"cannot connect to the router at {_endpoints(cfg)}: it is not running, or it "
                               f"refused the credentials (check transport/auth/usrpwd user and password)")
                    raise BusError(f"zenoh {mode}: {why} [{str(e).splitlines()[0][:80]}]") from None
                time.sleep(0.2)

    def _keep(self, obj):
        with self._lock:
            self._declared.append(obj)
        return obj

    # ---- declarations -------------------------------------------------------------------------------------
    def publisher(self, key: str, drop: bool = False) -> zenoh.Publisher:
        """BLOCK + RELIABLE: nothing is dropped; a full queue waits (up to wait_before_close). drop=True for
        best-effort streams (metrics): a slow subscriber loses samples instead of stalling the sender."""
        cc = zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
        return self._keep(self.session.declare_publisher(key, congestion_control=cc,
                                                         reliability=zenoh.Reliability.RELIABLE))

    def fifo(self, key: str, capacity: int = 8) -> zenoh.Subscriber:
        """A bounded FIFO subscriber: the sender blocks when `capacity` samples wait unread."""
        return self._keep(self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity)))

    def subscribe(self, key: str, callback: Callable[[zenoh.Sample], None]) -> zenoh.Subscriber:
        """A callback subscriber: `callback` runs on a zenoh thread for each sample and must not block (it holds
        up that thread's other work: keep-alives, queries); nav_learner.inbox queues into its own bound."""
        return self._keep(self.session.declare_subscriber(key, callback))

    def ring(self, key: str, capacity: int = 1) -> zenoh.Subscriber:
        """Keeps only the newest `capacity` samples (weights: an older version is useless)."""
        return self._keep(self.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity)))

    def serve_latest(self, key: str, latest: Callable[[], bytes | None]) -> zenoh.Queryable:
        """A queryable answering every query on `key` with `latest()` (no reply while it is None)."""
        return self.serve(key, lambda params: latest())

    def serve(self, key: str, answer: Callable[[dict[str, str]], bytes | None]) -> zenoh.Queryable:
        """A queryable answering each query on `key` with `answer(its selector parameters)` (None: no reply).
        `answer` runs on a zenoh thread: it must be quick and thread-safe."""
        def on_query(query: zenoh.Query) -> None:
            try:
                params = dict(kv.split("=", 1) for kv in str(query.parameters).split(";") if "=" in kv)
                payload = answer(params)
                if payload is not None:
                    query.reply(key, payload)
            finally:
                query.drop()
        return self._keep(self.session.declare_queryable(key, on_query))

    def query(self, key: str, timeout: float = 2.0, params: dict[str, str] | None = None) -> bytes | None:
        """The first reply's payload to a query on `key` (with selector `params`: key chunks, no ';' or '='),
        or None when nobody answered in `timeout` s."""
        sel = key + ("?" + ";".join(f"{k}={v}" for k, v in params.items()) if params else "")
        for reply in self.session.get(sel, timeout=timeout):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        return None

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def token(self, key: str) -> zenoh.LivelinessToken:
        return self._keep(self.session.liveliness().declare_token(key))

    def liveliness(self, key_expr: str, capacity: int = 1024) -> zenoh.Subscriber:
        """PUT / DELETE samples for tokens matching key_expr, starting with those alive now (history)."""
        return self._keep(self.session.liveliness().declare_subscriber(
            key_expr, zenoh.handlers.FifoChannel(capacity), history=True))

    def undeclare(self, obj) -> None:
        with self._lock:
            if obj in self._declared:
                self._declared.remove(obj)
        try:
            obj.undeclare()
        except zenoh.ZError:
            pass

    def close(self) -> None:
        """Undeclare in reverse order (tokens go first, so peers see us leave), then close the session."""
        if self.closed:
            return
        self.closed = True
        with self._lock:
            declared, self._declared = self._declared[::-1], []
        for obj in declared:
            try:
                obj.undeclare()
            except Exception:  # best effort: the session close below releases anything left
                pass
        self.session.close()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LiveSet:
    """The ids alive under a liveliness key expression (e.g. nav/<run>/alive/actor/*), kept current by poll()."""

    def __init__(self, bus: Bus, key_expr: str, parse: Callable[[str], str]):
        self.sub, self.parse, self.members = bus.liveliness(key_expr), parse, set()

    def poll(self) -> tuple[set[str], set[str]]:
        """Apply the pending liveliness changes; returns (joined, left) since the last poll."""
        joined, left = set(), set()
        while (s := self.sub.try_recv()) is not None:
            ident = self.parse(str(s.key_expr))
            if s.kind == zenoh.SampleKind.PUT:
                self.members.add(ident)
                joined.add(ident)
                left.discard(ident)
            else:
                self.members.discard(ident)
                left.add(ident)
                joined.discard(ident)
        return joined, left
