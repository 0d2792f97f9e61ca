"""Worker identity: every worker draws its own streams (its id + the learner's join entropy), a second live worker
under an id in use is refused, and the chunk ledger (sent = used + dropped + lost) closes. Real router, real
spawned workers and `nav-actor` processes on loopback."""
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from tests.service.test_service import B, T, cluster_factory, episodes, train_cfg  # noqa: F401 (fixtures)

from nav_common.transport import keys
from nav_common.transport.bus import Bus, zenoh_config
from nav_common.transport.runspec import worker_seeds
from nav_common.transport.wire import decode
from nav_learner import barrier
from nav_learner.join import CLAIM_S, JoinDesk


def test_join_desk_refuses_a_second_live_id_and_readmits_its_holder():
    desk = JoinDesk(seed=0, start_update=0)
    e1 = desk.join("w0", "aaaa", live=set(), now=0.0)
    assert e1 is not None and desk.join("w0", "bbbb", live=set(), now=1.0) is None  # joining, not yet live
    assert desk.join("w0", "bbbb", live={"w0"}, now=CLAIM_S + 5) is None  # live: refused however old the claim
    assert desk.refused == 2
    assert desk.join("w0", "aaaa", live={"w0"}, now=CLAIM_S + 6) not in (None, e1)  # its holder, re-reading
    desk.left("w0")
    assert desk.join("w0", "bbbb", live=set(), now=CLAIM_S + 7) is not None  # free once its token went
    assert desk.join("w1", "cccc", live=set(), now=0.0) is not None
    dead = JoinDesk(0, 0)
    dead.join("w5", "aaaa", live=set(), now=0.0)  # died while joining: its token never appeared
    assert dead.join("w5", "bbbb", live=set(), now=CLAIM_S + 1) is not None


def test_worker_streams_come_from_id_and_join_entropy_not_index():
    draws = lambda wid, ent: worker_seeds(7, wid, ent)[0].integers(1 << 30, size=4).tolist()  # noqa: E731
    assert draws("a0w0", 5) != draws("a1w0", 5)  # two hosts' worker 0
    assert draws("w0", 5) != draws("w0", 6)  # the same id joining twice
    assert draws("w0", 5) == draws("w0", 5)  # seeded: reproducible
    assert worker_seeds(7, "a0w0", 5)[1] != worker_seeds(7, "a1w0", 5)[1]


