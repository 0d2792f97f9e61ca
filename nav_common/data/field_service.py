"""Goal fields on every worker: the learner serves its dataset's field store over zenoh, workers open or fetch it.

A worker must never run fast marching on its hot path when a store exists (at the paper's 8,000 training goals a
per-worker LRU stays cold: ~32 steps/s). So:

  learner   FieldServer(bus, run, dataset_dir): nav/<run>/fields/index answers a JSON index (the dataset's
            absolute path, every DIR/fields file with its size, SHA-256 and per-chunk CRC32, the scene of
            each); nav/<run>/fields/data/<file #>/<chunk #> answers that file's chunk (4 MiB, raw bytes).
  worker    worker_fields(bus, run, scene_ids) -> WorkerFields: the index, then
              - the dataset folder is visible here with the same files (sizes, and the small .npz indexes
                byte-identical by SHA-256): open it in place (memory-mapped, shared by the machine's workers);
              - else each scene's files are fetched chunk by chunk (CRC32 per chunk, retried; SHA-256 per file)
                into a local cache (NAVFLEET_FIELD_CACHE, default ~/.cache/navfleet/fields), keyed by the
                index's digest: a second worker or a restart on this machine fetches nothing;
              - no answer (a learner without a dataset): no store; the env computes, warned once.
            NAVFLEET_FIELDS_FETCH=1 makes a worker fetch even when the folder is visible (benchmarks, tests).
            `fetched` counts the goal fields obtained from the learner, `source` says which case it was.
No pickle: the index is JSON, chunks are raw file bytes.
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

from nav_common.data.fields import FIELDS_DIR, FieldStore, open_field_store
from nav_common.files import sha256_file
from nav_common.errors import DatasetError
from nav_common.transport import keys

FORMAT = "navfleet-field-service/1"
CHUNK = 4 << 20
RETRIES = 3


def _prefix(run: str) -> str:
    return keys.spec(run).rsplit("/", 1)[0] + "/fields"  # nav/<run>/fields (run id checked by keys)


def index_key(run: str) -> str:
    return _prefix(run) + "/index"


def data_key(run: str, file_no: int, chunk_no: int) -> str:
    return f"{_prefix(run)}/data/{int(file_no)}/{int(chunk_no)}"


def build_index(dataset_dir: str | Path, chunk: int = CHUNK) -> dict | None:
    """The service's index of DIR/fields, or None when the dataset has no field store."""
    root = Path(dataset_dir).resolve()
    store = open_field_store(root)  # validates the store (and the dataset's scene files) before serving it
    if store is None:
        return None
    files = []
    for sid, sf in sorted(store.scenes.items()):
        for p in (sf.path.with_suffix(".npz"), sf.path):
            crcs = []
            with open(p, "rb") as f:
                for block in iter(lambda: f.read(chunk), b""):
                    crcs.append(zlib.crc32(block))
            files.append({"name": p.name, "scene_id": sid, "size": p.stat().st_size, "sha256": sha256_file(p),
                          "crc32": crcs, "fields": len(sf.index)})
    return {"format": FORMAT, "dataset": str(root), "chunk": chunk, "files": files}


class FieldServer:
    """The learner's side: two queryables on the learner's bus (closed with it)."""

    def __init__(self, bus, run: str, dataset_dir: str | Path | None, chunk: int = CHUNK):
        self.index = build_index(dataset_dir, chunk) if dataset_dir is not None else None
        self.chunk = chunk
        self.served = 0  # chunks answered
        if self.index is None:
            return
        self.paths = [Path(self.index["dataset"]) / FIELDS_DIR / f["name"] for f in self.index["files"]]
        blob = json.dumps(self.index, sort_keys=True).encode()
        bus.serve_latest(index_key(run), lambda: blob)
        bus._keep(bus.session.declare_queryable(_prefix(run) + "/data/*/*", self._on_query))  # closed with the bus

    def _on_query(self, query) -> None:
        try:
            parts = str(query.key_expr).split("/")
            i, k = int(parts[-2]), int(parts[-1])
            if 0 <= i < len(self.paths) and k >= 0:
                with open(self.paths[i], "rb") as f:
                    f.seek(k * self.chunk)
                    data = f.read(self.chunk)
                if data or k == 0:
                    query.reply(str(query.key_expr), data)
                    self.served += 1
        except (ValueError, OSError):
            pass  # a malformed key or a vanished file: no reply, the client retries and then says so
        finally:
            query.drop()


def dataset_of(dataset: str | None, episode_file: str | None = None) -> Path | None:
    """The dataset folder a learner trains from: --dataset, or the DIR of an episode file DIR/train/train.json.gz
    (nav-train's form) when DIR has a field store."""
    if dataset:
        return Path(dataset)
    if episode_file:
        root = Path(episode_file).resolve().parents[1]
        if (root / FIELDS_DIR).is_dir():
            return root
    return None


