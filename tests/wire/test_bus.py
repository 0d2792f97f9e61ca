"""zenoh bus: real router, real client sessions in spawned processes, loopback, free ports."""
import hashlib
import multiprocessing as mp
import time

import numpy as np
import pytest

from nav_common.transport import keys
from nav_common.transport.bus import Bus, BusError, LiveSet, free_port, zenoh_config
from nav_common.transport.wire import Expect, ArraySpec, decode, encode

RUN = "bustest"
# Spawned children re-import this module: keep its imports light (no conftest -> torch here).
CTX = mp.get_context("spawn")


def chunk_arrays(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {"obs/depth": rng.random((16, 4, 32, 32, 1), np.float32),
            "actions": rng.integers(0, 4, (16, 4)), "dones": rng.random((16, 4)) > 0.5}


EXPECT = Expect(RUN, {"chunk": {"obs/depth": ArraySpec("<f4", ("T", "B", 32, 32, 1)),
                                "actions": ArraySpec("<i8", ("T", "B"), range=(0, 4)),
                                "dones": ArraySpec("|b1", ("T", "B"))}})


def _client(endpoint: str) -> Bus:
    return Bus.open(zenoh_config("client", endpoint), retry_s=10)


def send_chunk(endpoint: str, seed: int) -> None:
    with _client(endpoint) as bus:
        pub = bus.publisher(keys.chunk(RUN, "w0"))
        deadline = time.monotonic() + 20
        while not pub.matching_status and time.monotonic() < deadline:  # the learner's subscriber is known
            time.sleep(0.01)
        pub.put(encode("chunk", RUN, "w0", 1, 0, chunk_arrays(seed)))
        time.sleep(0.2)  # let the reliable send drain before the session closes


def digest(buf: bytes) -> str:
    return hashlib.sha256(buf).hexdigest()


def await_weights(endpoint: str, ident: str, late: bool, out) -> None:
    with _client(endpoint) as bus:
        sub = bus.ring(keys.weights(RUN))
        bus.token(keys.alive(RUN, "actor", ident))
        if late:
            out.put((ident, digest(bus.query(keys.weights(RUN), timeout=10) or b"")))
            return
        deadline = time.monotonic() + 30
        while (s := sub.try_recv()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        out.put((ident, digest(s.payload.to_bytes()) if s is not None else "timeout"))


@pytest.fixture
def procs():
    started = []
    yield started
    for p in started:
        if p.is_alive():
            p.kill()
        p.join(10)


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = Bus.open(zenoh_config("router", endpoint))
    try:
        yield bus, endpoint
    finally:
        bus.close()


def start(procs, target, *args):
    p = CTX.Process(target=target, args=args, daemon=True)
    p.start()
    procs.append(p)
    return p


def test_chunk_crosses_zenoh_and_decodes_bit_exact(router, procs):
    bus, endpoint = router
    sub = bus.fifo(keys.chunks(RUN), capacity=4)
    start(procs, send_chunk, endpoint, 7)
    deadline = time.monotonic() + 60
    while (s := sub.try_recv()) is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert s is not None, "no chunk arrived"
    assert keys.worker_of_chunk(str(s.key_expr)) == "w0"
    msg = decode(s.payload.to_bytes(), EXPECT)
    for k, ref in chunk_arrays(7).items():
        assert msg.arrays[k].dtype == ref.dtype and msg.arrays[k].tobytes() == ref.tobytes()


def test_weights_reach_every_worker_and_a_late_joiner_queries_them(router, procs):
    bus, endpoint = router
    payload = encode("weights", RUN, "learner", 1, 1, {"w/x": np.arange(1000, dtype=np.float32)})
    bus.serve_latest(keys.weights(RUN), lambda: payload)
    pub = bus.publisher(keys.weights(RUN))
    live = LiveSet(bus, keys.all_alive(RUN, "actor"), lambda k: keys.parse_alive(k)[2])
    out = CTX.Queue()
    for i in range(2):
        start(procs, await_weights, endpoint, f"w{i}", False, out)
    deadline = time.monotonic() + 60
    while len(live.members) < 2 and time.monotonic() < deadline:  # tokens follow the subscribers
        live.poll()
        time.sleep(0.01)
    assert live.members == {"w0", "w1"}
    pub.put(payload)
    got = dict(out.get(timeout=30) for _ in range(2))
    assert got == {"w0": digest(payload), "w1": digest(payload)}
    start(procs, await_weights, endpoint, "late", True, out)
    assert out.get(timeout=60) == ("late", digest(payload))
    for p in procs:
        p.join(20)
    deadline = time.monotonic() + 10
    while live.members and time.monotonic() < deadline:  # closed sessions leave the live set
        live.poll()
        time.sleep(0.01)
    assert live.members == set()


def test_wrong_password_is_refused_with_one_line(tmp_path):
    from tests.conftest import assert_one_line

    users = tmp_path / "users.txt"
    users.write_text("actor:right-secret\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Bus.open(zenoh_config("router", endpoint, user="learner", password="lpw", dictionary_file=users)):
        with Bus.open(zenoh_config("client", endpoint, user="actor", password="right-secret")) as ok:
            assert not ok.session.is_closed()
        with pytest.raises(BusError) as e:
            Bus.open(zenoh_config("client", endpoint, user="actor", password="wrong"))
        assert_one_line(e, "refused the credentials", endpoint)


def test_config_file_and_one_line_errors(tmp_path):
    from tests.conftest import assert_one_line

    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] } }')
    cfg = zenoh_config("router", path=f)  # the file's mode and endpoints win
    assert '"client"' in cfg.get_json("mode") and "127.0.0.1:1" in cfg.get_json("connect/endpoints")
    assert cfg.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close") == "60000000"
    # shared memory off by default (a reader never unmaps a dead sender's segment); a file can turn it on
    assert cfg.get_json("transport/shared_memory/enabled") == "false"
    assert zenoh_config("client").get_json("transport/shared_memory/enabled") == "false"
    (tmp_path / "shm.json5").write_text("{ transport: { shared_memory: { enabled: true } } }")
    assert zenoh_config("client", path=tmp_path / "shm.json5").get_json("transport/shared_memory/enabled") == "true"
    (tmp_path / "note.json5").write_text("// shared_memory: left off on purpose\n{ /* shared_memory */ mode: 'client' }")
    assert zenoh_config("client", path=tmp_path / "note.json5").get_json("transport/shared_memory/enabled") == "false"
    (tmp_path / "bad.json5").write_text("{ mode: ")
    with pytest.raises(BusError) as e:
        zenoh_config("client", path=tmp_path / "bad.json5")
    assert_one_line(e, "bad.json5")
    port = free_port()
    with Bus.open(zenoh_config("router", f"tcp/127.0.0.1:{port}")):
        with pytest.raises(BusError) as e:
            Bus.open(zenoh_config("router", f"tcp/127.0.0.1:{port}"))
        assert_one_line(e, "cannot listen")
