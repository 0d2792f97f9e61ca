"""Access control and TLS for navfleet's zenoh sessions: config building, role config files, a test PKI.

Three layers, all zenoh's own (eclipse-zenoh 1.10, see shared/DESIGN.md):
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
from pathlib import Path

import zenoh

ROLES = ("learner", "actor", "eval", "viewer")
DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
ACL_FILE = DEPLOY / "acl.json5"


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
    """python -m nav_common.transport.security make-pki DIR [--names HOST ...] [--clients ROLE ...]"""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m nav_common.transport.security",
                                 description="Make a CA and certificates for a navfleet test cluster (openssl).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("make-pki", help="ca.pem, router.pem/-key.pem and <client>.pem/-key.pem under DIR")
    p.add_argument("dir")
    p.add_argument("--names", nargs="+", default=["localhost", "127.0.0.1"], help="the router's host names / IPs")
    p.add_argument("--clients", nargs="+", default=list(ROLES), help="one client certificate per name")
    p.add_argument("--days", type=int, default=30)
    a = ap.parse_args(argv)
    try:
        made = make_test_pki(a.dir, a.names, a.clients, a.days)
    except (SecurityError, OSError) as e:
        print(f"make-pki: error: {e}", file=sys.stderr)
        return 2
    for name, t in made.items():
        print(f"{name}: cert {t.cert} key {t.key} (CA {t.ca})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