def default_cache() -> Path:
    return Path(os.environ.get("NAVFLEET_FIELD_CACHE") or Path.home() / ".cache" / "navfleet" / "fields")


@dataclass
class WorkerFields:
    store: FieldStore | None
    source: str  # "dataset" (opened in place), "fetched" (some files came from the learner), "cache", "none"
    fetched: int = 0  # goal fields fetched from the learner by this process
    root: Path | None = None


def _visible(index: dict) -> bool:
    root = Path(index["dataset"]) / FIELDS_DIR
    for f in index["files"]:
        p = root / f["name"]
        if not p.is_file() or p.stat().st_size != f["size"]:
            return False
        if p.suffix == ".npz" and sha256_file(p) != f["sha256"]:  # small: the index decides which goals are where
            return False
    return True


def _fetch_file(bus, run: str, no: int, f: dict, chunk: int, dest: Path, timeout: float) -> None:
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.part")
    h = hashlib.sha256()
    with open(tmp, "wb") as out:
        for k, crc in enumerate(f["crc32"]):
            for _attempt in range(RETRIES):
                data = bus.query(data_key(run, no, k), timeout=timeout)
                if data is not None and zlib.crc32(data) == crc:
                    break
            else:
                tmp.unlink(missing_ok=True)
                raise DatasetError(f"field service: chunk {k} of {f['name']} did not arrive intact after {RETRIES} "
                                   "tries (is the learner up and its dataset unchanged?)")
            out.write(data)
            h.update(data)
    if h.hexdigest() != f["sha256"] or tmp.stat().st_size != f["size"]:
        tmp.unlink(missing_ok=True)
        raise DatasetError(f"field service: {f['name']} arrived with another checksum; rerun the worker")
    os.replace(tmp, dest)


def worker_fields(bus, run: str, scene_ids=None, cache_dir: str | Path | None = None, timeout: float = 5.0,
                  index_timeout: float = 2.0, in_place: bool = True) -> WorkerFields:
    """The field store this worker should use (see the module doc). `scene_ids`: only these scenes' files
    are fetched (None: all). in_place=False always fetches (a worker whose view of the learner's dataset path
    is other files, e.g. another mount)."""
    raw = bus.query(index_key(run), timeout=index_timeout)
    if raw is None:
        warnings.warn("no field store from the learner (it has no dataset, or an older version): goal fields are "
                      "computed on this worker's hot path (fields_computed counts them)", stacklevel=2)
        return WorkerFields(None, "none")
    index = json.loads(raw)
    if index.get("format") != FORMAT:
        raise DatasetError(f"field service speaks {index.get('format')!r}, this worker {FORMAT!r}: run the same "
                           "navfleet version on learner and workers")
    in_place = in_place and os.environ.get("NAVFLEET_FIELDS_FETCH", "") in ("", "0")
    if in_place and _visible(index):
        return WorkerFields(open_field_store(index["dataset"]), "dataset", root=Path(index["dataset"]))
    digest = hashlib.sha256(json.dumps(index["files"], sort_keys=True).encode()).hexdigest()[:16]
    root = Path(cache_dir or default_cache()) / digest
    (root / FIELDS_DIR).mkdir(parents=True, exist_ok=True)
    wanted = None if scene_ids is None else set(scene_ids)
    fetched = 0
    for no, f in enumerate(index["files"]):
        if wanted is not None and f["scene_id"] not in wanted:
            continue
        dest = root / FIELDS_DIR / f["name"]
        ok = dest.with_name(f".{dest.name}.ok")  # verified once: later opens trust size + marker
        if dest.is_file() and dest.stat().st_size == f["size"] and ok.is_file() and ok.read_text() == f["sha256"]:
            continue
        _fetch_file(bus, run, no, f, index["chunk"], dest, timeout)
        ok.write_text(f["sha256"])
        fetched += f["fields"] if dest.suffix == ".u16" else 0
    store = FieldStore(root) if any((root / FIELDS_DIR).glob("*.npz")) else None
    return WorkerFields(store, "fetched" if fetched else "cache", fetched, root)


def chunk_field_counts(chunks) -> dict:
    """The learner's log row: the workers' counters summed over an update's chunks (untrusted meta: ints only)."""
    ok = lambda v: v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else 0  # noqa: E731
    return {k: sum(ok(m.meta.get(k, 0)) for m in chunks) for k in ("fields_computed", "fields_fetched")}


def fields_counts(env, wf: WorkerFields | None) -> dict:
    """The two counters each worker reports in its metrics rows."""
    return {"fields_computed": int(getattr(env.fields, "computed", 0)) if env is not None else 0,
            "fields_fetched": int(wf.fetched) if wf is not None else 0}

