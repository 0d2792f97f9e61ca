"""Access control and TLS for navfleet's zenoh sessions: config building, role config files, a test PKI.

Three layers, all zenoh's own (eclipse-zenoh 1.10; docs/hardening.md):
- usr/pwd authentication: each process logs in as its role (learner, actor, eval, viewer); the router checks
  the `user:password` lines of its dictionary file (deploy/zenoh/credentials.example.txt) and refuses the rest.
- access control on the router by user name: deploy/zenoh/acl.json5 (deny by default; an actor may put chunks
  and read weights/control, never put weights/control; eval only reads checkpoint announcements; a viewer only
  reads metrics). Zenoh drops a denied message at the router: the put "succeeds" at the sender and never arrives.
- TLS between hosts, mutual TLS optionally (`tls/host:port` endpoints): the router presents a certificate
  signed by the cluster CA; with mtls every client must present one too, and one without is refused at open.

Every navfleet process takes one zenoh json5 file (--service.zenoh_config, nav-actor/nav-eval --zenoh-config,
their settings win), so security is configuration, not code: `router_config` / `client_config` build those
files' contents, `write_json5` writes them, `make_test_pki` makes a CA and certificates with the openssl CLI.
"""
from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
import secrets
import argparse
import sys

import zenoh

from nav_common.transport import keys

ROLES = ("learner", "actor", "eval", "viewer")
# Package data (a copy of deploy/zenoh/acl.json5; tests/cli/test_deploy_zenoh.py keeps them equal), so make-acl and
# router_config work from an installed wheel, not only from a checkout.
ACL_FILE = Path(str(resources.files(__package__).joinpath("acl.json5")))
K8S_MOUNT = "/etc/navfleet/zenoh"  # where deploy/k8s/*.yaml mount the navfleet-zenoh Secret


class SecurityError(ValueError):
    """A security setting cannot be used; the message says which file or value and how to fix it."""


@dataclass
class Tls:
    """Files of one process: the cluster CA, and its own certificate + key (a client needs them only for mTLS)."""
    ca: str
    cert: str | None = None
    key: str | None = None
    mtls: bool = False  # router: demand client certificates; client: present its own


def read_block(path: str | Path, key: str) -> dict:
    """One top-level block (e.g. "access_control") of a zenoh json5 file, as a dict."""
    try:
        block = json.loads(zenoh.Config.from_file(str(path)).get_json(key))
    except Exception as e:  # zenoh raises ZError with a multi-line message
        raise SecurityError(f"cannot read {key} from {path}: {str(e).splitlines()[0][:160]}") from None
    if not isinstance(block, dict):
        raise SecurityError(f"{path} has no {key} block")
    return block


def _tls(tls: Tls, router: bool) -> dict:
    for f in (tls.ca, tls.cert, tls.key):
        if f is not None and not Path(f).is_file():
            raise SecurityError(f"TLS file {f} does not exist (make_test_pki makes a test set)")
    block: dict = {"root_ca_certificate": str(tls.ca), "enable_mtls": bool(tls.mtls)}
    if router:
        if not (tls.cert and tls.key):
            raise SecurityError("a TLS router needs its certificate and private key")
        block.update(listen_certificate=str(tls.cert), listen_private_key=str(tls.key))
    elif tls.mtls:
        if not (tls.cert and tls.key):
            raise SecurityError("a mutual-TLS client needs its own certificate and private key")
        block.update(connect_certificate=str(tls.cert), connect_private_key=str(tls.key))
    return {"transport": {"link": {"tls": block}}}


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def router_config(endpoint: str, users_file: str | Path | None = None, acl: str | Path | None = ACL_FILE,
                  tls: Tls | None = None) -> dict:
    """The router's json5 contents: listen on `endpoint`, check usr/pwd against `users_file`, enforce `acl`."""
    cfg: dict = {"mode": "router", "listen": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}}
    if users_file is not None:
        if not Path(users_file).is_file():
            raise SecurityError(f"credentials file {users_file} does not exist (lines user:password)")
        cfg["transport"] = {"auth": {"usrpwd": {"dictionary_file": str(users_file)}}}
    if acl is not None:
        cfg["access_control"] = read_block(acl, "access_control")
    if tls is not None:
        cfg = _merge(cfg, _tls(tls, router=True))
    return cfg


