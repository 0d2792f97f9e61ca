"""Injected faults against real processes on loopback: hangs, deaths, torn writes, a full disk.

    python bench/faults.py [--only workers,ckpt_kill9,eval_restart,eval_reconnect,disk_full] [--kills 5] [--lease-ms 2000]

Each scenario starts its own tiny run (nav-learner = the router, in a subprocess; spawned actor workers) and
returns a dict; the last line is one JSON object {scenario: result}. tests/service/test_faults.py runs each briefly.

- workers (one run, three workers): kill9: a worker is killed with SIGKILL mid-rollout --kills times (a new
  one started each time); measured: seconds from the kill to the next update (must be < lease + 2 s).
  sigstop: a worker is SIGSTOPped (a hang, not a death); the learner keeps updating once the zenoh lease
  (--lease-ms, set in a json5 config file on both sides) drops it (measured, < lease + 2 s); after SIGCONT
  its stale chunk is dropped and counted (dropped_stale) and it rejoins (its id is back in worker_ids).
- ckpt_kill9: a process saving large checkpoints in a loop is killed with SIGKILL at random moments: the newest
  checkpoint file always loads (checksum) and --resume's choice is the newest intact one.
- eval_restart: checkpoints keep arriving while nav-eval --watch is killed with SIGKILL and restarted: every
  checkpoint is evaluated exactly once, in step order.
- eval_reconnect: nav-eval --watch --connect runs while the learner (its router) is killed with SIGKILL and
  restarted with --resume: nav-eval stays up, reconnects, and evaluates each new checkpoint exactly once.
- disk_full: the learner's run folder on a small tmpfs mounted under the scenario's temp folder (root only;
  the result says why it was skipped otherwise), filled while training: nav-learner stops with one line
  naming the problem, exit 2, tells the actors to stop, and the newest checkpoint is intact.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
import random

ROOT = Path(__file__).resolve().parents[1]
if not __package__:  # run as `python bench/faults.py`: the checkout's packages without an install
    sys.path.insert(0, str(ROOT))

from bench.fuzz import ENV, ROOM, learner_cmd, rows  # noqa: E402
from nav_actors.worker import WorkerArgs, worker_main  # noqa: E402
from nav_common.procs import Supervisor  # noqa: E402
from nav_common.transport.bus import free_port  # noqa: E402
from nav_common.agent.checkpoint import list_checkpoints, load_checkpoint  # noqa: E402
from nav_common.data.dataset import write_split  # noqa: E402
from nav_common.sim.scenes import SceneLibrary  # noqa: E402
from nav_learner.local_trainer import sample_episodes  # noqa: E402
from nav_common.transport import keys  # noqa: E402
from nav_common.transport.bus import Bus, LiveSet, zenoh_config  # noqa: E402

CTX = mp.get_context("spawn")


def lease_config(folder: Path, lease_ms: int, shm: bool | None = None) -> Path:
    """A zenoh json5 with a short lease, so a hung process leaves the live set quickly; shm: zenoh's shared-memory
    transport on / off explicitly (None: navfleet's default, off; on, each peer's 16 MB segment stays mapped in
    the router after it dies: nav_common/transport/bus.py)."""
    p = folder / "lease.json5"
    t = {"link": {"tx": {"lease": lease_ms, "keep_alive": 4}}}
    if shm is not None:
        t["shared_memory"] = {"enabled": shm}
    p.write_text(json.dumps({"transport": t}))
    return p


class Run:
    """nav-learner in a subprocess (and nav-eval, when a scenario starts one: `sup`, the one supervisor of
    nav_common/procs.py) + spawned workers; close() stops whatever is left."""

    def __init__(self, folder: Path, *extra: str, zcfg: Path | None = None, out: Path | None = None):
        self.endpoint, self.run = f"tcp/127.0.0.1:{free_port()}", f"f{os.getpid()}x{free_port()}"
        self.out, self.zcfg, self.folder = out or folder / "run", zcfg, folder
        self.err = folder / f"learner-{self.run}.err"
        flags = (["--service.zenoh_config", str(zcfg)] if zcfg else []) + list(extra)
        self.sup = Supervisor(env=ENV)
        self.learner = self.sup.start("learner", learner_cmd(self.endpoint, self.run, self.out, *flags),
                                      log=self.err, mode="w")
        self.workers: dict[str, mp.Process] = {}

    def worker(self, ident: str, index: int, step_delay_s: float = 0.0) -> mp.Process:
        args = WorkerArgs(self.run, ident, index, self.endpoint, str(self.zcfg) if self.zcfg else None,
                          connect_timeout=60, step_delay_s=step_delay_s)
        p = CTX.Process(target=worker_main, args=(args,), daemon=True)
        p.start()
        self.workers[ident] = p
        return p

    def rows(self) -> list[dict]:
        return rows(self.out / "log.jsonl")

    def wait(self, pred, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline or self.learner.poll() is not None:
                raise RuntimeError(f"faults: timed out or learner gone waiting for {what} "
                                   f"(see {self.err})")
            time.sleep(0.02)

    def close(self) -> None:
        self.sup.stop_all(term_s=30)  # nav-eval first, then the learner: SIGTERM, 30 s, SIGKILL
        for p in self.workers.values():
            if p.is_alive():
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
            p.join(10)


def workers(folder: Path, kills: int = 5, lease_ms: int = 2000, **_) -> dict:
    """One run for both worker faults: `kills` x kill -9 of a worker (a new one started after each), then a
    SIGSTOP / SIGCONT of another (slow: a 1.6 s rollout, so it resumes mid-rollout and puts its stale chunk
    once its session has reconnected)."""
    run = Run(folder, "--service.checkpoint_every", "0", zcfg=lease_config(folder, lease_ms))
    ids = lambda r: r["worker_ids"].split(",")  # noqa: E731
    gaps = []
    try:
        run.worker("w0", 0)
        hung = run.worker("w1", 1, step_delay_s=0.1)
        run.worker("v0", 100)
        for i in range(kills):
            victim = f"v{i}"
            run.wait(lambda victim=victim: any(victim in ids(r) for r in run.rows()), 120, f"{victim} in an update")
            time.sleep(0.2)  # mid-rollout: workers always are, between their chunks
            n = len(run.rows())
            os.kill(run.workers[victim].pid, signal.SIGKILL)
            t = time.monotonic()
            run.wait(lambda n=n, victim=victim: len(run.rows()) > n and victim not in ids(run.rows()[-1]), 60, "an update after a kill")
            gaps.append(round(time.monotonic() - t, 3))
            run.worker(f"v{i + 1}", 101 + i)
        run.wait(lambda: "w1" in ids(run.rows()[-1]), 60, "w1 in an update")
        n0 = len(run.rows())
        os.kill(hung.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        run.wait(lambda: any("w1" not in ids(r) for r in run.rows()[n0:]), 60, "an update without w1")
        t_proceed = time.monotonic() - t_stop
        run.wait(lambda: len(run.rows()) >= n0 + 5, 60, "updates while w1 hangs")
        n1 = len(run.rows())
        os.kill(hung.pid, signal.SIGCONT)
        run.wait(lambda: any("w1" in ids(r) for r in run.rows()[n1:]), 60, "w1 rejoining")
        bound = lease_ms / 1000 + 2
        return {"kill9": {"kills": kills, "next_update_after_kill_s": gaps, "max_s": max(gaps, default=0.0),
                          "bound_s": bound, "ok": max(gaps, default=0.0) < bound},
                "sigstop": {"proceeded_after_s": round(t_proceed, 2), "bound_s": bound, "ok": t_proceed < bound,
                            "updates_while_hung": n1 - n0, "stale_dropped": run.rows()[-1].get("dropped_stale", 0),
                            "rejoined": True, "hung_alive": hung.is_alive()}}
    finally:
        run.close()


_WRITER = """
import sys, time, torch
from nav_common.agent.checkpoint import checkpoint_path, save_checkpoint
state = {"w": torch.randn(int(sys.argv[2]))}
k = int(sys.argv[3])
while True:
    save_checkpoint(checkpoint_path(sys.argv[1], k), policy_state=state, policy_config={}, env_config={},
                    algo="ppo", update=k, env_steps=k)
    print(k, flush=True)
    k += 1
