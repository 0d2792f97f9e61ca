"""Multi-host for real on one machine: the learner, actors and routers in separate network namespaces joined by
veth pairs (bench/netns.py's Lab), talking only over the 10.x veth addresses and each namespace's loopback.
Needs root and `ip netns` (CI runs as root); skipped with the reason otherwise. Every namespace, veth and
process is removed in the fixture's teardown, also after a failure."""
import secrets

import pytest
from tests.conftest import RATIO_TOL

from bench.netns import Lab, actor_argv, learner_argv, rows, unavailable_reason, wait_rows, write_zenoh

WHY = unavailable_reason()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"network namespaces unavailable: {WHY}")
PORT = 7447


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    with Lab(2, tmp_path_factory.mktemp("netns")) as lab:
        yield lab


@pytest.fixture
def run(lab):
    """A fresh run id and output folder; stops whatever the test started in the lab."""
    name = f"r{secrets.token_hex(3)}"
    yield name, lab.logdir / name
    for p in list(lab.procs):
        lab.stop(p)


def learner_on_veths(lab, run_id, out, updates, min_workers, lease_ms=10000,
                     extra=("--service.preempt_frac", "1.0")):  # no straggler preemption: full chunks only
    eps = [f"tcp/{lab.learner_addr(i)}:{PORT}" for i in (1, 2)]
    z = write_zenoh(lab.logdir / f"{run_id}-learner.json5", "router", eps, lease_ms)
    lab.start("learner", "L", learner_argv(run_id, out, z, updates, min_workers, extra=list(extra)))


def test_rack_router_mesh_carries_the_run(lab, run):
    """A1's actor sits behind a rack nav-router (A1's loopback) joined to the learner's router over the veth;
    A2's actor connects directly: one run over a two-router mesh, stopped cleanly at its budget."""
    run_id, out = run
    learner_on_veths(lab, run_id, out, updates=3, min_workers=2)
    lab.start("rack", "A1", ["python", "-m", "nav_common.cli.router", "--listen", "tcp/127.0.0.1:7448",
                             "--connect", f"tcp/{lab.learner_addr(1)}:{PORT}"])
    lab.start("actor1", "A1", actor_argv(run_id, "tcp/127.0.0.1:7448", "rk"))
    lab.start("actor2", "A2", actor_argv(run_id, f"tcp/{lab.learner_addr(2)}:{PORT}", "dx"))
    r = wait_rows(out, lambda r: len(r) >= 3, 240, lab, "3 updates over the mesh")
    assert [x["update"] for x in r] == [1, 2, 3]
    assert all(x["worker_ids"] == "dx0,rk0" and x["num_valid"] == 2 * 2 * 16 for x in r), r
    assert all(x["distinct_chunks"] == 2 for x in r), r  # each host's worker 0 drew its own streams
    assert r[0]["first_ratio_max_abs_dev"] <= RATIO_TOL  # the weights crossed both routers intact
    assert lab.procs["learner"].wait(60) == 0
    for a in ("actor1", "actor2"):  # the learner's stop reached both hosts, one of them through the rack
        assert lab.procs[a].wait(60) == 0
    assert lab.stop("rack") == 0  # SIGTERM: a clean exit


def test_two_hosts_train_then_one_cut_off_past_the_lease_is_dropped_and_rejoins(lab, run):
    """Actors on two hosts train through the learner-router on a third; unplugging A2 for longer than the lease
    drops it from the barrier (training goes on with A1), plugging it back lets it rejoin."""
    run_id, out = run
    lease = 2000
    learner_on_veths(lab, run_id, out, updates=10_000, min_workers=1, lease_ms=lease,  # the first version
                     extra=("--service.preempt_frac", "1.0", "--service.start_workers", "2"))  # waits for both
    for i in (1, 2):
        z = write_zenoh(lab.logdir / f"{run_id}-a{i}.json5", "client", [f"tcp/{lab.learner_addr(i)}:{PORT}"], lease)
        lab.start(f"actor{i}", f"A{i}", actor_argv(run_id, "unused", f"h{i}w", zcfg=z))
    both = lambda x: x["worker_ids"] == "h1w0,h2w0"  # noqa: E731
    r = wait_rows(out, lambda r: sum(map(both, r)) >= 2, 240, lab, "both hosts training")
    first = next(x for x in r if both(x))
    assert first["first_ratio_max_abs_dev"] <= RATIO_TOL and first["num_valid"] == 2 * 2 * 16  # intact over the veths
    # the two hosts' workers (both index 0, as every launch file starts them) collected different data
    assert all(x["distinct_chunks"] == 2 for x in r if both(x)), r
    lab.set_link(2, False)
    n_cut = len(rows(out))
    r = wait_rows(out, lambda r: sum(x["worker_ids"] == "h1w0" for x in r[n_cut:]) >= 3, 120, lab,
                  "updates without the cut-off host")
    dropped = [x for x in r[n_cut:] if x["worker_ids"] == "h1w0"]
    assert dropped[-1]["live_workers"] == 1  # its token expired with the lease: out of the barrier
    lab.set_link(2, True)
    n_back = len(rows(out))
    wait_rows(out, lambda r: any(both(x) for x in r[n_back:]), 120, lab, "the host to rejoin")
    assert lab.stop("learner") == 0  # SIGTERM: a clean stop, which tells the actors to stop too
    for a in ("actor1", "actor2"):
        assert lab.procs[a].wait(60) == 0
