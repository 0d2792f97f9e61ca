"""Environment variables the navfleet commands read, for launch files (SLURM, Kubernetes) that pass the router
address by environment. A flag given on the command line always wins over its variable.

    NAVFLEET_CONNECT        router endpoint a client connects to (nav-actor --connect, nav-eval --connect,
                            nav-router --connect: its upstream router; NOT nav-learner, which hosts the
                            router unless --service.connect says otherwise)
    NAVFLEET_ZENOH_CONFIG   zenoh json5 file (--zenoh-config; nav-learner --service.zenoh_config)
    NAVFLEET_RUN            run id (nav-actor --run, nav-eval --run, nav-learner --service.run)
"""
from __future__ import annotations

import os

CONNECT, ZENOH_CONFIG, RUN = "NAVFLEET_CONNECT", "NAVFLEET_ZENOH_CONFIG", "NAVFLEET_RUN"


def env(name: str, default: str | None = None) -> str | None:
    """The variable's value, or `default` when it is unset or empty."""
    return os.environ.get(name) or default
