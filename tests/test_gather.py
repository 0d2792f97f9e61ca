"""The learner's barrier (nav_learner.gather.Gather), pure: which chunk is used, held over, or dropped, and
when the barrier is complete. Policy lag 1 is where a barrier can wait for a chunk that never comes."""
import numpy as np

from nav_common.transport.wire import Message
from nav_learner.gather import Gather


def chunk(worker: str, version: int, kind: str = "chunk") -> Message:
    return Message(kind, "r", worker, version, 0, {}, {"actions": np.zeros((4, 2), np.int64)})


def test_lag0_uses_its_version_once_and_drops_the_rest_by_reason():
    g = Gather(3, {"w0", "w1"}, 4)
    assert g.add("w0", chunk("w0", 3)) == "ok"
    assert g.add("w0", chunk("w0", 3)) == "duplicate"
    assert g.add("w1", chunk("w1", 2)) == "stale"
    assert g.add("w1", chunk("w1", 4)) == "stale"  # lag 0 keeps nothing for later
    assert g.add("w1", chunk("w1", 3, kind="trajectory")) == "kind"
    assert not g.complete() and g.expected == {"w0", "w1"}
    assert g.add("w1", chunk("w1", 3)) == "ok" and g.complete()


def test_lag1_a_worker_that_sent_the_next_version_is_not_waited_for():
    """Lag 1, update wants version 4, next wants 5. w1 sends 5 (it joined with weights 5, or its version-4 chunk
    was lost): its chunks come in order, so it can never send 4 -- the barrier completes without it, and its
    chunk is held for the next gather. Before this rule the barrier waited for w1 while w1 waited for weights."""
    g = Gather(4, {"w0", "w1"}, 4, next_version=5)
    assert g.add("w1", chunk("w1", 5)) == "ahead"
    assert g.expected == {"w0"} and not g.complete()
    assert g.add("w0", chunk("w0", 4)) == "ok" and g.complete()
    assert sorted(g.chunks) == ["w0"]


def test_lag1_first_version_is_trained_twice_and_a_second_chunk_does_not_leave():
    """The learner's first version is wanted by two gathers (version == next_version): a worker's second
    chunk of it is held over, and the worker still counts for this gather until its first one comes."""
    g = Gather(0, {"w0", "w1"}, 4, next_version=0)
    assert g.add("w0", chunk("w0", 0)) == "ok"
    assert g.add("w0", chunk("w0", 0)) == "ahead"
    assert g.expected == {"w0", "w1"} and not g.complete()
    assert g.add("w1", chunk("w1", 0)) == "ok" and g.complete()


def test_preemption_fires_once_at_the_fraction_of_the_expected_set():
    g = Gather(1, {"w0", "w1", "w2", "w3", "w4"}, 8)
    assert g.min_steps == 2
    for w in ("w0", "w1"):
        g.add(w, chunk(w, 1))
    assert not g.should_preempt()  # 2 of 5 < 60 %
    g.add("w2", chunk("w2", 1))
    assert g.should_preempt()
    g.preempted = True
    assert not g.should_preempt()
    g.leave("w3")
    g.leave("w4")
    assert g.complete()
