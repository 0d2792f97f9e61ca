"""Run one (arm, seed) through the service, resumably.

    DIR/runs/<arm>/seed<k>/   nav-train's run folder (checkpoints/, log.jsonl, eval.jsonl, eval/, *.log) plus
                              nav-train.log (its console), study-time.json (wall seconds of every attempt) and
                              done.json (written last: the final checkpoint and its three eval files)

Training is in stretches: the first budget (arms.first_budget), then, while the plateau test (study.convergence)
fails, one extension more (arms.extension) up to the cap (arms.cap_budget) or the wall-time cap. State of a run:
`done` (done.json names a final checkpoint and eval files that exist) is skipped unless it is unconverged and the
cap asked now is larger, or the first budget asked is larger (then it continues like `partial`; an unpacked run,
done.json marked `packed` and no checkpoints (nav_learner.study.archive), cannot: that is an error); `partial`
(checkpoints, no done.json: an interrupted attempt) continues with nav-train --service.resume from the newest
intact checkpoint (the learner restores its update / env-step counters, so the budgets stay cumulative) - or,
when that checkpoint already spent the budget, goes straight to the plateau test; `new` starts fresh.

The final checkpoint is evaluated by nav-eval on the three splits with the watcher's settings (same seed, actions
sampled), so a result the watcher already wrote (eval/<ckpt>-<split>.json) is reused and a missing one is made
by `nav-eval --checkpoint`. With StudyConfig.record_paths, the coverage arms (study.coverage) train with nav-train
--record-paths (DIR/runs/<arm>/seed<k>/paths/<worker>.jsonl) and their final unseen-pair evaluation is made with
nav-eval --paths (a watcher result without its paths file is evaluated again: the same rows). nav-train runs in this process's group (Ctrl-C reaches both; it stops its children);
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
from nav_common.agent.path_record import paths_path
from nav_common.errors import CheckpointError
from nav_common.evaluation.output import result_path
from nav_common.procs import Supervisor, checkout_env
from nav_learner.study import convergence, coverage
from nav_learner.study.arms import Arm, budget_flags, cap_budget, extension, first_budget, learner_flags
from nav_learner.study.config import StudyConfig
from nav_learner.study.data import EVAL_SPLITS, episodes_of

DONE = "done.json"


class StudyError(RuntimeError):
    """An arm could not be trained or evaluated; the message says which and where its log is."""


class Interrupted(Exception):
    """nav-study was told to stop (SIGTERM); the arm at hand is left to resume."""


def run_dir(cfg: StudyConfig, arm: str, seed: int) -> Path:
    return Path(cfg.out) / "runs" / arm / f"seed{seed}"


def _env() -> dict:
    return checkout_env(OMP_WAIT_POLICY="PASSIVE")  # this checkout wins in the children


def read_done(run: Path, splits=EVAL_SPLITS) -> dict | None:
    try:
        done = json.loads((run / DONE).read_text())
    except (OSError, ValueError):
        return None
    # an unpacked run (nav_learner.study.archive) is final and travels without its checkpoints
    ok = ((done.get("packed") or Path(done.get("checkpoint", "")).is_file())
          and all(Path(p).is_file() for p in done.get("eval", {}).values()))
    return done if ok and set(done.get("eval", {})) >= set(splits) else None


def state(run: Path) -> str:
    if read_done(run):
        return "done"
    return "partial" if list_checkpoints(run / "checkpoints") else "new"


def _reached(path: Path) -> tuple[int, int] | None:
    """(update or epoch, env steps) of a checkpoint, None if it cannot be read."""
    try:
        ck = load_checkpoint(path)
    except CheckpointError:
        return None
    return ck.update, ck.env_steps


def _budget_spent(arm: Arm, path: Path, budget: int) -> bool:
    r = _reached(path)
    return r is not None and (r[1] if arm.algo == "ppo" else r[0]) >= budget


def train_argv(arm: Arm, cfg: StudyConfig, seed: int, run: Path, view: Path, resume: bool, budget: int,
               splits=EVAL_SPLITS) -> list[str]:
    sp = [f for s in splits for f in ("--eval-split", s)]
    return [sys.executable, "-m", "nav_learner.nav_train", "--out", str(run), "--dataset", str(view),
            "--workers", str(cfg.workers), "--num-envs", str(cfg.envs), "--seed", str(seed), *sp,
            "--eval-workers", str(cfg.eval_workers), "--eval-wait", "3600", "--learner-threads",
            str(cfg.learner_threads), "--no-dashboard", *learner_flags(arm, cfg), *budget_flags(arm, cfg, budget),
            *(["--record-paths"] if cfg.record_paths and arm.name in coverage.ROLLOUT_ARMS else []),
            *(["--service.resume"] if resume else [])]


def eval_argv(cfg: StudyConfig, seed: int, ckpt: Path, out: Path, view: Path, split: str,
              greedy: bool = False, paths: bool = False) -> list[str]:
    return [sys.executable, "-m", "nav_common.evaluation.cli", "--dataset", str(view), "--split", split,
            "--checkpoint", str(ckpt), "--out", str(out), "--seed", str(seed), "--workers", str(cfg.eval_workers),
            "--no-progress", *(["--greedy"] if greedy else []), *(["--paths"] if paths else [])]


def progress_of(arm: Arm, cfg: StudyConfig, run: Path, total: float | None = None) -> tuple[float, float]:
    """(done, total) of the arm's budget from the learner's log.jsonl (env steps for PPO, epochs for BC)."""
    total = float(total or first_budget(arm, cfg))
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
    return min(last, total), total


def _run(argv: list[str], log: Path, what: str, tick=None) -> None:
    kids = Supervisor(env=_env(), new_session=False)  # in our group: Ctrl-C in the terminal reaches it too
    p = kids.start(what, argv, log=log)
    stopped = []

    def on_term(signum, frame):
        stopped.append(signum)
        kids.signal(p, signal.SIGTERM)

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
        kids.signal(p, signal.SIGINT)  # Ctrl-C in a terminal reached it too; a direct one reaches only us
        p.wait(180)
        raise
    finally:
        signal.signal(signal.SIGTERM, old)
    if stopped:  # nav-train exits 0 after a SIGTERM: that is not a finished arm
        raise Interrupted(what)
    if p.returncode != 0:
        tail = [x for x in log.read_text(errors="replace").splitlines() if x.strip()][-1:] or [""]
        raise StudyError(f"{what} exited with code {p.returncode}: {tail[0].strip()[:300]} (see {log})")


def _train_to(arm: Arm, cfg: StudyConfig, seed: int, run: Path, view: Path, budget: int, tick, splits) -> bool:
    """Train (or resume) to `budget`; False when the wall-time cap ended it first."""
    found = list_checkpoints(run / "checkpoints")
    if found and _budget_spent(arm, found[-1][1], budget):
        return True
    t1 = time.monotonic()
    _run(train_argv(arm, cfg, seed, run, view, bool(found), budget, splits), run / "nav-train.log",
         f"nav-train ({arm.name}, seed {seed})", tick)
    found = list_checkpoints(run / "checkpoints")
    if not found:
        raise StudyError(f"{arm.name} seed {seed}: nav-train left no checkpoint in {run / 'checkpoints'}")
    if _budget_spent(arm, found[-1][1], budget):
        return True
    if time.monotonic() - t1 < 60 * cfg.minutes:  # before its budget and before the wall-time cap: stopped
        raise StudyError(f"nav-train ({arm.name}, seed {seed}) stopped before its budget (see "
                         f"{run / 'nav-train.log'}); rerun nav-study to resume it")
    return False


def _complete_evals(cfg: StudyConfig, seed: int, run: Path, view: Path, splits, tick, what: str) -> None:
    """Evaluate the checkpoints nav-train's watcher had not finished when nav-train exited (it waits for part of
    the final checkpoint's evaluation only), so the plateau test and the last-k rows see the newest ones."""
    done = {p["step"] for p in convergence.curve(run, splits)}
    last = max(done, default=-1)
    for step, path in list_checkpoints(run / "checkpoints"):
        if step > last:
            for s in splits:
                _evaluate(cfg, seed, path, run, view, run, s, tick, what)


