"""The learner's field service over a real zenoh router on loopback: a worker process fetches a dataset's goal
fields chunk by chunk (checksummed) into its local cache, reuses the cache, refetches a damaged file, opens a
visible dataset in place, and without a service computes (warned)."""
from __future__ import annotations

import multiprocessing as mp
import warnings
from pathlib import Path

import numpy as np
import pytest

from nav_common.transport.bus import Bus, free_port, zenoh_config

RUN = "fieldtest"
CTX = mp.get_context("spawn")  # the child opens its own zenoh session


def _raw_fields(store) -> dict:
    return {(sid, k): bytes(sf.data[int(sf.boxes[k][0]):int(sf.boxes[k][0] + sf.boxes[k][3] * sf.boxes[k][4])])
            for sid, sf in store.scenes.items() for k in range(len(sf.boxes))}


def worker_side(endpoint: str, cache: str, out) -> None:
    from nav_common.data.field_service import worker_fields

    bus = Bus.open(zenoh_config("client", endpoint), retry_s=20)
    try:
        res = {}
        wf = worker_fields(bus, RUN, None, cache, in_place=False)
        res["first"] = (wf.source, wf.fetched, len(wf.store), str(wf.root))
        res["raw"] = _raw_fields(wf.store)
        res["second"] = worker_fields(bus, RUN, None, cache, in_place=False).source  # the cache: nothing fetched
        u16 = next((wf.root / "fields").glob("*.u16"))
        u16.write_bytes(u16.read_bytes()[:-2])  # damaged cache file: fetched again
        again = worker_fields(bus, RUN, None, cache, in_place=False)
        res["damaged"] = (again.source, again.fetched)
        res["in_place"] = worker_fields(bus, RUN, None, cache).source  # the dataset folder is visible here
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            none = worker_fields(bus, "nobody", None, cache, index_timeout=0.5)
        res["none"] = (none.source, none.store is None, [str(x.message)[:40] for x in w])
        out.put(res)
    finally:
        bus.close()


@pytest.fixture
def dataset(tmp_path, shared_data) -> Path:
    from nav_common.cli.dataset import main

    out = tmp_path / "ds"
    assert main(["build", "--out", str(out), "--train-scenes", str(shared_data / "van-gogh-room.navmesh"),
                 "--unseen-scenes", "0", "--train", "3", "--seen", "1", "--unseen", "1", "--aug", "1"]) == 0
    return out


def test_worker_fetches_fields_from_the_learner(dataset, tmp_path):
    from nav_common.data.field_service import FieldServer
    from nav_common.data.fields import open_field_store

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    learner = Bus.open(zenoh_config("router", endpoint))
    proc = None
    try:
        server = FieldServer(learner, RUN, dataset, chunk=4 << 10)  # small chunks: a file takes many
        n_chunks = sum(len(f["crc32"]) for f in server.index["files"])
        assert n_chunks > 4
        q = CTX.Queue()
        proc = CTX.Process(target=worker_side, args=(endpoint, str(tmp_path / "cache"), q), daemon=True)
        proc.start()
        res = q.get(timeout=120)
        proc.join(30)
    finally:
        if proc is not None and proc.is_alive():
            proc.kill()
            proc.join(10)
        learner.close()
    store = open_field_store(dataset)
    source, fetched, held, root = res["first"]
    assert source == "fetched" and fetched == held == len(store) > 0
    assert Path(root).parent == tmp_path / "cache"
    assert res["raw"] == _raw_fields(store)  # bit-identical fields
    assert res["second"] == "cache"
    u16_fields = max(f["fields"] for f in server.index["files"] if f["name"].endswith(".u16"))
    assert res["damaged"] == ("fetched", u16_fields)
    assert res["in_place"] == "dataset"
    assert res["none"][:2] == ("none", True) and any("no field store" in m for m in res["none"][2])
    assert server.served >= n_chunks


def test_learner_log_counts_are_ints_only():
    from nav_common.data.field_service import chunk_field_counts
    from nav_common.transport.wire import Message

    msgs = [Message("chunk", RUN, "w", 0, 0, meta, {}, 0) for meta in
            ({"fields_computed": 3, "fields_fetched": 10}, {"fields_computed": "9", "fields_fetched": True}, {})]
    assert chunk_field_counts(msgs) == {"fields_computed": 3, "fields_fetched": 10}
    assert np.isscalar(chunk_field_counts([])["fields_computed"])


def test_expert_demos_read_goal_fields_from_the_store(dataset):
    """BC's expert (local trainer and service workers alike) reads its goals' fields from the dataset's store:
    nothing is fast-marched per demonstration; without the store every demo computes its goal's field."""
    from nav_common.data.dataset import read_split
    from nav_common.data.demos import build_trajectories
    from nav_common.data.fields import open_field_store
    from nav_common.sim.env import EnvConfig
    from nav_common.sim.expert import demonstrate
    from nav_common.sim.scenes import SceneLibrary

    eps, scenes, env = read_split(dataset, "train"), SceneLibrary(), EnvConfig()
    store = open_field_store(dataset)
    warm = [demonstrate(e, scenes, env, render=False, fields=store) for e in eps]
    cold = [demonstrate(e, scenes, env, render=False) for e in eps]
    assert [d.fields_computed for d in warm] == [0] * len(eps) and [d.fields_computed for d in cold] == [1] * len(eps)
    for w, c in zip(warm, cold):  # the stored fields are the computed ones (to their uint16 rounding): same path
        assert w.metrics["success"] == c.metrics["success"] and abs(len(w.actions) - len(c.actions)) <= 2
    assert len(build_trajectories(eps, scenes, env, fields=store)) == len(eps)
