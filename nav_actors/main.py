"""nav-actor --workers N: N spawned worker processes (nav_actors.worker), reaped on exit.

With `--config FILE` (nav-train's <out>/run_config.json, a run folder's config.json, any nav-learner --config file)
the run id and the router come from the run's one config: --run is its service.run, --connect its service.connect
(the router the learner joined) else its service.endpoint; flags given beside it win, and it wins over
$NAVFLEET_RUN / $NAVFLEET_CONNECT. The rest of the run's settings (env, camera, policy, seed, T) reach the
workers from the learner at their join, as without a file.

Each worker opens its own zenoh client session (spawn, never fork after zenoh.open), fetches the run spec
from the learner and loops until the learner says stop. SIGINT / SIGTERM go to every worker, which closes
its session (liveliness token undeclared); workers still alive after a grace period are killed.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import sys
import time

from nav_common.cli import env as envvars
from nav_common.agent.device import resolve as resolve_device
from nav_common.cli.errors import UsageError, run_cli
from nav_common.cli.flags import Parser, typed
from nav_common.transport import keys
from nav_common.run_config import load_run_config

# nav_actors.worker (torch, zenoh, the simulator) is imported once the flags are read: --help stays instant.


def spawn_workers(n: int, base, prefix: str = "w", first_index: int = 0) -> list:
    """`n` spawned workers, each with `base` (a WorkerArgs) under its own id."""
    from nav_actors.worker import WorkerArgs, worker_main

    ctx = mp.get_context("spawn")
    procs = []
    for i in range(first_index, first_index + n):
        args = WorkerArgs(**{**base.__dict__, "worker_id": f"{prefix}{i}", "index": i})
        p = ctx.Process(target=worker_main, args=(args,), name=f"nav-actor-{prefix}{i}")
        p.start()
        procs.append(p)
    return procs


def reap(procs: list, grace_s: float = 10.0) -> None:
    """SIGTERM every live worker, wait up to grace_s, then SIGKILL the rest."""
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(5)


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, prog="nav-actor")


def parser() -> argparse.ArgumentParser:
    ap = Parser(prog="nav-actor", description=__doc__.splitlines()[0])
    ap.add_argument("--config", metavar="FILE",
                    help="the run's config file (nav-train's run_config.json, a run's config.json, a nav-learner "
                         "--config file): --run and --connect default to its service.run and its router; flags win")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (each B envs, torch threads 1)")
    # Launch files pass the router by environment (nav_common.cli.env); a flag wins over its variable.
    ap.add_argument("--run", default=envvars.env(envvars.RUN, "navfleet"),
                    help="run id (the learner's --service.run; default $NAVFLEET_RUN or navfleet)")
    ap.add_argument("--connect", default=envvars.env(envvars.CONNECT, "tcp/127.0.0.1:7447"),
                    help="the learner's (or a rack) router endpoint (default $NAVFLEET_CONNECT or tcp/127.0.0.1:7447)")
    ap.add_argument("--zenoh-config", default=envvars.env(envvars.ZENOH_CONFIG),
                    help="zenoh json5 file (its settings win; default $NAVFLEET_ZENOH_CONFIG)")
    ap.add_argument("--user", default=None, help="usr/pwd authentication user")
    ap.add_argument("--password", default=None, help="usr/pwd authentication password (with --user)")
    ap.add_argument("--id-prefix", default="w", help="worker ids are <prefix><index>; unique per run")
    ap.add_argument("--first-index", type=int, default=0, help="index of the first worker (seeds its streams)")
    ap.add_argument("--device", default="cpu", help="the workers' policy: cpu (default) | cuda | cuda:N | auto")
    ap.add_argument("--connect-timeout", type=float, default=60.0, help="seconds to wait for the learner")
    ap.add_argument("--nice", type=int, default=0,
                    help="0-19 added to the workers' niceness: yield the CPU to a learner on the same machine "
                         "(nav-train gives 5; default 0)")
    ap.add_argument("--record-paths", metavar="DIR", default=None,
                    help="PPO: append every ended training episode's path (x, z in cm at every step) to "
                         "DIR/<worker id>.jsonl, once per rollout (nav_common.agent.path_record; off by default)")
    return ap


def _writable_dir(path: str) -> None:
    """--record-paths DIR: made here (not in each worker), a one-line ValueError when it cannot be."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--record-paths {path}: cannot make the folder ({e.strerror or e})") from None
    if not os.access(path, os.W_OK):
        raise ValueError(f"--record-paths {path}: the folder is not writable")


def from_config(args, given: set[str]) -> None:
    """--run and --connect from the run's config file (args.config) where no flag gave them; ValueError for a bad
    file (one line)."""

    rf = load_run_config(args.config)
    rf.take(args, given, {"run": ("service.run", rf.service.run), "connect": rf.router()})


def _main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = parser()
    args = p.parse_args(argv)
    try:
        if args.config:
            from_config(args, typed(p, argv))
        if args.workers < 1:
            raise ValueError("--workers must be >= 1")
        if not 0 <= args.nice <= 19:
            raise ValueError(f"--nice must be in 0..19 (a niceness increment), got {args.nice}")
        keys.check_id(args.run, "--run")
        keys.check_id(f"{args.id_prefix}{args.first_index}", "--id-prefix")
        resolve_device(args.device)  # cuda where torch sees none is one line here, not in each worker
        if args.record_paths is not None:
            _writable_dir(args.record_paths)
    except ValueError as e:
        raise UsageError(str(e)) from None
    from nav_actors.worker import WorkerArgs

    base = WorkerArgs(args.run, "", 0, args.connect, args.zenoh_config, args.user, args.password,
                      args.connect_timeout, device=args.device, record_paths=args.record_paths, nice=args.nice)
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    procs = spawn_workers(args.workers, base, args.id_prefix, args.first_index)
    try:
        while not stop["flag"] and any(p.is_alive() for p in procs):
            time.sleep(0.2)
    finally:
        reap(procs)
    failed = [p for p in procs if p.exitcode not in (0, -signal.SIGTERM)]
    if failed and not stop["flag"]:
        print(f"nav-actor: error: {len(failed)} worker(s) failed ({', '.join(p.name for p in failed)}); see their "
              "messages above", file=sys.stderr)
        return 2 if all(p.exitcode == 2 for p in failed) else 1  # 2: what they said is to be fixed by the user
    return 0


if __name__ == "__main__":
    sys.exit(main())
