"""Multi-host on one machine: network namespaces stand in for hosts, veth pairs for their links.

    sudo python bench/netns.py [--updates 8] [--delays 0,1,10]       # SPS of a 2-host PPO run per added delay

Topology (`Lab`): host "L" (the learner) and actor hosts "A1", "A2", ...; each actor host has its own veth pair to
L with addresses 10.<o>.<i>.2 (actor side) and 10.<o>.<i>.1 (L side), <o> random per lab, names unique per run
(prefix nf<pid><hex>), so parallel runs never meet. Only those addresses and each namespace's loopback are ever
targeted. Lab.close() kills every process it started (their process groups, then anything left inside its
namespaces) and deletes the namespaces (which deletes their veths), also after a failure.

Added latency: `tc netem` on both ends of every link when the kernel has it (sch_netem); otherwise a delaying
TCP relay (`--relay`, below) in L in front of the learner's port, holding every byte `delay` ms in each
direction (RTT + 2 x delay, as netem on both ends). The JSON says which was used.

Prints one JSON line: per delay, the learner's median SPS over the timed updates (after --warmup), the median
over --rounds interleaved rounds, and the ratio to the first delay's (all measured in one run).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class Unavailable(RuntimeError):
    """This machine cannot build the lab (not root, no `ip netns`, no netem): the message says which."""


def unavailable_reason() -> str | None:
    """None when network namespaces work here, else why not (tests skip with it)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    probe = f"nfprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()[:120]}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


