"""nav-router: a standalone zenoh router (zenohd's role, in Python: zenohd is not pip-installable).

    nav-router --listen tcp/0.0.0.0:7447                                  # a router actors and learner join
    nav-router --listen tcp/0.0.0.0:7448 --connect tcp/LEARNER_HOST:7447  # a rack router in front of its actors
    nav-router --zenoh-config deploy/zenoh/router.json5                   # everything from the file

The process holds one zenoh session in router mode and routes for everyone connected; it declares nothing.
A config file's own listen/connect endpoints win over the flags (as for every navfleet command); without a file
it listens on tcp/127.0.0.1:7447. SIGINT / SIGTERM close the session and exit 0.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from nav_common.cli import env as envvars
from nav_common.cli.errors import UsageError, run_cli


def router_config(listen: list[str], connect: list[str], path: str | None):
    """The router's zenoh Config: the file's settings, then the flags' endpoints where the file names none."""
    import zenoh

    from nav_common.transport.bus import zenoh_config

    cfg = zenoh_config("router", "", path)  # "": no single default endpoint; set below
    if json.loads(cfg.get_json("mode")) != "router":
        raise UsageError(f"{path}: mode must be \"router\" for nav-router (it is {cfg.get_json('mode')})")
    default = zenoh.Config()
    if path is None or cfg.get_json("listen/endpoints") == default.get_json("listen/endpoints"):
        cfg.insert_json5("listen/endpoints", json.dumps(listen or ["tcp/127.0.0.1:7447"]))
    if connect and (path is None or cfg.get_json("connect/endpoints") == default.get_json("connect/endpoints")):
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="nav-router", description=__doc__.splitlines()[0])
    ap.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                    help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; default tcp/127.0.0.1:7447)")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    help=f"an upstream router to join, e.g. the learner's (repeatable; default ${envvars.CONNECT})")
    ap.add_argument("--zenoh-config", default=envvars.env(envvars.ZENOH_CONFIG), metavar="FILE",
                    help=f"zenoh json5 file (its settings win; default ${envvars.ZENOH_CONFIG})")
    ap.add_argument("--retry-s", type=float, default=0.0, help="keep retrying the listen this long at start")
    return ap


def parse(argv: list[str]) -> argparse.Namespace:
    """The flags, with --connect from NAVFLEET_CONNECT when none is given."""
    args = parser().parse_args(argv)
    args.connect = args.connect or ([envvars.env(envvars.CONNECT)] if envvars.env(envvars.CONNECT) else [])
    return args


def _main(argv: list[str]) -> int:
    args = parse(argv)
    connect = args.connect
    from nav_common.transport.bus import Bus, BusError, _endpoints

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        cfg = router_config(args.listen, connect, args.zenoh_config)
        bus = Bus.open(cfg, retry_s=args.retry_s)
    except BusError as e:
        raise UsageError(str(e)) from None
    try:
        up = json.loads(cfg.get_json("connect/endpoints")) or []
        print(f"nav-router: listening on {_endpoints(cfg)}" + (f", joined {', '.join(up)}" if up else ""),
              flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        bus.close()
    print("nav-router: stopped", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, prog="nav-router")


if __name__ == "__main__":
    sys.exit(main())
