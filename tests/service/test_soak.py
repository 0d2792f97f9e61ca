"""bench/soak.py for 75 s: an actor killed (SIGKILL) and a new one started every 25 s while a real tiny run
trains. The chunk ledger closes (every chunk a worker sent was used or dropped for a reason), no barrier stuck,
no memory growth after warm-up. Deselect with -m 'not soak'."""
import pytest

from bench import soak  # the installed harness package (pyproject: bench)


@pytest.mark.soak
def test_soak_with_actor_churn(tmp_path):
    # navfleet's default config (zenoh shared memory off: with it on, every killed actor's 16 MB segment would
    # stay mapped in the learner, zenoh's behaviour; nav_common/transport/bus.py)
    r = soak.soak(tmp_path, minutes=1.25, kill_every=25, workers=2, lease_ms=2000, warmup=0.4)
    assert r["survived"] and r["learner_exit"] == 0 and r["kills"] >= 2, r
    assert r["updates"] > 10 and r["stuck_barriers"] == 0, r
    assert r["chunks_lost"] == 0 and r["chunks_used"] >= r["updates"] and r["workers_seen"] >= 2 + r["kills"] - 1, r
    assert r["chunks_sent"] == r["chunks_used"] + sum(r["chunks_dropped"].values()), r
    # a killed worker's chunk: stale at most; chunks in flight or held over when the learner stopped: at_stop
    assert set(r["chunks_dropped"]) <= {"stale", "at_stop"} and not r["rejected"], r
    assert r["rss_growth_actor"] < 0.10 and r["rss_growth_learner"] < 0.10 and r["shm_maps_learner"] == 0, r
