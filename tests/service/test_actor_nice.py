"""nav-actor --nice N: a worker yields the CPU to a learner on the same machine (nav-train gives 5). Read back
from the running worker process's own priority; an out-of-range value is a one-line usage error."""
from __future__ import annotations

import os
import subprocess
import sys
import time

from nav_actors.main import reap, spawn_workers
from nav_actors.worker import WorkerArgs
from nav_common.transport.bus import free_port


def test_spawned_worker_runs_at_the_niceness_it_was_given():
    base = os.getpriority(os.PRIO_PROCESS, 0)
    # no router there: the worker keeps retrying its connection, after it has applied its niceness
    args = WorkerArgs("nicetest", "", 0, f"tcp/127.0.0.1:{free_port()}", connect_timeout=120, nice=3)
    procs = spawn_workers(2, args, prefix="n")
    try:
        deadline = time.monotonic() + 120
        got = []
        while time.monotonic() < deadline:
            got = [os.getpriority(os.PRIO_PROCESS, p.pid) for p in procs if p.is_alive()]
            if len(got) == 2 and all(g == min(base + 3, 19) for g in got):
                break
            time.sleep(0.2)
        assert got == [min(base + 3, 19)] * 2, (base, got)
    finally:
        reap(procs)


def test_nice_out_of_range_is_one_line():
    r = subprocess.run([sys.executable, "-m", "nav_actors.main", "--nice", "20", "--workers", "1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--nice must be in 0..19" in r.stderr and len(r.stderr.strip().splitlines()) == 1
