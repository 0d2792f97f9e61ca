"""Access control with a real router (deploy/zenoh/acl.json5 + usr/pwd per role): every denied put never arrives,
every allowed one does (so a denial is the ACL's doing, not a slow link); then a short real training runs
under the ACL with the actor's own credentials, so the rules are not too tight either."""
import time

from tests.service.test_service import episodes  # noqa: F401 (the fixture)

import pytest

from nav_common.transport import keys
from nav_common.transport.bus import Bus, BusError, free_port, zenoh_config
from nav_common.transport.security import ACL_FILE, client_config, router_config, write_json5

PW = {"learner": "pw-l", "actor": "pw-a", "eval": "pw-e", "viewer": "pw-v"}
RUN = "acl1"


@pytest.fixture
def secured(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in PW.items()))
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = Bus.open(zenoh_config("router", None, write_json5(tmp_path / "router.json5", router_config(ep, users, ACL_FILE))))
    opened = [router]

    def client(role, password=None):
        path = write_json5(tmp_path / f"{role}.json5", client_config(ep, role, password or PW[role]))
        b = Bus.open(zenoh_config("client", None, path))
        opened.append(b)
        return b
    yield router, client, tmp_path, ep
    for b in reversed(opened):
        b.close()


def drain(sub, own: str = "") -> list[tuple[str, bytes]]:
    """The samples waiting; `own`: leave out the role's own puts (zenoh delivers them inside the session)."""
    got = [(str(s.key_expr), s.payload.to_bytes()) for s in iter(sub.try_recv, None)]
    return [x for x in got if not (own and x[1].endswith(own.encode()))]


def test_each_role_denied_puts_never_arrive_allowed_ones_do(secured):
    router, client, _, _ = secured
    learner, actor, ev, viewer = client("learner"), client("actor"), client("eval"), client("viewer")
    spy_local, spy = router.fifo(f"nav/{RUN}/**", 256), learner.fifo(f"nav/{RUN}/**", 256)  # router + remote learner
    a_sub = {k: actor.fifo(k, 64) for k in (keys.weights(RUN), keys.checkpoint(RUN), keys.chunks(RUN))}
    e_sub = {k: ev.fifo(k, 64) for k in (keys.checkpoint(RUN), keys.chunks(RUN), keys.weights(RUN))}
    v_sub = {k: viewer.fifo(k, 64) for k in (keys.all_metrics(RUN), keys.weights(RUN), keys.chunks(RUN))}
    time.sleep(0.8)  # declarations reach the router
    denied = {"actor": [keys.weights(RUN), keys.control(RUN), keys.spec(RUN), keys.checkpoint(RUN)],
              "eval": [keys.chunk(RUN, "e"), keys.weights(RUN), keys.control(RUN), keys.checkpoint(RUN),
                       keys.metrics(RUN, "learner")],
              "viewer": [keys.metrics(RUN, "viewer"), keys.chunk(RUN, "v"), keys.weights(RUN), keys.control(RUN)]}
    allowed = {"actor": [keys.chunk(RUN, "w0"), keys.metrics(RUN, "w0")], "eval": [keys.metrics(RUN, "eval")],
               "viewer": []}
    bus = {"actor": actor, "eval": ev, "viewer": viewer}
    for role, ks in denied.items():
        for k in ks:
            bus[role].put(k, f"denied {role}".encode())
    for role, ks in allowed.items():
        for k in ks:
            bus[role].put(k, f"allowed {role}".encode())
    learner.put(keys.weights(RUN), b"learner weights")
    learner.put(keys.checkpoint(RUN), b"learner checkpoint")
    learner.put(keys.metrics(RUN, "learner"), b"learner metrics")
    learner.put(keys.chunk(RUN, "w9"), b"someone's chunk")  # readers other than the learner must not get it
    time.sleep(0.8)
    for spy_ in (spy_local, spy):
        got = drain(spy_)
        assert not [x for x in got if x[1].startswith(b"denied")], got
        assert sorted(k for k, v in got if v.startswith(b"allowed")) == sorted(
            [keys.chunk(RUN, "w0"), keys.metrics(RUN, "w0"), keys.metrics(RUN, "eval")]), got
    got = {k: drain(s, "actor") for k, s in a_sub.items()}  # actor reads weights only (of these)
    assert [v for _, v in got[keys.weights(RUN)]] == [b"learner weights"]
    assert got[keys.checkpoint(RUN)] == [] and got[keys.chunks(RUN)] == []
    got = {k: drain(s, "eval") for k, s in e_sub.items()}  # eval reads checkpoint announcements only
    assert [v for _, v in got[keys.checkpoint(RUN)]] == [b"learner checkpoint"]
    assert got[keys.chunks(RUN)] == [] and got[keys.weights(RUN)] == []
    got = {k: drain(s, "viewer") for k, s in v_sub.items()}  # viewer reads metrics only
    assert b"learner metrics" in [v for _, v in got[keys.all_metrics(RUN)]]
    assert got[keys.weights(RUN)] == [] and got[keys.chunks(RUN)] == []


def test_wrong_role_password_is_refused(secured):
    _, client, _, _ = secured
    with pytest.raises(BusError, match="refused the credentials"):
        client("actor", password="guess")