def client_config(endpoint: str, user: str | None = None, password: str | None = None,
                  tls: Tls | None = None) -> dict:
    """A client's json5 contents: connect to `endpoint` as `user` (a role name in the router's dictionary)."""
    cfg: dict = {"mode": "client", "connect": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}}
    if user is not None:
        cfg["transport"] = {"auth": {"usrpwd": {"user": user, "password": password or ""}}}
    if tls is not None:
        cfg = _merge(cfg, _tls(tls, router=False))
    return cfg


def write_json5(path: str | Path, cfg: dict) -> Path:
    """JSON is json5: zenoh.Config.from_file reads it back."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(cfg, indent=2) + "\n")
    return path


def read_credentials(path: str | Path) -> dict[str, str]:
    """{user: password} of a `user:password` dictionary file."""
    out = {}
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        if line.strip():
            user, sep, pw = line.partition(":")
            if not sep or not user:
                raise SecurityError(f"{path}:{i}: not a user:password line")
            out[user] = pw
    return out


SHARED_ACTOR_RULES = ("actor-routes", "actor-read", "actor-receive", "actor-query", "actor-reply")


def actor_ids(actors: int, per_actor: int = 1, prefix: str = "w") -> list[list[str]]:
    """The worker ids of each actor user: nav-actor --workers per_actor --id-prefix prefix --first-index i*per_actor
    names its workers <prefix><i*per_actor> ... <prefix><i*per_actor + per_actor - 1>."""
    if actors < 1 or per_actor < 1:
        raise SecurityError(f"--actors {actors} and --workers-per-actor {per_actor} must be >= 1")
    return [[keys.check_id(f"{prefix}{i * per_actor + j}", "--id-prefix") for j in range(per_actor)]
            for i in range(actors)]


def per_actor_acl(actors: int, per_actor: int = 1, prefix: str = "w", run: str = "*",
                  base: str | Path = ACL_FILE) -> tuple[dict, list[str]]:
    """deploy/zenoh/acl.json5 with one user per actor (actor-<first worker id>) instead of the shared "actor":
    each may put only on nav/<run>/chunk/<its ids> and nav/<run>/metrics/<its ids> and declare only its own
    liveliness tokens; reading weights/control and querying spec/weights stay as for the shared role.
    Returns (the access_control block, the actor user names)."""
    acl = read_block(base, "access_control")
    r = "*" if run == "*" else keys.check_id(run, "--run")
    rules = [x for x in acl["rules"] if x["id"] not in ("actor-put", "actor-alive")]
    subjects = [x for x in acl["subjects"] if x["id"] != "actor"]
    policies = [x for x in acl["policies"] if x["subjects"] != ["actor"]]
    users = []
    for ids in actor_ids(actors, per_actor, prefix):
        user = f"actor-{ids[0]}"
        users.append(user)
        own = [f"nav/{r}/{what}/{i}" for i in ids for what in ("chunk", "metrics")]
        rules += [{"id": f"{user}-put", "permission": "allow", "flows": ["ingress"], "messages": ["put"], "key_exprs": own},
                  {"id": f"{user}-alive", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
                   "key_exprs": [f"nav/{r}/alive/actor/{i}" for i in ids]}]
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"subjects": [user], "rules": [f"{user}-put", f"{user}-alive", *SHARED_ACTOR_RULES]})
    return {**acl, "rules": rules, "subjects": subjects, "policies": policies}, users


def make_acl(folder: str | Path, actors: int, per_actor: int = 1, prefix: str = "w", run: str = "*") -> tuple[Path, Path]:
    """folder/acl.json5 (per_actor_acl) and folder/credentials.txt (user:password, random passwords, mode 600)
    for learner, eval, viewer and every actor user. Returns their paths."""

    acl, users = per_actor_acl(actors, per_actor, prefix, run)
    d = Path(folder)
    path = write_json5(d / "acl.json5", {"access_control": acl})
    creds = d / "credentials.txt"
    creds.touch()
    creds.chmod(0o600)  # passwords: the owner only
    creds.write_text("".join(f"{u}:{secrets.token_urlsafe(18)}\n" for u in ("learner", "eval", "viewer", *users)))
    return path, creds


def k8s_secret(actor_endpoint: str = "tcp/nav-learner:7447", pki: str | Path | None = None,
               name: str = "navfleet-zenoh") -> tuple[dict, dict[str, str]]:
    """The navfleet-zenoh Secret that deploy/k8s/*.yaml mount at K8S_MOUNT (all of it secret: each client file
    holds its password): credentials.txt (random passwords), learner-router.json5 (usr/pwd + the ACL), actor.json5
    and evaluator.json5 (clients logging in as actor / eval). With `pki` (a make-pki folder whose router
    certificate names the Service, e.g. --names nav-learner) the router listens on tls/ and the clients check it
    against ca.pem. Returns (the manifest, the credentials)."""

    creds = {u: secrets.token_urlsafe(18) for u in ROLES}
    m, files = K8S_MOUNT, {}
    tls = {}
    if pki is not None:
        d = Path(pki)
        for f in ("ca.pem", "router.pem", "router-key.pem"):
            if not (d / f).is_file():
                raise SecurityError(f"{d / f} does not exist (make it with make-pki {d} --names nav-learner)")
            files[f] = (d / f).read_text()
        tls = {"router": Tls(f"{m}/ca.pem", f"{m}/router.pem", f"{m}/router-key.pem"), "client": Tls(f"{m}/ca.pem")}
    scheme = "tls" if tls else "tcp"
    endpoint = actor_endpoint.replace("tcp/", f"{scheme}/", 1)
    files["credentials.txt"] = "".join(f"{u}:{p}\n" for u, p in creds.items())
    router = router_config(f"{scheme}/0.0.0.0:7447", None, ACL_FILE)
    router = _merge(router, {"transport": {"auth": {"usrpwd": {"dictionary_file": f"{m}/credentials.txt"}}}})
    if tls:
        router = _merge(router, {"transport": {"link": {"tls": {
            "root_ca_certificate": tls["router"].ca, "listen_certificate": tls["router"].cert,
            "listen_private_key": tls["router"].key, "enable_mtls": False}}}})
    files["learner-router.json5"] = json.dumps(router, indent=1)
    for fname, user in (("actor.json5", "actor"), ("evaluator.json5", "eval")):
        client = client_config(endpoint, user, creds[user])
        if tls:
            client = _merge(client, {"transport": {"link": {"tls": {"root_ca_certificate": tls["client"].ca}}}})
        files[fname] = json.dumps(client, indent=1)
    manifest = {"apiVersion": "v1", "kind": "Secret", "metadata": {"name": name, "labels": {"app": "navfleet"}},
                "type": "Opaque", "stringData": files}
    return manifest, creds


def _openssl(*args: str) -> None:
    p = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if p.returncode != 0:
        raise SecurityError(f"openssl {args[0]} failed: {(p.stderr or p.stdout).strip().splitlines()[-1][:160]}")


def make_test_pki(folder: str | Path, server_names=("localhost", "127.0.0.1"), clients=ROLES,
                  days: int = 30) -> dict[str, Tls]:
    """A CA plus one router certificate (SAN = server_names) and one client certificate per name in `clients`,
    under `folder` (ca.pem, router.pem/-key.pem, <client>.pem/-key.pem). For test clusters, not production:
    the CA key sits beside the certificates. Returns {"router": Tls, <client>: Tls} (mtls set on all)."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    ca, ca_key = d / "ca.pem", d / "ca-key.pem"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
             str(ca_key), "-out", str(ca), "-days", str(days), "-subj", "/CN=navfleet test CA")
    out = {}
    for name in ("router", *clients):
        key, csr, cert, ext = d / f"{name}-key.pem", d / f"{name}.csr", d / f"{name}.pem", d / f"{name}.ext"
        sans = ",".join(f"IP:{n}" if n.replace(".", "").isdigit() else f"DNS:{n}" for n in server_names)
        ext.write_text(f"subjectAltName={sans if name == 'router' else 'DNS:' + name}\n"
                       f"extendedKeyUsage={'serverAuth' if name == 'router' else 'clientAuth'}\n")
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key),
                 "-out", str(csr), "-subj", f"/CN={name}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key), "-CAcreateserial",
                 "-out", str(cert), "-days", str(days), "-extfile", str(ext))
        out[name] = Tls(str(ca), str(cert), str(key), mtls=True)
    return out


def main(argv: list[str] | None = None) -> int:
    """python -m nav_common.transport.security make-pki DIR [--names HOST ...] [--clients ROLE ...]
    python -m nav_common.transport.security make-acl DIR --actors N [--workers-per-actor K] [--run ID]"""

    ap = argparse.ArgumentParser(prog="python -m nav_common.transport.security",
                                 description="Make a CA and certificates for a navfleet test cluster (openssl), or "
                                             "an ACL with one zenoh user per actor.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("make-pki", help="ca.pem, router.pem/-key.pem and <client>.pem/-key.pem under DIR")
    p.add_argument("dir")
    p.add_argument("--names", nargs="+", default=["localhost", "127.0.0.1"], help="the router's host names / IPs")
    p.add_argument("--clients", nargs="+", default=list(ROLES), help="one client certificate per name")
    p.add_argument("--days", type=int, default=30)
    q = sub.add_parser("make-acl", help="DIR/acl.json5 + DIR/credentials.txt: one zenoh user per actor")
    q.add_argument("dir")
    q.add_argument("--actors", type=int, required=True, help="actor users (one nav-actor process each)")
    q.add_argument("--workers-per-actor", type=int, default=1, help="that nav-actor's --workers")
    q.add_argument("--id-prefix", default="w", help="nav-actor's --id-prefix")
    q.add_argument("--run", default="*", help="the run id the keys are limited to (default: any run)")
    k = sub.add_parser("make-k8s-secret", help="FILE: the navfleet-zenoh Secret deploy/k8s/*.yaml mount "
                                               "(usr/pwd + ACL; TLS with --pki)")
    k.add_argument("file", help="where to write the manifest (JSON; kubectl apply -f FILE)")
    k.add_argument("--pki", default=None, help="a make-pki folder (router certificate for nav-learner): TLS")
    k.add_argument("--endpoint", default="tcp/nav-learner:7447", help="the learner Service the clients connect to")
    a = ap.parse_args(argv)
    try:
        if a.cmd == "make-k8s-secret":
            manifest, _ = k8s_secret(a.endpoint, a.pki)
            out = Path(a.file)
            out.touch()
            out.chmod(0o600)  # passwords: the owner only
            out.write_text(json.dumps(manifest, indent=1) + "\n")
            print(f"{out}: kubectl apply -f {out} (then delete the file); the pods use it at their next start")
            return 0
        if a.cmd == "make-acl":
            acl, creds = make_acl(a.dir, a.actors, a.workers_per_actor, a.id_prefix, a.run)
            k = a.workers_per_actor
            print(f"{acl}: one user per actor; {creds}: their passwords (keep it private). Actor i runs "
                  f"nav-actor --workers {k} --id-prefix {a.id_prefix} --first-index <i*{k}> "
                  f"--user actor-{a.id_prefix}<i*{k}> --password <its line>")
            return 0
        made = make_test_pki(a.dir, a.names, a.clients, a.days)
    except (SecurityError, ValueError, OSError) as e:
        print(f"{a.cmd}: error: {e}", file=sys.stderr)
        return 2
    for name, t in made.items():
        print(f"{name}: cert {t.cert} key {t.key} (CA {t.ca})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
