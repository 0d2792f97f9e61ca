"""Hostile input against a real, training cluster: does anything crash, leak or get accepted?

    python bench/fuzz.py [--messages 10000] [--seed 0] [--out DIR]

Starts a tiny real run on loopback (nav-learner = the router, one nav-actor worker, nav-eval --connect watching
the run), waits for its first updates, then sends --messages hostile messages from separate zenoh sessions on
every key the learner and the evaluator listen to (nav/<run>/chunk/*, nav/<run>/checkpoint), plus a share on the
actor's keys (weights, control) and garbage queries on the learner's queryables (spec, weights):
random bytes, truncated and bit-flipped copies of real chunks, wrong schema versions, wrong run ids, declared
shapes far beyond the payload (and memory), NaN / inf, out-of-range actions, absurd finite floats, hostile meta
(missing or mistyped fields), wrong kinds, a header sender that is not the key's worker, replayed real chunks,
stale-version chunks, and one unknown sender flooding its own chunk key with well-formed chunks of the current
version and its neighbours.

What is not fuzzed, and why: a forged, well-formed chunk of the current version on a live worker's own key (or a
forged liveliness token) is indistinguishable from that worker on the wire; keeping others off those keys is
the ACL's job (deploy/zenoh/acl.json5, tests/wire/test_acl.py).

Last line, JSON: sent (by target), rejected (the learner's rejected_* and dropped_* counters from its log.jsonl,
and nav-eval's own count), accepted_bad (updates that used a chunk not from the real worker, non-finite losses,
evaluations of anything but the learner's checkpoints, a checkpoint evaluated twice: must be 0), crashes (any of
the three processes gone during the fuzz, or a traceback on its stderr: must be 0), rss_growth (learner RSS
at the end of the fuzz over RSS after the first tenth of the messages, the allocator's and zenoh's warm-up;
rss_growth_from_start is over RSS before the first hostile message; rss_learner_kb the samples), updates_during_fuzz (> 0: training went on).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import struct
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if not __package__:  # run as `python bench/fuzz.py`: the checkout's packages without an install
    sys.path.insert(0, str(ROOT))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

from nav_common.procs import Supervisor  # noqa: E402
from nav_common.transport import keys  # noqa: E402
from nav_common.transport.bus import Bus, free_port, zenoh_config  # noqa: E402
from nav_common.transport.wire import decode_raw, encode  # noqa: E402
from nav_common.files import read_jsonl  # noqa: E402
from nav_common.data.dataset import write_split  # noqa: E402
from nav_common.sim.scenes import SceneLibrary  # noqa: E402
from nav_learner.local_trainer import sample_episodes  # noqa: E402

ROOM, HW, T, B = "proc://room/0?w=4&d=4", 40, 16, 2
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
       "OMP_NUM_THREADS": "1"}


def learner_cmd(endpoint: str, run: str, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "nav_learner.learner_cli", "--num_envs", str(B), "--num_updates", "100000",
            "--scenes", ROOM, "--episodes_per_scene", "6", "--env.camera.height", str(HW), "--env.camera.width",
            str(HW), "--env.max_steps", "30", "--policy.hidden", "32",
            "--ppo.rollout_steps", str(T), "--ppo.epochs", "1", "--no-progress", "--log_every", "100000",
            "--torch_threads", "1", "--service.run", run, "--service.endpoint", endpoint, "--service.out", str(out),
            *extra]


def counted(row: dict) -> int:
    return sum(v for k, v in row.items() if k.startswith(("rejected_", "dropped_")))


def settle(log: Path, learner, timeout_s: float = 90.0) -> None:
    """Wait until the learner has popped everything sent: two update rows after the flood ends whose counts agree.
    Its inbox is one FIFO, so the genuine chunks of the second update after the end queue behind every hostile
    message sent before it (a fixed 1.5 s sleep read a loaded box's log one message early: 779 of 780)."""
    n0, deadline = len(rows(log)), time.monotonic() + timeout_s
    while time.monotonic() < deadline and learner.poll() is None:
        r = rows(log)
        if len(r) >= n0 + 2 and counted(r[-1]) == counted(r[-2]):
            return
        time.sleep(0.1)


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def rows(path: Path) -> list[dict]:
    return read_jsonl(path)  # (a line may be being written right now)


# ---- rewriting real messages ---------------------------------------------------------------------------------
def split(buf: bytes) -> tuple[dict, bytes]:
    """(header, data region) of a valid message."""
    hlen = struct.unpack_from("<I", buf, 4)[0]
    start = 8 + hlen
    start += (-start) % 64
    return msgpack.unpackb(buf[8:8 + hlen], raw=False), buf[start:]


def join(header: dict, data: bytes) -> bytes:
    h = msgpack.packb(header, use_bin_type=True)
    pre = b"NAVW" + struct.pack("<I", len(h)) + h
    return pre + b"\0" * ((-len(pre)) % 64) + data


def with_header(buf: bytes, **changes) -> bytes:
    h, data = split(buf)
    h.update(changes)
    return join(h, data)


def with_array(buf: bytes, name: str, fill) -> bytes:
    """A copy of a valid chunk with array `name` overwritten by `fill` (a scalar), still well formed."""
    msg = decode_raw(buf)
    arrays = {k: np.array(v) for k, v in msg.arrays.items()}
    arrays[name][...] = fill
    return encode(msg.kind, msg.run, msg.sender, msg.version, msg.seq, arrays, msg.meta)


def huge_shape(buf: bytes, rng) -> bytes:
    h, data = split(buf)
    entry = h["arrays"][int(rng.integers(len(h["arrays"])))]
    n = int(10 ** rng.integers(9, 16))
    entry[2] = [n] + entry[2][1:]
    entry[4] = n * int(np.prod(entry[2][1:] or [1])) * np.dtype(entry[1]).itemsize  # consistent, but absent
    return join(h, data)


def flip(buf: bytes, rng) -> bytes:
    b = bytearray(buf)
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))
    return bytes(b)