def _train(tmp_path, episodes, router_cfg: dict, actor_cfg: dict, endpoint: str) -> list[dict]:
    """Two real PPO updates: the learner (router, in a thread) under `router_cfg`, one spawned worker under
    `actor_cfg` (its credentials, its TLS files)."""
    import multiprocessing as mp
    import threading

    from nav_actors.worker import WorkerArgs, worker_main
    from nav_learner.learner import Learner, ServiceConfig
    from tests.service.test_service import train_cfg

    svc = ServiceConfig(run=RUN, endpoint=endpoint, out=str(tmp_path / "run"), checkpoint_every=0,
                        zenoh_config=str(write_json5(tmp_path / "learner-router.json5", router_cfg)))
    learner = Learner(train_cfg(num_updates=2), svc, episodes)
    t = threading.Thread(target=learner.run, daemon=True)
    t.start()
    args = WorkerArgs(RUN, "w0", 0, None, str(write_json5(tmp_path / "actor-client.json5", actor_cfg)), connect_timeout=30)
    w = mp.get_context("spawn").Process(target=worker_main, args=(args,), daemon=True)
    w.start()
    try:
        t.join(120)
        assert not t.is_alive(), "training under the ACL did not finish"
        w.join(30)
        assert w.exitcode == 0
    finally:
        learner.stopping = True
        t.join(30)
        if w.is_alive():
            w.kill()
    return learner.history


@pytest.mark.parametrize("link", ["tcp", "mtls"])
def test_short_training_under_the_acl_with_role_credentials(tmp_path, episodes, link):
    from nav_common.transport.security import make_test_pki

    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in PW.items()))
    pki = make_test_pki(tmp_path / "pki", clients=("actor",)) if link == "mtls" else {}
    ep = f"{'tls' if pki else 'tcp'}/127.0.0.1:{free_port()}"
    router_cfg = router_config(ep, users, ACL_FILE, tls=pki.get("router"))
    h = _train(tmp_path, episodes, router_cfg, client_config(ep, "actor", PW["actor"], tls=pki.get("actor")), ep)
    assert [r["update"] for r in h] == [1, 2] and all(r["workers"] == 1 for r in h)
    if pki:  # a client without a certificate (mTLS), or with one from another CA, is refused at open
        from nav_common.transport.security import Tls

        other = make_test_pki(tmp_path / "other", clients=("actor",))["actor"]
        for tls in (Tls(pki["actor"].ca), Tls(pki["actor"].ca, other.cert, other.key, mtls=True)):
            path = write_json5(tmp_path / "intruder.json5", client_config(ep, "actor", PW["actor"], tls=tls))
            with pytest.raises(BusError):
                Bus.open(zenoh_config("client", None, path))


def test_per_actor_users_put_only_on_their_own_chunk_key(tmp_path):
    """make-acl's one user per actor: a0 (worker w0) cannot put on w1's chunk or metrics key (never arrives,
    neither at the router nor at the learner), while its own puts and w1's own arrive."""
    from nav_common.transport.security import main, read_credentials

    assert main(["make-acl", str(tmp_path / "acl"), "--actors", "2", "--run", RUN]) == 0
    users = tmp_path / "acl" / "credentials.txt"
    pw = read_credentials(users)
    assert sorted(pw) == ["actor-w0", "actor-w1", "eval", "learner", "viewer"] and users.stat().st_mode & 0o077 == 0
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = router_config(ep, users, tmp_path / "acl" / "acl.json5")
    opened = [Bus.open(zenoh_config("router", None, write_json5(tmp_path / "router.json5", cfg)))]
    try:
        for user in ("learner", "actor-w0", "actor-w1"):
            path = write_json5(tmp_path / f"{user}.json5", client_config(ep, user, pw[user]))
            opened.append(Bus.open(zenoh_config("client", None, path)))
        router, learner, a0, a1 = opened
        spy_local, spy = router.fifo(f"nav/{RUN}/**", 64), learner.fifo(f"nav/{RUN}/**", 64)
        time.sleep(0.8)  # declarations reach the router
        a0.put(keys.chunk(RUN, "w1"), b"denied a0")
        a0.put(keys.metrics(RUN, "w1"), b"denied a0")
        a0.put(keys.chunk(RUN, "w0"), b"allowed a0")
        a1.put(keys.chunk(RUN, "w1"), b"allowed a1")
        time.sleep(0.8)
        for s in (spy_local, spy):
            assert sorted(drain(s)) == [(keys.chunk(RUN, "w0"), b"allowed a0"), (keys.chunk(RUN, "w1"), b"allowed a1")]
    finally:
        for b in reversed(opened):
            b.close()


def test_short_training_under_the_per_actor_acl(tmp_path, episodes):
    """The per-actor rules are not too tight: worker w0 trains two updates as user actor-w0."""
    from nav_common.transport.security import make_acl, read_credentials

    acl, users = make_acl(tmp_path / "acl", actors=1)
    ep = f"tcp/127.0.0.1:{free_port()}"
    actor_cfg = client_config(ep, "actor-w0", read_credentials(users)["actor-w0"])
    h = _train(tmp_path, episodes, router_config(ep, users, acl), actor_cfg, ep)
    assert [r["update"] for r in h] == [1, 2] and all(r["worker_ids"] == "w0" for r in h)
