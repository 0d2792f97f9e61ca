"""Run one (arm, seed) through the service, resumably.

    DIR/runs/<arm>/seed<k>/   nav-train's run folder (checkpoints/, log.jsonl, eval.jsonl, eval/, *.log) plus
                              nav-train.log (its console), study-time.json (wall seconds of every attempt) and
                              done.json (written last: the final checkpoint and its three eval files)

State of a run: `done` (done.json names a final checkpoint and eval files that exist) is skipped, unless
the budget asked now is larger than the one it finished under (then it continues like `partial`); `partial`
(checkpoints, no done.json: an interrupted attempt) continues with nav-train --service.resume from the newest
intact checkpoint (the learner restores its update / env-step counters, so the budgets stay cumulative) - or,
when that checkpoint already spent the budget, goes straight to the final evaluation; `new` starts fresh.

The final checkpoint is evaluated by nav-eval on the three splits with the watcher's settings (same seed, actions
sampled), so a result the watcher already wrote (eval/<ckpt>-<split>.json) is reused and a missing one is made
by `nav-eval --checkpoint`. nav-train runs in this process's group (Ctrl-C reaches both; it stops its children);
a SIGTERM to nav-study is passed on to nav-train, which stops at once and reaps its children.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from nav_common.agent.checkpoint import list_checkpoints, load_checkpoint
from nav_common.errors import CheckpointError
from nav_common.evaluation.output import result_path
from nav_learner.study.arms import Arm, budget_flags, learner_flags
from nav_learner.study.config import StudyConfig
from nav_learner.study.data import EVAL_SPLITS

DONE = "done.json"


class StudyError(RuntimeError):
    """An arm could not be trained or evaluated; the message says which and where its log is."""


class Interrupted(Exception):
    """nav-study was told to stop (SIGTERM); the arm at hand is left to resume."""


def run_dir(cfg: StudyConfig, arm: str, seed: int) -> Path:
    return Path(cfg.out) / "runs" / arm / f"seed{seed}"


def _env() -> dict:
    here = str(Path(__file__).resolve().parents[2])  # this checkout wins in the children
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p),
            "OMP_WAIT_POLICY": "PASSIVE"}


def read_done(run: Path) -> dict | None:
    try:
        done = json.loads((run / DONE).read_text())
    except (OSError, ValueError):
        return None
    ok = Path(done.get("checkpoint", "")).is_file() and all(Path(p).is_file() for p in done.get("eval", {}).values())
    return done if ok and set(done.get("eval", {})) == set(EVAL_SPLITS) else None


def state(run: Path) -> str:
    if read_done(run):
        return "done"
    return "partial" if list_checkpoints(run / "checkpoints") else "new"


def _budget_spent(arm: Arm, cfg: StudyConfig, path: Path) -> bool:
    try:
        ck = load_checkpoint(path)
    except CheckpointError:
        return False
    return ck.env_steps >= cfg.ppo_steps if arm.algo == "ppo" else ck.update >= cfg.bc_epochs


def budget_of(arm: Arm, cfg: StudyConfig) -> dict:
    return {"ppo_steps": cfg.ppo_steps} if arm.algo == "ppo" else {"bc_epochs": cfg.bc_epochs}


def budget_grown(arm: Arm, cfg: StudyConfig, done: dict) -> bool:
    """The arm finished under a smaller step / epoch budget than the one asked now (--ppo_steps, --bc_epochs)."""
    was = done.get("budget", {})
    return any(v > was.get(k, v) for k, v in budget_of(arm, cfg).items())


def train_argv(arm: Arm, cfg: StudyConfig, seed: int, run: Path, view: Path, resume: bool) -> list[str]:
    splits = [f for s in EVAL_SPLITS for f in ("--eval-split", s)]
    return [sys.executable, "-m", "nav_learner.nav_train", "--out", str(run), "--dataset", str(view),
            "--workers", str(cfg.workers), "--envs", str(cfg.envs), "--seed", str(seed), *splits,
            "--eval-workers", str(cfg.eval_workers), "--eval-wait", "3600", "--learner-threads",
            str(cfg.learner_threads), "--no-dashboard", *budget_flags(arm, cfg), *learner_flags(arm, cfg),
            *(["--service.resume"] if resume else [])]


def eval_argv(cfg: StudyConfig, seed: int, ckpt: Path, run: Path, view: Path, split: str) -> list[str]:
    return [sys.executable, "-m", "nav_common.evaluation.cli", "--dataset", str(view), "--split", split,
            "--checkpoint", str(ckpt), "--out", str(run), "--seed", str(seed), "--workers", str(cfg.eval_workers),
            "--no-progress"]


def progress_of(arm: Arm, cfg: StudyConfig, run: Path) -> tuple[float, float]:
    """(done, total) of the arm's budget from the learner's log.jsonl (env steps for PPO, epochs for BC)."""
    total = cfg.ppo_steps if arm.algo == "ppo" else cfg.bc_epochs
    last = 0.0
    try:
        with open(run / "log.jsonl", "rb") as f:
            f.seek(max(0, os.path.getsize(run / "log.jsonl") - 4096))
            for line in f.read().decode(errors="replace").splitlines()[-3:]:
                try:
                    row = json.loads(line)
                except ValueError:
                    continue
                last = float(row.get("env_steps", 0) if arm.algo == "ppo" else row.get("epoch", last))
    except OSError:
        pass
    return min(last, total), float(total)


def _run(argv: list[str], log: Path, what: str, tick=None) -> None:
    with open(log, "ab") as f:
        p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=_env())
    stopped = []

    def on_term(signum, frame):
        stopped.append(signum)
        p.send_signal(signal.SIGTERM)

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        while p.poll() is None:
            if tick:
                tick()
            try:
                p.wait(1.0)
            except subprocess.TimeoutExpired:
                pass
    except KeyboardInterrupt:
        p.send_signal(signal.SIGINT)  # Ctrl-C in a terminal reached it too; a direct one reaches only us
        p.wait(180)
        raise
    finally:
        signal.signal(signal.SIGTERM, old)
    if stopped:  # nav-train exits 0 after a SIGTERM: that is not a finished arm
        raise Interrupted(what)
    if p.returncode != 0:
        tail = [x for x in log.read_text(errors="replace").splitlines() if x.strip()][-1:] or [""]
        raise StudyError(f"{what} exited with code {p.returncode}: {tail[0].strip()[:300]} (see {log})")


def run_arm(arm: Arm, cfg: StudyConfig, seed: int, view: Path, tick=None) -> dict:
    """Train (or resume) and evaluate one arm for one seed; returns its done.json record."""
    run = run_dir(cfg, arm.name, seed)
    done = read_done(run)
    if done and not budget_grown(arm, cfg, done):
        return done
    if done:  # finished under a smaller budget: continue it from its final checkpoint to the new one
        (run / DONE).unlink()
    run.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    try:
        found = list_checkpoints(run / "checkpoints")
        if not (found and _budget_spent(arm, cfg, found[-1][1])):
            t1 = time.monotonic()
            _run(train_argv(arm, cfg, seed, run, view, resume=bool(found)), run / "nav-train.log",
                 f"nav-train ({arm.name}, seed {seed})", tick)
            found = list_checkpoints(run / "checkpoints")
            if not found:
                raise StudyError(f"{arm.name} seed {seed}: nav-train left no checkpoint in {run / 'checkpoints'}")
            # stopped before its step / epoch budget and before the wall-time cap: someone stopped it
            if not _budget_spent(arm, cfg, found[-1][1]) and time.monotonic() - t1 < 60 * cfg.minutes:
                raise StudyError(f"nav-train ({arm.name}, seed {seed}) stopped before its budget (see "
                                 f"{run / 'nav-train.log'}); rerun nav-study to resume it")
        final = found[-1][1]
        evals = {}
        for split in EVAL_SPLITS:
            res = result_path(run, final.stem, split)
            if not res.is_file():
                _run(eval_argv(cfg, seed, final, run, view, split), run / "nav-eval-final.log",
                     f"nav-eval ({arm.name}, seed {seed}, {split})", tick)
            evals[split] = str(res)
    finally:  # every attempt's wall time, interrupted ones included (not a SIGKILLed one)
        (run / "study-time.json").write_text(json.dumps(_times(run) + [time.monotonic() - t0]) + "\n")
    times = _times(run)
    record = {"arm": arm.name, "seed": seed, "checkpoint": str(final), "eval": evals, "view": str(view),
              "wall_s": sum(times), "attempts": len(times), "budget": budget_of(arm, cfg)}
    tmp = run / (DONE + ".tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(run / DONE)
    return record


def _times(run: Path) -> list[float]:
    try:
        return [float(x) for x in json.loads((run / "study-time.json").read_text())]
    except (OSError, ValueError, TypeError):
        return []
