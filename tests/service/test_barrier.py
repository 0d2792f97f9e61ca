"""The learner's barrier loop (nav_learner.barrier), driven with real chunks through its inbox: a zenoh router on
loopback, the workers' liveliness tokens and chunks from a client session, the barrier reading them as the learner
does. Policy lag 1's pipeline restart (version k - 1 lost) among silent and live workers."""
import os
import time

import numpy as np
import pytest

from nav_common.agent.rollout import RolloutStorage
from nav_common.transport import keys
from nav_common.transport.bus import Bus, free_port, zenoh_config
from nav_common.transport.messages import learner_expect, obs_spec_of, storage_arrays
from nav_common.transport.wire import encode
from nav_learner.barrier import Barrier
from nav_learner.inbox import Inbox
from nav_learner.join import JoinDesk
from nav_learner.service_config import ServiceConfig

HW, T, B, HIDDEN = 16, 4, 1, 8
WORKERS = ("w0", "w1", "w2", "w3")
GUARD_S = 30.0  # collect() gives up here (stopping), so a wedged barrier fails the test instead of hanging it


def chunk(run: str, worker: str, version: int) -> bytes:
    spec = {"depth": ((HW, HW, 1), np.dtype(np.float32)), "pointgoal_with_gps_compass": ((2,), np.dtype(np.float32))}
    st = RolloutStorage(T, B, spec, (1, HIDDEN))
    st.step = T
    return encode("chunk", run, worker, version, 0, storage_arrays(st, np.zeros(B, np.float32)))


class Rig:
    """A router session holding the barrier's inbox, and a client session speaking for the workers."""

    def __init__(self, **svc):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.run = f"b{os.getpid()}x{free_port()}"
        self.svc = ServiceConfig(run=self.run, endpoint=endpoint, policy_lag=1, **svc)
        self.router = Bus.open(zenoh_config("router", endpoint))
        self.workers = Bus.open(zenoh_config("client", endpoint), retry_s=10)
        expect = learner_expect(self.run, obs_spec_of((HW, HW), False), (1, HIDDEN), 4, T, 64, 100)
        self.inbox = Inbox(self.router, self.run, expect, "inc", JoinDesk(0, 0, self.run), lambda text: None)
        self.sent: list[tuple[int, dict]] = []  # the barrier's control messages (version, meta)
        self.barrier = Barrier(self.svc, T, self.inbox, lambda v, **meta: self.sent.append((v, meta)),
                               start_version=0)

    def alive(self, *workers: str) -> None:
        for w in workers:
            self.workers.token(keys.alive(self.run, "actor", w))
        self.until(lambda: set(workers) <= self.inbox.live.members, "the tokens")

    def send(self, worker: str, version: int) -> None:
        """One chunk, in the inbox before the next is sent: the barrier reads them in this order."""
        n = len(self.inbox)
        self.workers.put(keys.chunk(self.run, worker), chunk(self.run, worker, version))
        self.until(lambda: len(self.inbox) == n + 1, f"{worker}'s chunk in the inbox")

    def until(self, pred, what: str) -> None:
        deadline = time.monotonic() + 30
        while not pred():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.inbox.look()
            time.sleep(0.01)

    def collect(self, update: int, joined: set[str] = frozenset()):
        """The gather of update + 1, expecting what the learner would (learner.py): the live workers, less the
        silent ones and those that `joined` after the version started."""
        t0 = time.monotonic()
        expected = set(self.inbox.live.members) - self.barrier.silent - joined
        g = self.barrier.collect(update, expected, stopping=lambda: time.monotonic() - t0 > GUARD_S)
        assert g.complete(), f"wedged: expected {sorted(g.expected)}, chunks {sorted(g.chunks)}, v{g.version}"
        return g

    def recollects(self) -> list[tuple[int, list[str]]]:
        out = [(v, m["workers"]) for v, m in self.sent if m["cmd"] == "recollect"]
        self.sent.clear()
        return out

    def close(self) -> None:
        self.workers.close()
        self.router.close()


@pytest.fixture
def rig():
    made = []

    def make(**svc):
        made.append(Rig(**svc))
        return made[-1]
    yield make
    for r in made:
        r.close()


def test_lag1_pipeline_restart_among_silent_and_live_workers(rig):
    """4 live workers. Update 2 (version 1): w2 and w3 never deliver and time out (silent). Update 3 wants
    version 2, but w0's and w1's version-2 chunks were lost: they sent 3; silent w2 delivers again, with 3; w3
    stays silent; w4 joins as the version starts (newest weights: 3). The barrier restarts the pipeline: trains
    on 3, asks exactly w0, w1, w2 (who sent 3 before the restart) to collect it again, waits for nobody silent.
    Update 4 trains on 3 again (the restart version, as at a start) with w2 back among the expected. Failure
    modes: a silent worker in `expected` wedges the gather (no deadline from update 3 on); a recollect to w3
    (silent) or w4 (its 3 came after the restart; it goes on to 4) costs that worker a rollout."""
    r = rig(barrier_timeout_s=0.3)
    r.alive(*WORKERS)
    for w in ("w0", "w1"):
        r.send(w, 1)
    g = r.collect(2)  # wants version 1 (lag 1), next version 2
    assert (g.version, sorted(g.chunks), g.timed_out) == (1, ["w0", "w1"], {"w2", "w3"})
    assert r.barrier.silent == {"w2", "w3"} and r.recollects() == []

    r.svc.barrier_timeout_s = -1.0  # from here no deadline: waiting for a worker that never sends is a wedge
    r.alive("w4")
    for w in ("w2", "w0", "w1", "w4"):
        r.send(w, 3)
    # w4 is live but joined after the version started: not in the expected set the learner took then
    g = r.collect(3, joined={"w4"})  # wants version 2, next version 3: none of 2 can come
    assert (g.version, sorted(g.chunks)) == (3, ["w0", "w1", "w2", "w4"])  # trains on k = 3
    assert g.expected == {"w0", "w1", "w2", "w4"} and not g.timed_out  # w3 silent: not expected, never timed out
    assert r.recollects() == [(3, ["w0", "w1", "w2"])]  # exactly the workers that had sent k, once
    assert r.barrier.silent == {"w3"} and r.barrier.start_version == 3 and not r.barrier.ahead

    for w in ("w0", "w1", "w2"):  # the recollected version 3; w4 goes on to 4 (it was not asked)
        r.send(w, 3)
    r.send("w4", 4)
    g = r.collect(4)  # wants 3 (the restart version, trained twice), next version 4
    assert (g.version, g.next_version, sorted(g.chunks)) == (3, 4, ["w0", "w1", "w2"])
    assert g.expected == {"w0", "w1", "w2"} and sorted(r.barrier.ahead) == ["w4"]  # w4's 4 held for update 5
    assert r.barrier.silent == {"w3"} and r.recollects() == [] and r.barrier.recollects == 1

    for w in ("w3", "w0", "w1", "w2"):  # w3 delivers again too (version 4)
        r.send(w, 4)
    g = r.collect(5)  # wants 4, next 5
    assert (g.version, sorted(g.chunks)) == (4, ["w0", "w1", "w2", "w3", "w4"]) and r.barrier.silent == set()
    assert r.inbox.drops() == {} and not r.inbox.rejected  # every chunk sent was used