def _evaluate(cfg: StudyConfig, seed: int, final: Path, run: Path, view: Path, out: Path, split: str, tick, what: str,
              greedy: bool = False, paths: bool = False) -> str:
    """The result file of `final` on `split` (made unless there); with `paths`, also its paths file (a result the
    watcher made without one is evaluated again with --paths: the same rows, as the settings are the same)."""
    res = result_path(out, final.stem, split)
    if not res.is_file() or (paths and not paths_path(res).is_file()):
        _run(eval_argv(cfg, seed, final, out, view, split, greedy, paths), run / "nav-eval-final.log", what, tick)
    return str(res)


def run_arm(arm: Arm, cfg: StudyConfig, seed: int, view: Path, tick=None, splits=EVAL_SPLITS) -> dict:
    """Train one arm for one seed until its plateau test passes or its cap (resumable: every stretch continues
    from the newest checkpoint), evaluate the final checkpoint (and the diagnostics); returns its done.json."""
    run = run_dir(cfg, arm.name, seed)
    first, cap = first_budget(arm, cfg), cap_budget(arm, cfg)
    done = read_done(run, splits)
    was = done.get("budget") if done and isinstance(done.get("budget"), int) else 0  # a dict: before plateaus
    if done and done.get("first_budget", 0) >= first and (done.get("converged") or was >= cap
                                                          or done.get("wall_capped")):
        return done
    if done and done.get("packed"):
        raise StudyError(f"{arm.name} seed {seed} was unpacked from {done['packed'].get('from')} without its "
                         f"checkpoints, so it cannot be trained to a larger budget or cap: train it here from new "
                         f"(move {run} away) or keep the budget it was packed with")
    budget = max(first, was) if done and not done.get("converged") else first
    if done:  # asked for more than it finished under: continue it from its final checkpoint
        (run / DONE).unlink()
    run.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    try:
        while True:
            in_time = _train_to(arm, cfg, seed, run, view, budget, tick, splits)
            _complete_evals(cfg, seed, run, view, splits, tick, f"nav-eval ({arm.name}, seed {seed})")
            conv = convergence.check(run, splits, arm.algo, cfg.plateau_k, cfg.plateau_delta, cfg.plateau_half)
            if conv["converged"] or budget >= cap or not in_time:
                break
            budget = min(cap, budget + extension(arm, cfg))
        final = list_checkpoints(run / "checkpoints")[-1][1]
        what = f"nav-eval ({arm.name}, seed {seed})"
        paths = cfg.record_paths and arm.name in coverage.PATH_EVAL_ARMS  # the coverage analysis' query paths
        evals = {s: _evaluate(cfg, seed, final, run, view, run, s, tick, what, paths=paths and s == coverage.SPLIT)
                 for s in splits}
        diag = {}
        if cfg.greedy_eval:
            diag["greedy"] = {s: _evaluate(cfg, seed, final, run, view, run / "diag" / "greedy", s, tick, what, True)
                              for s in splits}
        for j in range(cfg.extra_eval_seeds):
            out = run / "diag" / f"evalseed{j + 1}"
            diag[f"evalseed{j + 1}"] = {s: _evaluate(cfg, 1000 * (j + 1) + seed, final, run, view, out, s, tick, what)
                                        for s in splits}
    finally:  # every attempt's wall time, interrupted ones included (not a SIGKILLed one)
        (run / "study-time.json").write_text(json.dumps(_times(run) + [time.monotonic() - t0]) + "\n")
    times = _times(run)
    update, env_steps = _reached(final) or (0, 0)
    record = {"arm": arm.name, "seed": seed, "checkpoint": str(final), "eval": evals, "diag": diag,
              "view": str(view), "wall_s": sum(times), "attempts": len(times), "first_budget": first, "cap": cap,
              "budget": budget, "budget_unit": "env steps" if arm.algo == "ppo" else "epochs",
              "converged": bool(conv["converged"]), "wall_capped": not in_time, "convergence": conv,
              "reached": {"updates" if arm.algo == "ppo" else "epochs": update, "env_steps": env_steps,
                          "gradient_steps": gradient_steps(arm, cfg, view, update)}}
    tmp = run / (DONE + ".tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(run / DONE)
    return record


def gradient_steps(arm: Arm, cfg: StudyConfig, view: Path, update: int) -> int:
    """Optimizer steps: PPO epochs x minibatches per update; BC ceil(trajectories / batch) per epoch."""
    if arm.algo == "ppo":
        return update * cfg.ppo_epochs * min(2, cfg.envs)

    return update * -(-len(episodes_of(view, "train")) // cfg.bc_batch)


def _times(run: Path) -> list[float]:
    try:
        return [float(x) for x in json.loads((run / "study-time.json").read_text())]
    except (OSError, ValueError, TypeError):
        return []