class Lab:
    """Namespaces L, A1..An joined to L by veth pairs; processes started inside them; close() undoes all."""

    def __init__(self, actor_hosts: int = 2, logdir: str | Path | None = None):
        why = unavailable_reason()
        if why:
            raise Unavailable(why)
        self.tag = f"nf{os.getpid() % 100000}{secrets.token_hex(2)}"
        self.octet = 100 + secrets.randbelow(150)
        self.hosts = ["L"] + [f"A{i}" for i in range(1, actor_hosts + 1)]
        self.logdir = Path(logdir or tempfile.mkdtemp(prefix="netns-"))
        from nav_common.procs import Supervisor, checkout_env

        self.sup = Supervisor(env=checkout_env())  # the one supervisor: children in their own process groups
        self.procs: dict[str, subprocess.Popen] = self.sup.procs
        self.made: list[str] = []
        try:
            for h in self.hosts:
                _ip("netns", "add", self.ns(h))
                self.made.append(self.ns(h))
                _ip("-n", self.ns(h), "link", "set", "lo", "up")
            for i in range(1, actor_hosts + 1):
                a, b = self.veth(i)
                _ip("link", "add", a, "type", "veth", "peer", "name", b)
                _ip("link", "set", a, "netns", self.ns("L"))
                _ip("link", "set", b, "netns", self.ns(f"A{i}"))
                _ip("-n", self.ns("L"), "addr", "add", f"{self.learner_addr(i)}/24", "dev", a)
                _ip("-n", self.ns(f"A{i}"), "addr", "add", f"{self.host_addr(i)}/24", "dev", b)
                _ip("-n", self.ns("L"), "link", "set", a, "up")
                _ip("-n", self.ns(f"A{i}"), "link", "set", b, "up")
        except BaseException:
            self.close()
            raise

    # ---- names and addresses --------------------------------------------------------------------------------
    def ns(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def veth(self, i: int) -> tuple[str, str]:
        return f"{self.tag}{i}l", f"{self.tag}{i}a"  # (L side, actor side), <= 15 chars

    def learner_addr(self, i: int) -> str:
        """L's address on the link to actor host i."""
        return f"10.{self.octet}.{i}.1"

    def host_addr(self, i: int) -> str:
        return f"10.{self.octet}.{i}.2"

    # ---- processes ------------------------------------------------------------------------------------------
    def start(self, name: str, host: str, argv: list[str]) -> subprocess.Popen:
        """`argv` inside host's namespace, its own process group, output to <logdir>/<name>.log."""
        return self.sup.start(name, argv, log=self.logdir / f"{name}.log", mode="w",
                              prefix=["ip", "netns", "exec", self.ns(host)])

    def log(self, name: str) -> str:
        return (self.logdir / f"{name}.log").read_text(errors="replace")

    def stop(self, name: str, timeout: float = 20.0) -> int | None:
        """SIGTERM the process group, SIGKILL it after `timeout`; the exit code (None if it had to be killed)."""
        code = self.sup.stop(name, term_s=timeout, kill_s=10)
        self.procs.pop(name)
        return code

    # ---- links --------------------------------------------------------------------------------------------
    def set_link(self, i: int, up: bool) -> None:
        """Plug / unplug actor host i's cable (its veth end; the L end loses carrier with it)."""
        _ip("-n", self.ns(f"A{i}"), "link", "set", self.veth(i)[1], "up" if up else "down")

    def netem(self, delay_ms: float) -> None:
        """`tc netem delay` on both ends of every link (0: remove); Unavailable if the kernel lacks netem."""
        for i in range(1, len(self.hosts)):
            for host, dev in (("L", self.veth(i)[0]), (f"A{i}", self.veth(i)[1])):
                subprocess.run(["ip", "netns", "exec", self.ns(host), "tc", "qdisc", "del", "dev", dev, "root"],
                               capture_output=True)
                if delay_ms > 0:
                    r = subprocess.run(["ip", "netns", "exec", self.ns(host), "tc", "qdisc", "add", "dev", dev,
                                        "root", "netem", "delay", f"{delay_ms}ms"], capture_output=True, text=True)
                    if r.returncode != 0:
                        raise Unavailable(f"tc netem: {r.stderr.strip()[:100]}")

    def close(self) -> None:
        for name in list(self.procs):
            self.stop(name, timeout=10)
        for ns in self.made:  # anything still inside our namespaces was started by this lab
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            _ip("netns", "del", ns, check=False)
        self.made = []

    def __enter__(self) -> "Lab":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- the pieces of a run --------------------------------------------------------------------------------------
def write_zenoh(path: Path, mode: str, endpoints: list[str], lease_ms: int = 10000) -> Path:
    """A json5 for one role: listen (router) or connect (client) endpoints and the lease."""
    key = "listen" if mode == "router" else "connect"
    path.write_text(json.dumps({"mode": mode, key: {"endpoints": endpoints}, "scouting": {"multicast": {"enabled": False}},
                                "transport": {"link": {"tx": {"lease": lease_ms, "keep_alive": 4}}}}, indent=2))
    return path


def learner_argv(run: str, out: Path, zcfg: Path, updates: int, min_workers: int, envs: int = 2, T: int = 16,
                 res: int = 32, hidden: int = 32, extra: list[str] | None = None) -> list[str]:
    """A small PPO nav-learner (CPU-sized so a test stays short)."""
    return [sys.executable, "-m", "nav_learner.learner_cli", "--num_envs", str(envs), "--num_updates", str(updates),
            "--ppo.rollout_steps", str(T), "--ppo.epochs", "1", "--policy.hidden", str(hidden),
            "--env.camera.width", str(res), "--env.camera.height", str(res),
            "--env.max_steps", "60", "--episodes_per_scene", "8", "--no-progress", "--log_every", "1000",
            "--service.run", run, "--service.out", str(out), "--service.zenoh_config", str(zcfg),
            "--service.min_workers", str(min_workers), "--service.start_workers", str(min_workers),
            "--service.checkpoint_every", "0", *(extra or [])]


def actor_argv(run: str, connect: str, prefix: str, workers: int = 1, zcfg: Path | None = None) -> list[str]:
    return [sys.executable, "-m", "nav_actors.main", "--workers", str(workers), "--run", run, "--connect", connect,
            "--id-prefix", prefix, *(["--zenoh-config", str(zcfg)] if zcfg else [])]


def rows(out: Path) -> list[dict]:
    from nav_common.files import read_jsonl

    return read_jsonl(out / "log.jsonl")


def wait_rows(out: Path, pred, timeout: float, lab: Lab | None = None, what: str = "rows") -> list[dict]:
    """Poll the learner's log.jsonl until pred(rows) holds; a dead learner or the timeout raises with its log."""
    deadline = time.monotonic() + timeout
    while True:
        r = rows(out)
        if pred(r):
            return r
        learner = lab.procs.get("learner") if lab else None
        if (learner is not None and learner.poll() is not None and not pred(rows(out))) or time.monotonic() > deadline:
            tail = lab.log("learner")[-1500:] if lab else ""
            raise AssertionError(f"timed out / learner gone waiting for {what}; rows={len(r)}; log tail:\n{tail}")
        time.sleep(0.2)


# ---- a delaying TCP relay (when netem is unavailable) ---------------------------------------------------------
async def _pipe(reader, writer, delay_s: float) -> None:
    q: asyncio.Queue = asyncio.Queue()

    async def send():
        while (item := await q.get()) is not None:
            due, data = item
            if (wait := due - time.monotonic()) > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()

    task = asyncio.create_task(send())
    while data := await reader.read(1 << 16):
        q.put_nowait((time.monotonic() + delay_s, data))
    q.put_nowait(None)
    await task


async def _relay(listen_host: str, listen_port: int, target_host: str, target_port: int, delay_s: float) -> None:
    async def handle(r1, w1):
        r2, w2 = await asyncio.open_connection(target_host, target_port)
        await asyncio.gather(_pipe(r1, w2, delay_s), _pipe(r2, w1, delay_s), return_exceptions=True)

    server = await asyncio.start_server(handle, listen_host, listen_port)
    async with server:
        await server.serve_forever()


def relay_main(spec: str) -> None:
    """--relay LISTEN_HOST:PORT,TARGET_HOST:PORT,DELAY_MS"""
    a, b, d = spec.split(",")
    (lh, lp), (th, tp) = a.rsplit(":", 1), b.rsplit(":", 1)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    asyncio.run(_relay(lh, int(lp), th, int(tp), float(d) / 1000.0))


# ---- the benchmark ----------------------------------------------------------------------------------------------
def run_once(lab: Lab, delay_ms: float, a, use_netem: bool) -> dict:
    run = f"b{secrets.token_hex(3)}"
    out = lab.logdir / run
    port, rport = 7447, 7500
    if use_netem:
        lab.netem(delay_ms)
        eps = [f"tcp/{lab.learner_addr(i)}:{port}" for i in (1, 2)]
        zl = write_zenoh(lab.logdir / f"{run}-l.json5", "router", eps)
        targets = eps
    else:  # learner on L's loopback; relays on the veth addresses add the delay
        zl = write_zenoh(lab.logdir / f"{run}-l.json5", "router", [f"tcp/127.0.0.1:{port}"])
        targets = []
        for i in (1, 2):
            lab.start(f"relay{i}", "L", [sys.executable, str(Path(__file__).resolve()), "--relay",
                                          f"{lab.learner_addr(i)}:{rport},127.0.0.1:{port},{delay_ms}"])
            targets.append(f"tcp/{lab.learner_addr(i)}:{rport}")
    try:
        lab.start("learner", "L", learner_argv(run, out, zl, a.warmup + a.updates, 2, envs=a.envs, T=a.T,
                                               res=a.res, hidden=a.hidden))
        for i in (1, 2):
            lab.start(f"actor{i}", f"A{i}", actor_argv(run, targets[i - 1], f"a{i}w", workers=a.workers))
        r = wait_rows(out, lambda r: len(r) >= a.warmup + a.updates, a.timeout, lab, "the benchmark's updates")
    finally:
        for name in [n for n in lab.procs]:
            lab.stop(name)
        if use_netem:
            lab.netem(0)
    timed = sorted(x["sps"] for x in r[a.warmup:a.warmup + a.updates])
    return {"delay_ms": delay_ms, "sps": round(timed[len(timed) // 2], 1),
            "cycle_s": round(sorted(x["cycle_s"] for x in r[a.warmup:])[a.updates // 2], 4),
            "workers": min(x["workers"] for x in r[a.warmup:])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delays", default="0,1,10", help="added one-way delays in ms, comma-separated")
    ap.add_argument("--updates", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1, help="actor workers per host")
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--T", type=int, default=32)
    ap.add_argument("--res", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--timeout", type=float, default=300)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds over the delays; medians reported")
    ap.add_argument("--relay", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.relay:
        relay_main(a.relay)
        return 0
    try:
        lab = Lab(2)
    except Unavailable as e:
        print(json.dumps({"skipped": str(e)}))
        return 0
    with lab:
        try:
            lab.netem(1)
            lab.netem(0)
            use_netem, how = True, "tc netem on both ends of each veth"
        except Unavailable as e:
            use_netem, how = False, f"delaying TCP relay in the learner's namespace ({e})"
        delays = [float(d) for d in a.delays.split(",")]
        rounds = [[run_once(lab, d, a, use_netem) for d in delays] for _ in range(a.rounds)]  # interleaved
    results = []
    for i in range(len(delays)):
        runs = sorted((r[i] for r in rounds), key=lambda x: x["sps"])
        results.append({**runs[len(runs) // 2], "sps_rounds": [x["sps"] for x in runs]})
    base = results[0]["sps"]
    for r in results:
        r["ratio_to_first"] = round(r["sps"] / base, 3)
    print(json.dumps({"delay_method": how, "hosts": 2, "workers_per_host": a.workers,
                      "steps_per_update": 2 * a.workers * a.envs * a.T, "results": results,
                      "load_avg": os.getloadavg()[0]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
