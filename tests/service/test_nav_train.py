"""nav-train end to end as a real command: learner, actor launcher and its workers as real processes on a free
loopback port, a tiny benchmark and a tiny camera. Checks the run folder and that no child outlives it."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nav_common.agent.checkpoint import checkpoint_path
from nav_learner.nav_train import RUN_ENV

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--workers", "2", "--envs", "2", "--pairs", "10", "--eval-pairs", "4", "--eval-every", "1",
        "--env.camera.width", "16", "--env.camera.height", "16", "--policy.hidden", "32", "--env.max_steps", "20", "--ppo.rollout_steps", "8", "--ppo.epochs", "1",
        "--no-dashboard"]


def survivors(out: Path) -> list[int]:
    """Processes (any parent) whose environment carries this run's marker."""
    mark = f"{RUN_ENV}={out.resolve()}:".encode()
    found = []
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if mark in env.read_bytes():
                found.append(int(env.parent.name))
        except OSError:  # gone meanwhile, or not ours
            pass
    return found


def start(out: Path, *flags: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    return subprocess.Popen([sys.executable, "-m", "nav_learner.nav_train", "--out", str(out), *TINY, *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def reap(p: subprocess.Popen, out: Path) -> None:
    if p.poll() is None:
        p.kill()
        p.wait(10)
    for pid in survivors(out):  # never leave a process behind, even when the test failed
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def rows(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def wait_gone(out: Path, timeout: float = 10.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while survivors(out) and time.monotonic() < deadline:
        time.sleep(0.1)
    return survivors(out)


def test_nav_train_budget_run_folder_and_no_child_left(tmp_path):
    out = tmp_path / "run"
    p = start(out, "--steps", "64", "--minutes", "0", "--service.policy_lag", "1")
    try:
        stdout, stderr = p.communicate(timeout=240)
        assert p.returncode == 0, stderr
        assert wait_gone(out) == []
        log = rows(out / "log.jsonl")
        assert [r["update"] for r in log] == [1, 2] and log[-1]["env_steps"] == 64  # 2 workers x 2 envs x 8
        assert all(r["live_workers"] == 2 for r in log)
        assert [r["policy_lag"] for r in log] == [0, 1]  # --service.policy_lag 1: update 2 trains on version 0
        evals = rows(out / "eval.jsonl")  # nav-eval's rows (it names the checkpoint); the learner's own eval is off
        assert [(r["step"], r["split"]) for r in evals] == [(k, "unseen_pairs") for k in (0, 1, 2)]
        assert [r["env_steps"] for r in evals] == [0, 32, 64]
        assert all(r["episodes"] == 4 and 0 <= r["success"] <= 1 and set(r) >= {"checkpoint", "tag", "spl", "soft_spl"}
                   for r in evals)
        assert (out / "evaluator.log").exists() and list((out / "eval").glob("ckpt-000002-unseen_pairs.json"))
        assert checkpoint_path(out, 2).exists() and list((out / "tb").glob("events.*"))
        saved = json.loads((out / "config.json").read_text())
        assert saved["service"]["eval_splits"] == ["seen_pairs", "unseen_pairs"]
        # one config for the run: the learner child ran on exactly what nav-train resolved and handed it
        assert saved == json.loads((out / "run_config.json").read_text())
        assert saved["train"]["policy"]["depth"] == [16, 16] and saved["train"]["num_envs"] == 2
        for s in ("train", "seen_pairs", "unseen_pairs"):
            assert (out / "data" / s / f"{s}.json.gz").exists()
        assert "held-out success by env step: 0:" in stdout and " 64:" in stdout
        # The final checkpoint is evaluated after the learner (the router) exited: its row still reaches the
        # dashboard (through eval.jsonl), once.
        final = [x for x in stdout.splitlines() if re.match(r"eval unseen_pairs\s+update\s+2 step\s+64: success", x)]
        assert len(final) == 1, stdout
    finally:
        reap(p, out)


def test_nav_train_sigterm_stops_everything_checkpoints_and_exits_nonzero(tmp_path):
    out = tmp_path / "run"
    p = start(out, "--minutes", "30", "--eval-every", "0")
    try:
        deadline = time.monotonic() + 180
        while len(rows(out / "log.jsonl")) < 2:
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read() if p.poll() else "timeout"
            time.sleep(0.1)
        assert survivors(out)  # the marker does find the children while they run
        p.send_signal(signal.SIGTERM)  # what a scheduler sends (Ctrl-C: SIGINT, 130; same path)
        _, stderr = p.communicate(timeout=120)
        assert p.returncode == 143 and "stopped by signal 15 before the end" in stderr, stderr
        assert wait_gone(out) == []
        k = max(r["update"] for r in rows(out / "log.jsonl"))
        assert checkpoint_path(out, k).exists()  # the learner saved at exit
    finally:
        reap(p, out)


def test_nav_train_bad_flags_are_one_line_before_anything_starts(tmp_path, capsys):
    from nav_learner.nav_train import main

    assert main(["--out", str(tmp_path / "r"), "--ppo.lr", "fast"]) == 2
    assert main(["--out", str(tmp_path / "r"), "--workers", "0"]) == 2
    assert main(["--out", str(tmp_path / "r"), "--workers", "2", "--service.min_workers", "3"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and "expected a number, got 'fast'" in err[0] and "--workers must be >= 1" in err[1]
    assert "--service.min_workers 3 > --workers 2" in err[2] and "lower --service.min_workers" in err[2]
    assert not (tmp_path / "r").exists()


def test_resume_on_a_fresh_folder_is_one_line_at_once_and_leaves_no_folder(tmp_path, capsys):
    from nav_learner.nav_train import main

    out = tmp_path / "runs" / "fresh"
    assert main(["--out", str(out), "--service.resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--service.resume: no checkpoint in" in err[0] and "--service.resume auto" in err[0]
    assert not (tmp_path / "runs").exists()


def test_failed_dataset_step_leaves_no_empty_folder(tmp_path, capsys):
    from nav_learner.nav_train import main

    data = tmp_path / "data"
    data.mkdir()
    (data / "benchmark.json").write_text('{"another": "benchmark"}')  # refused by ensure_dataset
    out = tmp_path / "runs" / "x"
    assert main(["--out", str(out), "--data", str(data), "--minutes", "1"]) == 2
    err = capsys.readouterr().err
    assert "holds another benchmark" in err and "Traceback" not in err, err
    assert not (tmp_path / "runs").exists()  # nav-train made runs/x: gone again


@pytest.mark.slow
def test_learner_that_fails_at_start_is_reported_with_its_own_line(tmp_path):
    """The learner exits at start (its zenoh config file does not exist): nav-train says so with the learner's
    own error line and exit 2, stops the actors and the evaluator without waiting for them, leaves no child."""
    out = tmp_path / "run"
    p = start(out, "--steps", "64", "--minutes", "0", "--service.zenoh_config", str(tmp_path / "missing.json5"))
    try:
        _, stderr = p.communicate(timeout=240)
        assert p.returncode == 2, stderr
        line = [x for x in stderr.splitlines() if x.startswith("nav-train: error:")]
        assert len(line) == 1 and "the learner exited with code 2: nav-learner: error:" in line[0], stderr
        assert "missing.json5" in line[0] and "AttributeError" not in stderr and "Traceback" not in stderr
        assert wait_gone(out) == []
    finally:
        reap(p, out)


def test_dashboard_without_a_router_notes_it_instead_of_crashing(tmp_path, capsys):
    """Dashboard.__init__ noted a failed connect before self.live existed (AttributeError)."""
    from types import SimpleNamespace

    from nav_common.transport.bus import free_port
    from nav_learner.dashboard import Dashboard

    d = Dashboard("r", f"tcp/127.0.0.1:{free_port()}", tmp_path, SimpleNamespace(minutes=1, steps=0), live=False,
                  connect_s=0)
    try:
        assert d.bus is None and any(n.startswith("dashboard: zenoh client: cannot connect") for n in d.notes)
        d.poll(until=time.monotonic() + 0.05)  # nothing arrives: returns
    finally:
        d.close()
    assert "nav-train: dashboard:" in capsys.readouterr().out
