"""Files every process writes or reads the same way: atomic writes, checksums, JSON-lines logs (stdlib only)."""
from __future__ import annotations

import hashlib
import json
import os
import threading
from pathlib import Path


def atomic_write(path: str | Path, data: bytes, durable: bool = True) -> None:
    """temp file in the same folder -> fsync -> os.replace -> fsync of the folder: a reader (the evaluator, a
    concurrent check, a resumed run) sees the old file or the new one, never half of one, even after a power cut
    (`durable`; without it only a crash of this process is covered). The temp file goes when the write fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # ...{pid}.tmp last: a cleaner can tell a dead writer's leftover (checkpoint._remove_orphan_temps)
    tmp = path.with_name(f".{path.name}.t{threading.get_ident()}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    if durable:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks (scene meshes and field stores can be large)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_jsonl(path: str | Path) -> list[dict]:
    """The rows of a JSON-lines log; [] when it does not exist. A torn line (a writer crashed mid-append, or is
    appending right now) and blank lines are skipped, not fatal: the logs are read while they are written."""
    p = Path(path)
    if not p.is_file():
        return []
    out = []
    for text in p.read_text(errors="replace").splitlines():
        if not text.strip():
            continue
        try:
            row = json.loads(text)
        except ValueError:
            continue
        if isinstance(row, dict):
            out.append(row)
    return out
