"""The zenoh key space of one run: every key any navfleet process publishes, subscribes or queries.

    nav/<run>/chunk/<worker>          actor -> learner   trajectory chunks (PPO) or expert trajectories (BC)
    nav/<run>/weights                 learner -> actors  weights(version k), put on every update; also a
                                                         queryable on the same key for late joiners
    nav/<run>/spec                    learner queryable  the run spec (configs + training episodes) for actors
    nav/<run>/control                 learner -> actors  preemption ("stop version k after >= m steps"), stop,
                                                         BC episode assignments
    nav/<run>/checkpoint              learner -> eval    "checkpoint <path> at update k" announcements
    nav/<run>/metrics/<source>        anyone -> loggers  small metric dicts
    nav/<run>/alive/<role>/<id>       liveliness tokens  role in ROLES; the learner counts live actors here

A run id and a worker id are single key chunks: letters, digits, '_', '-' and '.', no '/', '*', '$' or '?',
so no id can widen a subscription.
"""
from __future__ import annotations

import re

PREFIX = "nav"
ROLES = ("learner", "actor", "eval")
_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def check_id(value: str, what: str = "id") -> str:
    if not isinstance(value, str) or not _ID.match(value) or value in (".", ".."):
        raise ValueError(f"{what} {value!r} is not a valid key chunk: use 1-64 letters, digits, '_', '-' or '.'")
    return value


def _run(run: str) -> str:
    return f"{PREFIX}/{check_id(run, 'run id')}"


def chunk(run: str, worker: str) -> str:
    return f"{_run(run)}/chunk/{check_id(worker, 'worker id')}"


def chunks(run: str) -> str:
    """Subscription to every worker's chunks."""
    return f"{_run(run)}/chunk/*"


def weights(run: str) -> str:
    return f"{_run(run)}/weights"


def spec(run: str) -> str:
    return f"{_run(run)}/spec"


def control(run: str) -> str:
    return f"{_run(run)}/control"


def checkpoint(run: str) -> str:
    return f"{_run(run)}/checkpoint"


def metrics(run: str, source: str) -> str:
    return f"{_run(run)}/metrics/{check_id(source, 'metrics source')}"


def all_metrics(run: str) -> str:
    return f"{_run(run)}/metrics/*"


def alive(run: str, role: str, ident: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role {role!r} is not one of {', '.join(ROLES)}")
    return f"{_run(run)}/alive/{role}/{check_id(ident, 'process id')}"


def all_alive(run: str, role: str = "*") -> str:
    return f"{_run(run)}/alive/{role}/*"


def parse_alive(key: str) -> tuple[str, str, str]:
    """(run, role, id) of a liveliness key; ValueError for anything else."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[2] != "alive" or parts[3] not in ROLES:
        raise ValueError(f"not a navfleet liveliness key: {key!r}")
    return parts[1], parts[3], parts[4]


def worker_of_chunk(key: str) -> str:
    """The worker id of a chunk key (the last key chunk)."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != PREFIX or parts[2] != "chunk":
        raise ValueError(f"not a navfleet chunk key: {key!r}")
    return parts[3]