def chunk_variants(real: bytes, run: str, version: int, rng) -> list[tuple[str, str, bytes]]:
    """(name, key worker, payload) hostile chunk-key messages made from one real chunk of `real`'s worker."""
    h, _ = split(real)
    me = h["sender"]
    cur = with_header(real, version=version)  # what a current chunk of that worker would look like
    bad_meta = [{"steps": "x"}, {"episodes": [{}], "returns": [1.0]}, {"returns": ["a"]}, {"collect_s": "slow"},
                {"episodes": [{"success": [1]}]}, {"sent_at": float("nan")}, {"steps": 10 ** 18}]
    out = [("random", "intruder", rng.bytes(int(rng.integers(0, 4096)))),
           ("random_magic", "intruder", b"NAVW" + rng.bytes(int(rng.integers(0, 512)))),
           ("truncated", me, cur[:int(rng.integers(0, len(cur)))]),
           ("bitflip", me, flip(with_header(real, version=version - 1), rng)),
           ("bitflip_unknown", "intruder", flip(with_header(cur, sender="intruder"), rng)),
           ("schema", me, with_header(cur, schema=int(rng.choice([0, 2, 99])))),
           ("run", me, with_header(cur, run=f"{run}x")),
           ("huge_shape", me, huge_shape(cur, rng)),
           ("header_type", me, with_header(cur, version="7", arrays={"a": 1})),
           ("nan", me, with_array(cur, "rewards", float(rng.choice([np.nan, np.inf, -np.inf])))),
           ("nan_obs", me, with_array(cur, "obs/depth", np.nan)),
           ("absurd_float", me, with_array(cur, rng.choice(["rewards", "values", "log_probs"]), 3e38)),
           ("action_range", me, with_array(cur, "actions", int(rng.choice([-1, 4, 1 << 40])))),
           ("meta", me, with_header(cur, meta=bad_meta[int(rng.integers(len(bad_meta)))])),
           ("kind", me, with_header(cur, kind=str(rng.choice(["trajectory", "weights", "metrics", "nope"])))),
           ("sender", me, with_header(cur, sender="someone-else")),
           ("stale", me, with_header(real, version=version - 1 - int(rng.integers(0, 5)))),
           ("replay", me, real),
           ("future", me, with_header(real, version=version + 1 + int(rng.integers(0, 10 ** 6))))]
    return out


def ckpt_variants(real: bytes, run: str, rng) -> list[bytes]:
    h, _ = split(real)
    k = h["version"]
    return [rng.bytes(int(rng.integers(0, 256))), real[:int(rng.integers(0, len(real)))], flip(real, rng),
            with_header(real, run=f"{run}x"), with_header(real, schema=2), real,  # a replayed announcement
            with_header(real, meta={**h["meta"], "path": "/etc/passwd"}),
            with_header(real, meta={**h["meta"], "update": k + 1}),
            with_header(real, version=10 ** 8, meta={**h["meta"], "update": 10 ** 8}),  # names a missing file
            with_header(real, meta={"update": True, "path": 3}), with_header(real, kind="chunk")]


