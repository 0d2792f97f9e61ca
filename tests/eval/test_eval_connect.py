"""nav-eval --connect against a real learner (the router, in a thread) and a real spawned worker on loopback:
nav-eval, a real process, learns of the checkpoints ONLY from the learner's announcements (it watches an empty
run folder), evaluates each exactly once in step order, and publishes each eval line on nav/<run>/metrics/eval."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from nav_common.data.dataset import write_split
from nav_common.transport import keys
from nav_common.transport.bus import Bus, LiveSet, zenoh_config
from nav_common.transport.wire import Expect, decode
from tests.service.test_service import Cluster, episodes, train_cfg  # noqa: F401 (episodes: the fixture)

ROOT = Path(__file__).resolve().parents[2]


def test_nav_eval_connect_evaluates_each_announced_checkpoint_once_in_order(tmp_path, episodes):
    data = tmp_path / "data"
    write_split(data, "unseen_pairs", episodes[:2])
    empty = tmp_path / "elsewhere"  # nav-eval's run folder: no checkpoints ever appear in it
    empty.mkdir()
    c = Cluster(tmp_path, train_cfg(num_updates=1000), episodes, checkpoint_every=1)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    cmd = [sys.executable, "-m", "nav_common.evaluation.cli", "--dataset", str(data), "--split", "unseen_pairs",
           "--watch", str(empty), "--connect", c.endpoint, "--run", c.run_id, "--poll", "600", "--no-progress",
           "--bootstrap", "10"]
    watcher = Bus.open(zenoh_config("client", c.endpoint), retry_s=30)
    ev = None
    try:
        metrics = watcher.fifo(keys.metrics(c.run_id, "eval"), capacity=64)
        ev = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        live = LiveSet(watcher, keys.all_alive(c.run_id, "eval"), lambda k: keys.parse_alive(k)[2])
        deadline = time.monotonic() + 60  # nav-eval's subscriber is up before the first announcement (no replay)
        while not (live.poll() and live.members):
            assert ev.poll() is None and time.monotonic() < deadline, "nav-eval did not come up"
            time.sleep(0.05)
        c.thread.start()
        c.start_worker("w0", 0)
        lines = empty / "eval.jsonl"
        deadline = time.monotonic() + 40
        while len(lines.read_text().splitlines() if lines.exists() else []) < 4:  # updates 0 (start), 1, 2, 3, ...
            if ev.poll() is not None or time.monotonic() > deadline:
                ev.kill()
                raise AssertionError(ev.communicate()[1][-3000:])
            time.sleep(0.1)
        ev.send_signal(signal.SIGTERM)  # ends --watch cleanly (the learner, the router, still runs)
        _, err = ev.communicate(timeout=30)
        assert ev.returncode == 0, err
        rows = [json.loads(x) for x in lines.read_text().splitlines()]
        # every checkpoint (one per update) exactly once, in step order, though it never saw the folder
        assert [r["step"] for r in rows] == list(range(len(rows))) and all(r["episodes"] == 2 for r in rows)
        assert [r["env_steps"] for r in rows] == [32 * k for k in range(len(rows))]
        assert all(Path(r["checkpoint"]).parent == c.learner.out.resolve() / "checkpoints" for r in rows)
        got, deadline = [], time.monotonic() + 10
        while len(got) < len(rows) and time.monotonic() < deadline:  # the last one may still be in flight
            s = metrics.try_recv()
            if s is None:
                time.sleep(0.05)
                continue
            got.append(decode(s.payload.to_bytes(), Expect(c.run_id, {"metrics": None})).meta)
        assert [(m["row"], m["split"], m["step"]) for m in got] == [("eval", "unseen_pairs", k) for k in range(len(rows))], got
        assert [m["success"] for m in got] == [r["success"] for r in rows]
    finally:
        watcher.close()
        if c.thread.is_alive() or c.thread.ident is not None:
            c.stop()
        else:
            c.learner.bus.close()
        if ev is not None and ev.poll() is None:
            ev.kill()
            ev.wait(10)


def test_nav_eval_connect_flag_errors_are_one_line(tmp_path, capsys):
    from nav_common.evaluation.cli import main

    data = tmp_path / "d"
    run = tmp_path / "r"
    run.mkdir()
    base = ["--dataset", str(data), "--split", "unseen_pairs"]
    assert main([*base, "--watch", str(run), "--connect", "tcp/127.0.0.1:1"]) == 2
    assert main([*base, "--checkpoint", str(run / "x.pt"), "--connect", "tcp/127.0.0.1:1", "--run", "x"]) == 2
    assert main([*base, "--watch", str(run), "--run", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "need --run ID" in err[0] and "--watch RUN only" in err[1] and "needs --connect" in err[2]