"""


def ckpt_kill9(folder: Path, kills: int = 5, floats: int = 4_000_000, seed: int = 0, **_) -> dict:
    """kill -9 a checkpoint writer at random moments; after each, the newest file must load."""

    rng, run_dir, k, newest, leftovers = random.Random(seed), folder / "ckw", 0, [], 0
    sup = Supervisor(env=ENV)
    for _ in range(kills):
        p = sup.start("writer", [sys.executable, "-c", _WRITER, str(run_dir), str(floats), str(k)],
                      stdout=subprocess.PIPE, stderr=None)
        p.stdout.readline()  # one checkpoint written: the writer is in its loop
        time.sleep(rng.random() * 0.5)  # then somewhere inside a later write (each takes ~0.1-0.3 s)
        sup.kill(p, 10)  # SIGKILL, reaped
        found = list_checkpoints(run_dir / "checkpoints")
        if found:
            ck = load_checkpoint(found[-1][1])  # raises on a torn newest file
            newest.append(ck.update)
            k = ck.update + 1
        p.stdout.close()
        leftovers = len([f for f in (run_dir / "checkpoints").glob(".*.tmp")])
    return {"kills": kills, "newest_after_each_kill": newest, "all_newest_intact": True,
            "torn_temp_files_left": leftovers}


def eval_restart(folder: Path, checkpoints: int = 8, kill_after: int = 2, **_) -> dict:
    """Checkpoints arrive (a learner saving every update) while nav-eval --watch is killed and restarted."""

    data = folder / "data"
    write_split(data, "unseen_pairs", sample_episodes(SceneLibrary(), [ROOM], 1, seed=1))
    run = Run(folder, "--service.checkpoint_every", "1", "--num_updates", str(checkpoints - 1))
    cmd = [sys.executable, "-m", "nav_common.evaluation.cli", "--dataset", str(data), "--split", "unseen_pairs",
           "--watch", str(run.out), "--poll", "0.2", "--no-progress", "--bootstrap", "10", "--num-envs", "1"]
    lines = run.out / "eval.jsonl"
    n_lines = lambda: len(rows(lines))  # noqa: E731
    kills = 0
    try:
        run.worker("w0", 0)
        run.out.mkdir(parents=True, exist_ok=True)
        ev = run.sup.start("eval", cmd)
        deadline = time.monotonic() + 120
        while n_lines() < kill_after and time.monotonic() < deadline:
            time.sleep(0.05)
        run.sup.kill(ev, 10)  # SIGKILL mid-run: the learner keeps writing checkpoints meanwhile
        kills += 1
        run.learner.wait(120)
        ev = run.sup.start("eval", cmd + ["--exit-when-idle", "3"])
        ev.wait(180)
        steps = [r["step"] for r in rows(lines)]
        return {"checkpoints": checkpoints, "evaluated_steps": steps, "kills": kills,
                "exactly_once_in_order": steps == list(range(checkpoints))}
    finally:
        run.close()


def eval_reconnect(folder: Path, after: int = 4, evaluated_before: int = 2, **_) -> dict:
    """nav-eval --watch --connect follows a run whose learner (the router) is killed with SIGKILL and restarted with
    --resume: the evaluator keeps running, its session reconnects (its liveliness token is back on the new
    router), and every checkpoint of the new incarnation is evaluated exactly once. --poll is an hour, so the
    new checkpoints reach it through the reconnected announcements, not a folder scan."""

    data = folder / "data"
    write_split(data, "unseen_pairs", sample_episodes(SceneLibrary(), [ROOM], 1, seed=1))
    flags = ("--service.checkpoint_every", "2")
    run = Run(folder, *flags)
    cmd = [sys.executable, "-m", "nav_common.evaluation.cli", "--dataset", str(data), "--split", "unseen_pairs",
           "--watch", str(run.out), "--connect", run.endpoint, "--run", run.run, "--poll", "3600", "--no-progress",
           "--bootstrap", "10", "--num-envs", "1"]
    steps = lambda: [r["step"] for r in rows(run.out / "eval.jsonl")]  # noqa: E731
    ev, spy, t0 = None, None, time.monotonic()
    try:
        run.worker("w0", 0, step_delay_s=0.01)  # it reconnects too and feeds the resumed learner
        run.out.mkdir(parents=True, exist_ok=True)
        ev = run.sup.start("eval", cmd, stderr=open(folder / "eval.err", "w"))
        run.wait(lambda: len(steps()) >= evaluated_before, 120, "checkpoints evaluated before the kill")
        run.sup.kill(run.learner, 10)  # SIGKILL: the router goes with it, mid-update
        t_kill = time.monotonic()
        resumed = list_checkpoints(run.out / "checkpoints")[-1][0]
        run.learner = run.sup.start("learner", learner_cmd(run.endpoint, run.run, run.out, *flags,
                                                           "--service.resume", "--num_updates", str(resumed + after)),
                                    log=run.err, mode="a")
        spy = Bus.open(zenoh_config("client", run.endpoint), retry_s=60)
        live = LiveSet(spy, keys.all_alive(run.run, "eval"), lambda k: keys.parse_alive(k)[2])
        run.wait(lambda: live.poll() is not None and bool(live.members), 60, "nav-eval's token on the new router")
        t_back = time.monotonic()
        code = run.learner.wait(120)
        new = [k for k, _ in list_checkpoints(run.out / "checkpoints") if k > resumed]
        deadline = time.monotonic() + 60
        while not set(new) <= set(steps()) and time.monotonic() < deadline and ev.poll() is None:
            time.sleep(0.05)
        time.sleep(0.5)  # room for a duplicate to show up
        got = steps()
        return {"killed_after_s": round(t_kill - t0, 1), "eval_back_after_s": round(t_back - t_kill, 1),
                "done_after_s": round(time.monotonic() - t_back, 1),
                "resumed_from": resumed, "learner_exit": code, "eval_alive": ev.poll() is None,
                "eval_reconnected": True, "new_checkpoints": new, "evaluated_steps": got,
                "new_evaluated_once": all(got.count(k) == 1 for k in new), "none_twice": len(got) == len(set(got)),
                "in_order": got == sorted(got)}
    finally:
        if spy is not None:
            spy.close()
        if ev is not None:
            run.sup.signal(ev, signal.SIGTERM, group=False)  # nav-eval alone: it ends --watch cleanly
            run.sup.stop(ev, wait_s=30)
        run.close()


def disk_full(folder: Path, size_kb: int = 4096, **_) -> dict:
    mnt = folder / "tmpfs"
    mnt.mkdir(exist_ok=True)
    m = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(mnt)], capture_output=True,
                       text=True)
    if m.returncode != 0:
        return {"skipped": f"cannot mount a tmpfs at {mnt} ({(m.stderr or m.stdout).strip()[:120]}): needs root"}

    run = Run(folder, "--service.checkpoint_every", "1", out=mnt / "run")
    try:
        run.worker("w0", 0)
        run.wait(lambda: len(list_checkpoints(run.out / "checkpoints")) >= 3, 120, "3 checkpoints")
        with open(mnt / "filler", "wb") as f:  # fill the disk: every later write fails with ENOSPC
            try:
                while True:
                    f.write(b"\0" * 65536)
                    f.flush()
            except OSError:
                pass
        code = run.learner.wait(60)
        err = [ln for ln in run.err.read_text().splitlines() if ln.strip()]
        found = list_checkpoints(run.out / "checkpoints")
        newest = load_checkpoint(found[-1][1])  # raises if the newest file is not whole
        run.workers["w0"].join(30)
        return {"exit_code": code, "last_line": err[-1] if err else "", "traceback": any("Traceback" in x for x in err),
                "newest_checkpoint": newest.update, "newest_intact": True,
                "temp_files_left": len(list((run.out / "checkpoints").glob(".*"))),
                "actor_exit_code": run.workers["w0"].exitcode}
    finally:
        run.close()
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


SCENARIOS = {"workers": workers, "ckpt_kill9": ckpt_kill9, "eval_restart": eval_restart,
             "eval_reconnect": eval_reconnect, "disk_full": disk_full}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(SCENARIOS), help="comma-separated scenarios")
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--lease-ms", type=int, default=2000)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    folder = Path(a.out or tempfile.mkdtemp(prefix="navfaults-"))
    result = {}
    for name in a.only.split(","):
        sub = folder / name
        sub.mkdir(parents=True, exist_ok=True)
        result[name] = SCENARIOS[name](sub, kills=a.kills, lease_ms=a.lease_ms)
    result["load_avg"] = os.getloadavg()[0]
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