# ---- the run ---------------------------------------------------------------------------------------------------
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=10_000, help="hostile messages in all (>= 10,000 for the issue)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="run folder (default: a temp folder)")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    tmp = Path(a.out or tempfile.mkdtemp(prefix="navfuzz-"))
    out, data = tmp / "run", tmp / "data"
    out.mkdir(parents=True, exist_ok=True)

    write_split(data, "unseen_pairs", sample_episodes(SceneLibrary(), [ROOM], 2, seed=1))
    endpoint, run = f"tcp/127.0.0.1:{free_port()}", f"fuzz{os.getpid()}"
    logs = {n: open(tmp / f"{n}.err", "w+") for n in ("learner", "actor", "eval")}
    sup = Supervisor(env=ENV)  # nav_common/procs.py; sup.procs: name -> Popen
    procs = sup.procs
    sup.start("learner", learner_cmd(endpoint, run, out, "--service.checkpoint_every", "3"), stdout=logs["learner"])
    sessions: list[Bus] = []
    result: dict = {}
    try:
        sniff = Bus.open(zenoh_config("client", endpoint), retry_s=60)
        sessions.append(sniff)
        real_chunks, real_ckpts = sniff.fifo(keys.chunks(run), 64), sniff.fifo(keys.checkpoint(run), 64)
        sup.start("eval", [sys.executable, "-m", "nav_common.evaluation.cli", "--dataset", str(data), "--split",
                           "unseen_pairs", "--watch", str(out), "--connect", endpoint, "--run", run, "--poll", "1",
                           "--no-progress", "--bootstrap", "10", "--num-envs", "2"], stderr=logs["eval"])
        sup.start("actor", [sys.executable, "-m", "nav_actors.main", "--workers", "1", "--run", run, "--connect",
                            endpoint], stderr=logs["actor"])
        deadline = time.monotonic() + 180
        chunks, ckpts = [], []
        while len(rows(out / "log.jsonl")) < 2 or not chunks or not ckpts:
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
                raise SystemExit(f"fuzz: the run did not start (see {tmp}/*.err)")
            while (s := real_chunks.try_recv()) is not None:
                chunks.append(s.payload.to_bytes())
            while (s := real_ckpts.try_recv()) is not None:
                ckpts.append(s.payload.to_bytes())
            time.sleep(0.05)
        def genuine(sub, key: str) -> list[bytes]:
            out = []
            while (s := sub.try_recv()) is not None:
                b = s.payload.to_bytes()
                if str(s.key_expr) == key and hashlib.blake2b(b, digest_size=16).digest() not in ours:
                    out.append(b)
            return out

        evil, flood = (Bus.open(zenoh_config("client", endpoint)) for _ in range(2))
        sessions += [evil, flood]
        pubs: dict[str, object] = {}

        ours: set[bytes] = set()  # digests of what we sent: the sniffer hears our own messages too

        def put(session, key, payload):
            ours.add(hashlib.blake2b(payload, digest_size=16).digest())
            if (session, key) not in pubs:
                pubs[(session, key)] = session.publisher(key)
            pubs[(session, key)].put(payload)

        n_rows0, rss0, t0 = len(rows(out / "log.jsonl")), rss_kb(procs["learner"].pid), time.monotonic()
        sent: dict[str, int] = {}
        rss_at: list[int] = []  # learner RSS every tenth of the messages
        kinds: dict[str, int] = {}
        i = 0
        while i < a.messages:
            chunks = (chunks + genuine(real_chunks, keys.chunk(run, "w0")))[-8:]
            ckpts = (ckpts + genuine(real_ckpts, keys.checkpoint(run)))[-8:]
            version = split(chunks[-1])[0]["version"] + 1  # what the worker collects now
            batch = chunk_variants(chunks[int(rng.integers(len(chunks)))], run, version, rng)
            for name, who, payload in batch:
                put(evil, keys.chunk(run, who), payload)
                kinds[name] = kinds.get(name, 0) + 1
            # the unknown sender floods its own key with well-formed chunks of the current version and the next
            # few: which versions the learner may use when it pops one depends on how many updates it makes while
            # the flood waits in its queue (a fast update moved it past `version` alone; a loaded CI box, with this
            # loop slowed by its queries, past version + 1 for every chunk of a run)
            dvs = (-1, 0, 1, 2, 3, 4, 5)
            for dv in dvs:
                put(flood, keys.chunk(run, "flooder"), with_header(chunks[-1], sender="flooder", version=version + dv))
            kinds["flood"] = kinds.get("flood", 0) + len(dvs)
            sent["learner"] = sent.get("learner", 0) + len(batch) + len(dvs)
            for payload in ckpt_variants(ckpts[int(rng.integers(len(ckpts)))], run, rng):
                put(evil, keys.checkpoint(run), payload)
                sent["eval"] = sent.get("eval", 0) + 1
            for key in (keys.control(run), keys.weights(run)):  # the actor's keys: malformed only
                put(evil, key, flip(chunks[-1][:2048], rng) if rng.random() < 0.5 else
                    encode("control", run, "learner", version, 0, meta={"cmd": "preempt", "min_steps": "x"}))
                sent["actor"] = sent.get("actor", 0) + 1
            for key in (keys.spec(run), keys.weights(run)):  # garbage queries to the learner's queryables
                for _ in evil.session.get(key, payload=rng.bytes(64), timeout=0.5):
                    pass
                sent["queries"] = sent.get("queries", 0) + 1
            i = sum(sent.values())
            if i >= len(rss_at) * a.messages / 10:
                rss_at.append(rss_kb(procs["learner"].pid))
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead:
                break
        fuzz_s = time.monotonic() - t0
        settle(out / "log.jsonl", procs["learner"])
        rss1 = rss_kb(procs["learner"].pid) if procs["learner"].poll() is None else 0
        crashed = [n for n, p in procs.items() if p.poll() is not None]
        log = rows(out / "log.jsonl")
        sup.signal("learner", signal.SIGTERM, group=False)  # checkpoints, tells the actor to stop
        procs["learner"].wait(60)
        procs["actor"].wait(60)
        time.sleep(2.0)  # nav-eval picks up the final checkpoint
        sup.signal("eval", signal.SIGTERM, group=False)  # nav-eval alone: it ends --watch cleanly
        procs["eval"].wait(120)
        for f in logs.values():
            f.flush()
        errs = {n: (tmp / f"{n}.err").read_text() for n in logs}
        crashed += [n for n, e in errs.items() if "Traceback" in e and n not in crashed]
        last = log[-1] if log else {}
        rejected = {k: v for k, v in last.items() if k.startswith(("rejected_", "dropped_"))}
        eval_line = [ln for ln in errs["eval"].splitlines() if ln.startswith("nav-eval: rejected")]
        rejected_eval = int(eval_line[-1].split()[2]) if eval_line else 0
        eval_rows = rows(out / "eval.jsonl")
        steps = [r["step"] for r in eval_rows]
        ckpt_steps = {int(p.name[5:-3]) for p in (out / "checkpoints").glob("ckpt-*.pt")}
        state = next(iter((out / "eval").glob("state-*.json")), None)
        skipped = [v for v in json.loads(state.read_text())["done"].values() if v != "ok"] if state else []
        bad = sum(any(w != "w0" for w in str(r.get("worker_ids", "")).split(",")) for r in log)
        bad += sum(not np.isfinite(r.get("policy_loss", 0.0)) for r in log)
        bad += sum(s not in ckpt_steps for s in steps) + (len(steps) - len(set(steps))) + len(skipped)
        result = {"sent": sum(sent.values()), "sent_by_target": sent, "hostile_kinds": kinds,
                  "rejected": sum(rejected.values()) + rejected_eval, "rejected_by_reason": rejected,
                  "rejected_eval": rejected_eval, "accepted_bad": int(bad), "crashes": len(set(crashed)),
                  "crashed": sorted(set(crashed)), "rss_learner_kb": [rss0, *rss_at[1:], rss1],
                  "rss_growth": round(rss1 / max(rss_at[1] if len(rss_at) > 1 else rss0, 1) - 1, 4),
                  "rss_growth_from_start": round(rss1 / max(rss0, 1) - 1, 4), "updates_during_fuzz": len(log) - n_rows0,
                  "updates": len(log), "fuzz_s": round(fuzz_s, 1), "evaluated_checkpoints": len(steps),
                  "load_avg": os.getloadavg()[0], "out": str(tmp)}
    finally:
        for s in sessions:
            s.close()
        sup.close()  # SIGKILL and reap whatever is left, process groups included
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
