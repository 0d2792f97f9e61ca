"""The nav-train parent's own CPU share while it only watches: the dashboard's poll loop, the old way and now.

    python bench/launcher_idle.py [--seconds 20] [--rate 5] [--live]

A real zenoh router on loopback and a publisher of train rows (`--rate` rows/s on nav/<run>/metrics/learner, as
the learner sends them) in this process's children; the parent measures its own CPU seconds (time.process_time:
all its threads, zenoh's included) over `--seconds` of (a) the old loop (try_recv, sleep 20 ms when empty)
and (b) Dashboard.poll (asleep in a queue get; redraw at most once a second), interleaved in one run. Plain
output (no terminal). Last line, JSON: cpu_share_old, cpu_share_new (of one core), ratio = new / old, rows seen.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def publisher(endpoint: str, run: str, rate: float, stop) -> None:
    from nav_common.transport import keys
    from nav_common.transport.bus import Bus, zenoh_config
    from nav_common.transport.wire import encode

    with Bus.open(zenoh_config("client", endpoint), retry_s=30) as bus:
        pub = bus.publisher(keys.metrics(run, "learner"), drop=True)
        k = 0
        while not stop.is_set():
            k += 1
            pub.put(encode("metrics", run, "learner", k, k, meta={"row": "train", "update": k, "sps": 100.0}))
            time.sleep(1.0 / rate)


def old_loop(bus, run: str, seconds: float, dash=None) -> int:
    """What Dashboard.poll did before: spin on try_recv with 20 ms sleeps; with a live table (a terminal),
    rich's auto-refresh at 2/s plus a re-render after every poll."""
    from rich.live import Live

    from nav_common.transport import keys

    sub = bus.fifo(keys.all_metrics(run), capacity=256)
    live = None
    if dash is not None and dash.live is not None:
        live = Live(dash.render(), console=dash.console, refresh_per_second=2, transient=False)
        live.start()
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        if live is not None:
            live.update(dash.render())
        until = time.monotonic() + 0.5
        while True:
            s = sub.try_recv()
            if s is None:
                if time.monotonic() >= until:
                    break
                time.sleep(0.02)
                continue
            n += 1
    if live is not None:
        live.stop()
    sub.undeclare()
    return n


def new_loop(dash, seconds: float) -> int:
    n0 = len(dash.inbox.queue)
    end = time.monotonic() + seconds
    seen = 0
    while time.monotonic() < end:
        before = dash.train.get("update")
        dash.poll(until=time.monotonic() + 0.5)
        seen += dash.train.get("update") != before
    return seen + n0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=5.0)
    ap.add_argument("--live", action="store_true", help="with the live table, drawn to a terminal-like /dev/null")
    a = ap.parse_args()
    from nav_common.transport.bus import Bus, free_port, zenoh_config
    from nav_learner.dashboard import Dashboard

    endpoint, run = f"tcp/127.0.0.1:{free_port()}", f"idle{os.getpid()}"
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    with Bus.open(zenoh_config("router", endpoint)):
        pub = ctx.Process(target=publisher, args=(endpoint, run, a.rate, stop), daemon=True)
        pub.start()
        try:
            dash = Dashboard(run, endpoint, Path("."), SimpleNamespace(minutes=1, steps=0), live=False)
            dash.console.quiet = True
            if a.live:
                from rich.console import Console
                from rich.live import Live

                dash.console = Console(file=open(os.devnull, "w"), force_terminal=True, width=120)
                dash.live = Live(dash.render(), console=dash.console, auto_refresh=False, transient=False)
                dash.live.start()
            client = Bus.open(zenoh_config("client", endpoint))
            time.sleep(2.0)  # routes settle
            res = {"old": [], "new": []}
            for _ in range(2):  # interleaved: (old, new) twice
                for name in ("old", "new"):
                    c0, w0 = time.process_time(), time.monotonic()
                    if name == "old" and dash.live is not None:
                        dash.live.stop()
                    n = old_loop(client, run, a.seconds / 2, dash) if name == "old" else new_loop(dash, a.seconds / 2)
                    if name == "old" and dash.live is not None:
                        dash.live.start()
                    res[name].append(((time.process_time() - c0) / (time.monotonic() - w0), n))
            client.close()
            dash.close()
        finally:
            stop.set()
            pub.join(10)
    old = sum(x for x, _ in res["old"]) / 2
    new = sum(x for x, _ in res["new"]) / 2
    print(json.dumps({"cpu_share_old": round(old, 4), "cpu_share_new": round(new, 4),
                      "ratio": round(new / old, 3) if old else None, "rows_old": sum(n for _, n in res["old"]),
                      "rows_new": sum(n for _, n in res["new"]), "seconds": a.seconds, "rate": a.rate, "live": a.live,
                      "load": os.getloadavg()[0]}))


if __name__ == "__main__":
    main()
