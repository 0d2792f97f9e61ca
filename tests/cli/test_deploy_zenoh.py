"""deploy/zenoh/*.json5 and nav-router: every role's file parses and opens a real zenoh session on loopback (its
endpoints swapped for free loopback ports), a learner-router <- rack router <- actor chain carries a sample,
and nav-router starts, routes, and exits 0 on SIGTERM."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from nav_common.cli.errors import UsageError
from nav_common.cli.router import router_config
from nav_common.transport.bus import Bus, free_port, zenoh_config

ZDIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
ROLES = {"learner-router.json5": "router", "router.json5": "router", "actor.json5": "client",
         "evaluator.json5": "client"}


def load(name: str, listen: str | None = None, connect: str | None = None) -> zenoh.Config:
    cfg = zenoh_config(ROLES[name], None, ZDIR / name)
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps([connect]))
    return cfg


def test_every_role_file_parses_with_the_settings_it_documents():
    assert sorted(p.name for p in ZDIR.glob("*.json5") if p.name in ROLES) == sorted(ROLES)
    for name, mode in ROLES.items():
        cfg = zenoh_config(mode, "tcp/127.0.0.1:1", ZDIR / name)
        assert json.loads(cfg.get_json("mode")) == mode
        assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
        wbc = "transport/link/tx/queue/congestion_control/block/wait_before_close"
        assert json.loads(cfg.get_json(wbc)) >= 60_000_000, name
        if mode == "client":  # left out so --connect / NAVFLEET_CONNECT supply the router
            assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    # a router file's own endpoints win over a CLI default (--service.endpoint)
    lr = zenoh_config("router", "tcp/127.0.0.1:1", ZDIR / "learner-router.json5")
    assert json.loads(lr.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert json.loads(load("router.json5").get_json("connect/endpoints")) == ["tcp/LEARNER_HOST:7447"]


def test_learner_router_rack_router_actor_and_evaluator_open_and_route():
    up, rack = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    opened = []
    try:
        for cfg in (load("learner-router.json5", listen=up), load("router.json5", listen=rack, connect=up),
                    load("actor.json5", connect=rack), load("evaluator.json5", connect=up)):
            opened.append(Bus.open(cfg, retry_s=5))
        learner, _, actor, evaluator = opened
        subs = [learner.fifo("nav/t/chunks/*"), evaluator.fifo("nav/t/chunks/*")]
        pub = actor.publisher("nav/t/chunks/w0")
        deadline, got = time.monotonic() + 10, [None, None]
        while None in got and time.monotonic() < deadline:  # routes settle after the declarations propagate
            pub.put(b"hello")
            time.sleep(0.1)
            got = [g if g is not None else s.try_recv() for g, s in zip(got, subs)]
        assert all(g is not None and g.payload.to_bytes() == b"hello" for g in got)
    finally:
        for b in reversed(opened):
            b.close()


def test_router_config_flags_and_file():
    cfg = router_config(["tcp/127.0.0.1:9"], ["tcp/127.0.0.1:8"], None)
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:8"]
    # explicit flags replace the file's endpoints (the file's LEARNER_HOST placeholder is then never used)
    cfg = router_config(["tcp/127.0.0.1:9"], ["tcp/127.0.0.1:8"], str(ZDIR / "router.json5"))
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:8"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False  # the file's other settings stay
    # no flags: the file's endpoints (checked: its placeholder does not resolve)
    with pytest.raises(UsageError, match="LEARNER_HOST does not resolve"):
        router_config([], [], str(ZDIR / "router.json5"))
    cfg = router_config([], [], str(ZDIR / "router.json5"), resolve=False)
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7448"]


def _router(*args):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    return subprocess.Popen([sys.executable, "-m", "nav_common.cli.router", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)


def test_nav_router_routes_and_stops_cleanly_on_sigterm():
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = _router("--listen", ep)
    try:
        assert p.stdout.readline().startswith(f"nav-router: listening on {ep}")
        with Bus.open(zenoh_config("client", ep)) as a, Bus.open(zenoh_config("client", ep)) as b:
            sub = b.fifo("nav/t/x")
            time.sleep(0.3)
            a.put("nav/t/x", b"via router")
            s = sub.recv()
            assert s.payload.to_bytes() == b"via router"
        p.send_signal(signal.SIGTERM)
        assert p.wait(20) == 0
        assert "stopped" in p.stdout.read()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.mark.parametrize("args, needle", [
    (["--zenoh-config", "/nonexistent.json5"], "cannot read zenoh config"),
    (["--zenoh-config", str(ZDIR / "actor.json5")], "mode must be \"router\""),
    (["--listen", "bogus/endpoint"], "cannot listen on bogus/endpoint"),
    (["--listen", "bogus:endpoint"], "is not an endpoint: use <protocol>/<host>:<port>"),
    (["--listen", "tcp/0.0.0.0:99999"], "needs a host and a port"),
    (["--connect", "tcp/LEARNER_HOST:7447"], "host LEARNER_HOST does not resolve"),
    (["--zenoh-config", str(ZDIR / "router.json5")], "LEARNER_HOST does not resolve"),
])
def test_nav_router_bad_input_is_one_line(args, needle):
    p = _router(*args)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and needle in err and len(err.strip().splitlines()) == 1, err


def test_acl_package_data_is_deploy_acl_and_make_acl_runs_outside_a_checkout(tmp_path):
    """make-acl reads its base ACL from package data (a copy of deploy/zenoh/acl.json5, kept equal here), so
    it works where only the installed package is: here nav_common alone copied to a folder, no deploy/."""
    import shutil
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    assert (root / "deploy/zenoh/acl.json5").read_bytes() == (root / "nav_common/transport/acl.json5").read_bytes()
    site = tmp_path / "site"
    shutil.copytree(root / "nav_common", site / "nav_common", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(site)}
    p = subprocess.run([sys.executable, "-m", "nav_common.transport.security", "make-acl", str(tmp_path / "acl"),
                        "--actors", "2"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "actor-w1" in (tmp_path / "acl" / "acl.json5").read_text()


def test_k8s_secret_files_are_zenoh_configs_with_the_acl(tmp_path):
    import json as _json

    import zenoh

    from nav_common.transport.security import ACL_FILE, K8S_MOUNT, k8s_secret, read_block

    manifest, creds = k8s_secret()
    files = manifest["stringData"]
    assert set(files) == {"credentials.txt", "learner-router.json5", "actor.json5", "evaluator.json5"}
    router = zenoh.Config.from_json5(files["learner-router.json5"])
    assert _json.loads(router.get_json("access_control")) == read_block(ACL_FILE, "access_control")
    assert _json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == f"{K8S_MOUNT}/credentials.txt"
    for f, user in (("actor.json5", "actor"), ("evaluator.json5", "eval")):
        c = zenoh.Config.from_json5(files[f])
        assert _json.loads(c.get_json("transport/auth/usrpwd/user")) == user
        assert f"{user}:{creds[user]}" in files["credentials.txt"].splitlines()
        assert _json.loads(c.get_json("connect/endpoints")) == ["tcp/nav-learner:7447"]
