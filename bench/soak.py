"""Soak: a tiny real run for --minutes with an actor killed (SIGKILL) and a new one started every --kill-every s.

    python bench/soak.py --minutes 60 [--kill-every 120] [--workers 2] [--lease-ms 2000] [--shm | --no-shm] [--out DIR]

nav-learner (the router) runs in a subprocess, workers are spawned processes: one long-lived worker ("w0",
never killed: its RSS is the actor's) plus --workers - 1 rotating ones. Sampled every 2 s: the learner's and
w0's RSS. Last line, JSON: updates; the chunk ledger (nav_learner.ledger, the learner's <out>/ledger.json at
its exit): chunks_sent (the workers' own counts, reported on their metrics and in each chunk), chunks_used (by
updates), chunks_dropped by reason, chunks_lost = sent - used - dropped - rejected (0: no chunk vanished,
killed workers' included); stuck_barriers (gaps between consecutive updates longer than lease + 10 s, i.e. the barrier
waited for someone who was not coming: 0); max_gap_s; kills; rss_growth_learner / rss_growth_actor (RSS at
the end over RSS after the warm-up, the first --warmup share of the run: < 10 %); rss_slope_*_mb_per_h (the
least-squares slope after the warm-up); rejected by reason (the learner's counters); learner_exit (0: it ended cleanly on SIGTERM); shm_maps_learner
(zenoh shared-memory segments mapped in the learner at the end: 0 with navfleet's default, shared memory off;
with --shm each actor that ever sent stays mapped, ~17 MB each: nav_common/transport/bus.py).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

if not __package__:  # run as `python bench/soak.py`: the checkout's packages without an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.faults import Run, lease_config  # noqa: E402
from bench.fuzz import rss_kb  # noqa: E402


def _slope(samples: list[tuple[float, int, int]], col: int) -> float | None:
    """Least-squares RSS slope after the warm-up, MB per hour: linear growth shows here, a warm-up step does not."""
    if len(samples) < 3:
        return None
    t = [s[0] for s in samples]
    y = [s[col] / 1024 for s in samples]
    tm, ym = sum(t) / len(t), sum(y) / len(y)
    return round(3600 * sum((a - tm) * (b - ym) for a, b in zip(t, y)) / sum((a - tm) ** 2 for a in t), 1)


def soak(folder: Path, minutes: float, kill_every: float = 120.0, workers: int = 2, lease_ms: int = 2000,
         warmup: float = 0.2, shm: bool | None = None) -> dict:
    run = Run(folder, "--service.checkpoint_every", "50", zcfg=lease_config(folder, lease_ms, shm))
    rotating, kills, n = [], 0, 0
    samples: list[tuple[float, int, int]] = []
    try:
        w0 = run.worker("w0", 0)
        for _ in range(workers - 1):
            n += 1
            rotating.append(run.worker(f"r{n}", 100 + n))
        run.wait(lambda: len(run.rows()) >= 1, 180, "the first update")
        t0 = time.monotonic()
        next_kill, next_sample = t0 + kill_every, t0
        while time.monotonic() - t0 < 60 * minutes:
            now = time.monotonic()
            if run.learner.poll() is not None or not w0.is_alive():
                break
            if now >= next_sample:
                samples.append((now - t0, rss_kb(run.learner.pid), rss_kb(w0.pid)))
                next_sample += 2.0
            if now >= next_kill and rotating:
                victim = rotating.pop(0)
                os.kill(victim.pid, signal.SIGKILL)
                victim.join(10)
                kills += 1
                n += 1
                rotating.append(run.worker(f"r{n}", 100 + n))
                next_kill += kill_every
            time.sleep(0.2)
        alive = run.learner.poll() is None and w0.is_alive()
        smaps = Path(f"/proc/{run.learner.pid}/maps").read_text() if alive else ""
        shm_maps = len({ln.split()[-1] for ln in smaps.splitlines() if ln.endswith(".zenoh")})
        run.learner.send_signal(signal.SIGTERM)
        code = run.learner.wait(60)
        rows = run.rows()
        ledger_file = run.out / "ledger.json"
        ledger = json.loads(ledger_file.read_text()) if ledger_file.exists() else {}
    finally:
        run.close()
    (folder / "rss.json").write_text(json.dumps({"t_s, learner_kb, actor_kb": samples}))  # the whole curve
    ups = [r["update"] for r in rows]
    t = [r.get("cycle_s", 0.0) for r in rows]  # seconds since the previous update
    base = [s for s in samples if s[0] >= warmup * 60 * minutes] or samples
    return {"minutes": minutes, "updates": len(rows),
            "update_numbers_missing": (max(ups) - min(ups) + 1 - len(set(ups))) if ups else 0,
            "chunks_sent": ledger.get("chunks_sent"), "chunks_used": ledger.get("chunks_used"),
            "chunks_lost": ledger.get("chunks_lost"), "workers_seen": len(ledger.get("sent_by_worker", {})),
            "stuck_barriers": sum(x > lease_ms / 1000 + 10 for x in t[1:]), "max_gap_s": round(max(t[1:] or [0]), 2),
            "kills": kills, "survived": alive, "shm_maps_learner": shm_maps, "shm": shm, "learner_exit": code,
            "rss_learner_kb": [base[0][1], samples[-1][1]] if samples else [],
            "rss_actor_kb": [base[0][2], samples[-1][2]] if samples else [],
            "rss_growth_learner": round(samples[-1][1] / base[0][1] - 1, 4) if samples else None,
            "rss_growth_actor": round(samples[-1][2] / base[0][2] - 1, 4) if samples else None,
            "rss_slope_learner_mb_per_h": _slope(base, 1), "rss_slope_actor_mb_per_h": _slope(base, 2),
            "chunks_dropped": ledger.get("dropped"), "rejected": ledger.get("rejected"),
            "sps_mean": round(sum(r.get("sps", 0) for r in rows) / max(len(rows), 1), 1),
            "load_avg": os.getloadavg()[0]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--kill-every", type=float, default=120.0, help="seconds between actor kills")
    ap.add_argument("--workers", type=int, default=2, help="w0 (never killed) + rotating ones")
    ap.add_argument("--lease-ms", type=int, default=2000)
    ap.add_argument("--warmup", type=float, default=0.2, help="share of the run before the RSS baseline")
    ap.add_argument("--shm", action="store_true", help="zenoh shared memory on (navfleet's default: off)")
    ap.add_argument("--no-shm", action="store_true", help="zenoh shared memory off, written in the config file")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    folder = Path(a.out or tempfile.mkdtemp(prefix="navsoak-"))
    folder.mkdir(parents=True, exist_ok=True)
    shm = True if a.shm else False if a.no_shm else None
    r = soak(folder, a.minutes, a.kill_every, a.workers, a.lease_ms, a.warmup, shm)
    print(json.dumps(r), flush=True)
    return r


if __name__ == "__main__":
    main()