def _nav_actor(c, prefix: str, *extra: str) -> subprocess.Popen:
    """`nav-actor` as deploy/slurm/actors.sbatch starts it on each host: the same --first-index (0) everywhere."""
    return subprocess.Popen([sys.executable, "-m", "nav_actors.main", "--workers", "1", "--run", c.run_id,
                             "--connect", c.endpoint, "--id-prefix", prefix, *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _end(p: subprocess.Popen) -> str:
    if p.poll() is None:
        p.terminate()
    try:
        _, err = p.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
    return err


@pytest.mark.slow  # two nav-actor processes starting (imports, spawn) on a loaded box: ~60 s
def test_two_hosts_started_like_the_launch_files_collect_different_data(cluster_factory):
    """Old: both hosts' worker 0 seeded (seed, index 0): byte-identical chunks under the same weights."""
    c = cluster_factory(train_cfg(num_updates=50), checkpoint_every=0, min_workers=2, policy_lag=0)
    tap = Bus.open(zenoh_config("client", c.endpoint))
    hosts = []
    try:
        sub = tap.fifo(keys.chunks(c.run_id), capacity=64)
        c.thread.start()
        hosts = [_nav_actor(c, "a0w"), _nav_actor(c, "a1w")]
        first: dict[str, object] = {}
        deadline = time.monotonic() + 120
        while len(first) < 2:
            assert time.monotonic() < deadline, f"chunks from {sorted(first)} only"
            s = sub.try_recv()
            if s is None:
                time.sleep(0.01)
                continue
            m = decode(s.payload.to_bytes(), c.learner.expect)
            if m.version == 0:
                first.setdefault(m.sender, m)
    finally:
        tap.close()
        errs = [_end(p) for p in hosts]
    assert set(first) == {"a0w0", "a1w0"}, errs
    a, b = first["a0w0"].arrays, first["a1w0"].arrays
    assert a["actions"].shape == b["actions"].shape == (T, B)
    same = [k for k in a if np.array_equal(a[k], b[k]) and k not in ("masks", "dones", "truncated", "hidden")]
    assert "actions" not in same and "obs/depth" not in same, same  # different episodes, different samples
    assert all(r["distinct_chunks"] == r["workers"] for r in c.learner.history)  # the learner sees it too


@pytest.mark.slow
def test_a_second_live_worker_with_an_id_in_use_is_refused_in_one_line(cluster_factory, capfd):
    c = cluster_factory(train_cfg(num_updates=400), checkpoint_every=0, min_workers=1, policy_lag=0)
    c.thread.start()
    c.start_worker("d0", 0)
    c.wait(lambda: "d0" in c.learner.live.members, what="d0 live")
    twin = _nav_actor(c, "d", "--connect-timeout", "3")  # its worker is d0 too
    try:
        assert twin.wait(240) == 2  # a hang guard: two spawned interpreters importing torch on a loaded box
    finally:
        err = _end(twin)
    mine = [x for x in err.splitlines() if x.strip()]
    assert len(mine) == 2 and "refused" in mine[0] and "--id-prefix" in mine[0], mine  # + nav-actor's summary
    c.wait(lambda: c.learner.history[-1]["refused_ids"] >= 1, what="the refusal counted")
    said = [x for x in capfd.readouterr().err.splitlines() if "already used" in x and "nav-learner" in x]
    assert len(said) == 1 and "'d0'" in said[0]  # once, though the twin asked every second
    assert all(r["worker_ids"] == "d0" for r in c.learner.history)  # the holder kept training alone


@pytest.mark.slow
def test_first_version_has_a_deadline_under_the_default_auto_timeout(cluster_factory, monkeypatch):
    """A liveliness token that never sends, from the start, with --service.barrier_timeout_s at its default
    (auto). Old: no deadline until some update had finished: the first update waited forever. The auto rule's
    first-version deadline (60 s) is shortened to 15 s so the test does not wait out a minute: the rule under
    test is that auto gives the first version a deadline at all, not its length."""
    monkeypatch.setattr(barrier, "FIRST_DEADLINE_S", 15.0)
    c = cluster_factory(train_cfg(num_updates=2), checkpoint_every=0, min_workers=2, policy_lag=0)
    assert c.svc.barrier_timeout_s == 0
    ghost = Bus.open(zenoh_config("client", c.endpoint))
    try:
        ghost.token(keys.alive(c.run_id, "actor", "ghost"))
        c.thread.start()
        c.start_worker("w0", 0)
        c.wait(lambda: not c.thread.is_alive(), timeout=240, what="2 updates beside a ghost token")
    finally:
        ghost.close()
    h = c.learner.history
    assert [r["worker_ids"] for r in h] == ["w0", "w0"] and h[0]["timed_out"] == 1


@pytest.mark.parametrize("lose", [(), (3,)])
def test_the_ledger_closes_and_shows_a_lost_chunk(cluster_factory, lose):
    """Every chunk a worker counted as sent is used or dropped for a reason; one collected, counted as sent and
    never put (a transport loss) is lost = 1."""
    c = cluster_factory(train_cfg(num_updates=6), checkpoint_every=0, min_workers=1, policy_lag=1,
                        barrier_timeout_s=1.0)
    c.thread.start()
    c.start_worker("w0", 0, lose_chunks=lose)
    c.wait(lambda: not c.thread.is_alive(), what="6 updates")
    led = json.loads((c.learner.out / "ledger.json").read_text())
    assert led["chunks_used"] == sum(r["workers"] for r in c.learner.history) and led["chunks_used"] >= 6
    assert led["chunks_sent"] == led["sent_by_worker"]["w0"] >= led["chunks_used"]
    assert led["chunks_lost"] == len(lose), led
    assert led["chunks_sent"] == led["chunks_used"] + led["chunks_dropped"] + led["chunks_rejected"] + len(lose)
