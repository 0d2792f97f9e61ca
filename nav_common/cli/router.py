"""nav-router: a standalone zenoh router (zenohd's role, in Python: zenohd is not pip-installable).

    nav-router --listen tcp/0.0.0.0:7447                                  # a router actors and learner join
    nav-router --listen tcp/0.0.0.0:7448 --connect tcp/LEARNER_HOST:7447  # a rack router in front of its actors
    nav-router --zenoh-config deploy/zenoh/router.json5                   # everything from the file

The process holds one zenoh session in router mode and routes for everyone connected; it declares nothing.
--listen / --connect given on the command line replace the file's listen / connect endpoints (an explicit flag is
what the user means; the file's other settings stay); without either, the file's endpoints are used, and without
a file it listens on tcp/127.0.0.1:7447. Every endpoint is checked before the session opens: a malformed one or a
host name that does not resolve (a LEARNER_HOST placeholder left in) is one line and exit 2. SIGINT / SIGTERM
close the session and exit 0.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import socket

from nav_common.cli import env as envvars
from nav_common.cli.errors import UsageError, run_cli
from nav_common.cli.flags import Parser


ENDPOINT_FORM = "<protocol>/<host>:<port>, e.g. tcp/0.0.0.0:7447"
IP_PROTOCOLS = ("tcp", "tls", "udp", "quic", "ws")


def check_endpoint(ep: str, what: str, resolve: bool) -> None:
    """UsageError (one line) for an endpoint zenoh would reject, or (resolve) whose host does not resolve."""

    proto, sep, addr = ep.partition("/")
    if not sep or not proto or not addr:
        raise UsageError(f"{what} {ep!r} is not an endpoint: use {ENDPOINT_FORM}")
    if proto not in IP_PROTOCOLS:
        return  # unixsock-stream/..., serial/...: zenoh checks them
    host, colon, port = addr.split("?")[0].split("#")[0].rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise UsageError(f"{what} {ep!r} needs a host and a port: use {ENDPOINT_FORM}")
    if resolve:
        try:
            socket.getaddrinfo(host.strip("[]"), int(port))
        except (socket.gaierror, UnicodeError):
            raise UsageError(f"{what} {ep}: host {host} does not resolve (a placeholder left in? put the router's "
                             "address)") from None


def _file_endpoints(cfg, key: str) -> list[str]:
    eps = json.loads(cfg.get_json(key)) or []
    return eps.get("router", []) if isinstance(eps, dict) else list(eps)


def router_config(listen: list[str], connect: list[str], path: str | None, resolve: bool = True):
    """The router's zenoh Config: the file's settings, with the flags' endpoints replacing the file's where given
    (listen defaults to tcp/127.0.0.1:7447 when neither names one). Every endpoint is checked first."""
    import zenoh

    from nav_common.transport.bus import zenoh_config

    for ep in listen:
        check_endpoint(ep, "--listen", resolve=False)  # 0.0.0.0 / a local address: binding says the rest
    for ep in connect:
        check_endpoint(ep, "--connect", resolve)
    cfg = zenoh_config("router", "", path)  # "": no single default endpoint; set below
    if json.loads(cfg.get_json("mode")) != "router":
        raise UsageError(f"{path}: mode must be \"router\" for nav-router (it is {cfg.get_json('mode')})")
    default = zenoh.Config()
    file_listen = path is not None and cfg.get_json("listen/endpoints") != default.get_json("listen/endpoints")
    if listen or not file_listen:
        cfg.insert_json5("listen/endpoints", json.dumps(listen or ["tcp/127.0.0.1:7447"]))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    else:
        for ep in _file_endpoints(cfg, "connect/endpoints"):
            check_endpoint(ep, f"{path}: connect endpoint (--connect replaces it)", resolve)
    return cfg


def parser() -> argparse.ArgumentParser:
    ap = Parser(prog="nav-router", description=__doc__.splitlines()[0])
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
    except UsageError:
        raise
    except Exception as e:  # zenoh's own config errors (ZError, multi-line): what zenoh said, first line
        raise UsageError(f"zenoh refused the configuration: {str(e).splitlines()[0][:200]}") from None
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
