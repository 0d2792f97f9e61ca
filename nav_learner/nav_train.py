"""nav-train: the whole service on one machine, one command.

    nav-train --out runs/demo [--minutes 10] [--steps N] [--workers 2] [nav-learner flags ...]

Builds the default benchmark's dataset when absent (nav_learner.benchmark), then starts as child processes,
each in its own process group, on a free loopback port:
    nav-learner  (the zenoh router; PPO; a checkpoint every --checkpoint-every updates, announced on the bus)
    nav-actor --config <out>/run_config.json --workers N  (N spawned simulator workers)
    nav-eval --config <out>/run_config.json --split unseen_pairs  (the evaluator: --watch <out> on the learner's
                 router; every checkpoint once, in order, on held-out pairs; eval.jsonl, eval/, its lines on
                 nav/<run>/metrics/eval)
and shows a live dashboard fed by nav/<run>/metrics/* (the same key any dashboard elsewhere can read).
It stops at the end of the budget (the learner's own --service.minutes / --total_env_steps and a final
checkpoint; nav-train then waits for nav-eval to evaluate it), on Ctrl-C or SIGTERM (the learner saves a checkpoint and tells the actors to stop), and in every
case reaps every child and grandchild (SIGTERM, grace, SIGKILL of each process group).

The run's config is resolved here once, from nav-train's flags, the benchmark's settings and the nav-learner
flags below, and handed over as one file: <out>/run_config.json (the shape of the config.json the learner
saves), read by every child with `--config`: nav-learner (only the resume decision travels as a flag beside it),
nav-actor (its run id and router; beside it --workers, --connect-timeout and, with --record-paths, --record-paths
<out>/paths) and nav-eval (dataset, run folder, run id, router, seed, W&B; beside it --split and --workers).
The run folder (--out): run_config.json, config.json, log.jsonl (one row per update), eval.jsonl, tb/ (TensorBoard),
checkpoints/, eval/ (nav-eval's per-episode results), paths/ (with --record-paths: the training episodes' paths), learner.log, actors.log and evaluator.log (the children's output), data/ (the benchmark, unless --data).
Flags it does not know are nav-learner flags (`--ppo.lr 5e-4`, `--env.camera.width 64 ...`), checked before
anything starts.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
import json
import socket

from nav_common.cli.errors import UsageError, run_cli
from nav_common.cli.flags import Parser, add_alias
from nav_common.procs import Supervisor, checkout_env
from nav_learner.benchmark import DEFAULT  # a dataclass only: `--help` imports nothing heavy (tests/cli/test_cli.py)

RUN_ENV = "NAVFLEET_TRAIN_RUN"  # set in every child: marks the processes of one nav-train run


def parser() -> argparse.ArgumentParser:
    p = Parser(prog="nav-train", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/demo", help="the run folder (default runs/demo)")
    p.add_argument("--minutes", type=float, default=10.0, help="wall-time budget of training (0 = none)")
    p.add_argument("--steps", type=int, default=0, help="env-step budget (0 = none; the first budget spent wins)")
    p.add_argument("--workers", type=int, default=2, help="actor worker processes (torch threads 1 each)")
    p.add_argument("--num-envs", dest="envs", type=int, default=DEFAULT.envs, metavar="N",
                   help="envs per worker (the learner's --num_envs)")
    p.add_argument("--seed", type=int, default=0, help="training seed (the benchmark's episodes are fixed)")
    p.add_argument("--data", default=None, help="benchmark dataset folder (default <out>/data; built if absent)")
    p.add_argument("--dataset", default=None,
                   help="a `nav-dataset build` folder used as is instead of the benchmark (nothing is built): "
                        "training on its train split, nav-eval on its splits")
    p.add_argument("--pairs", type=int, default=DEFAULT.train, help="training pairs of the benchmark")
    p.add_argument("--eval-pairs", type=int, default=DEFAULT.unseen_pairs, help="held-out eval pairs")
    p.add_argument("--checkpoint-every", dest="eval_every", type=int, default=20, metavar="K",
                   help="checkpoint every k updates (and at start and end); nav-eval evaluates each (0 = end only; "
                        "the learner's --service.checkpoint_every)")
    p.add_argument("--eval-split", action="append", default=None,
                   help="nav-eval's split(s) (default unseen_pairs: held-out pairs; repeat for more)")
    p.add_argument("--eval-workers", type=int, default=1, help="nav-eval's worker processes")
    p.add_argument("--eval-wait", type=float, default=600.0,
                   help="seconds to wait at the end for nav-eval to evaluate the final checkpoint")
    p.add_argument("--keep-checkpoints", type=int, default=0, metavar="N",
                   help="keep the newest N checkpoints and every one nav-eval has not evaluated yet (0 = all)")
    p.add_argument("--service.eval_every", dest="learner_eval_every", type=int, default=0, metavar="K",
                   help="the learner's own in-process evaluation every k updates (0 = off; nav-eval does it; "
                        "the learner's flag of the same name)")
    # 1: the default model's update was fastest on one thread on the 2-core box (0.55 s vs 0.69 s an update with
    # 2; bench/e2e.py's t_train vs t_train_learner: 0.52 vs 1.17 ms a sample). Raise it for big models, many cores.
    p.add_argument("--learner-threads", type=int, default=1,
                   help="torch threads of the learner's update (default 1)")
    p.add_argument("--no-dashboard", action="store_true", help="plain progress lines instead of the live table")
    p.add_argument("--actor-nice", type=int, default=5,
                   help="niceness increment of the actor workers (nav-actor --nice): the learner's update is the "
                        "critical path on a shared machine (bench/e2e.py: +20-35 %% env steps/s on 2 cores); 0 = off")
    p.add_argument("--record-paths", action="store_true",
                   help="the actors record every ended training episode's path in <out>/paths/<worker id>.jsonl "
                        "(nav-actor --record-paths; the study's coverage analysis reads them)")
    add_alias(p, "--envs", "--num-envs")  # the old spellings (scripts, the study's runs)
    add_alias(p, "--eval-every", "--checkpoint-every")
    add_alias(p, "--learner-eval-every", "--service.eval_every")  # its nav-train-only name before
    return p


def split_path(data: Path, split: str) -> Path:
    from nav_common.data.dataset import split_path as path

    return path(data, split)


def learner_argv(a, extra: list[str], bench, data: Path, run: str, endpoint: str) -> list[str]:
    budget = ["--total_env_steps", str(a.steps)] if a.steps else ["--num_updates", str(10 ** 9)]
    base = list(bench.learner)
    if "--policy.preset" in extra:  # presets apply before every flag, so the benchmark's
        i = base.index("--policy.hidden")  # --policy.hidden 128 would shrink the preset's net (paper: 512)
        del base[i:i + 2]
    return [*base, "--scenes", bench.scene, "--episode_file", str(split_path(data, "train")),
            "--num_envs", str(a.envs), "--seed", str(a.seed), *budget, "--torch_threads", str(a.learner_threads),
            "--no-progress", "--log_every", "10",
            "--service.run", run, "--service.endpoint", endpoint, "--service.out", str(a.out),
            "--service.minutes", str(a.minutes), "--service.eval_data", str(data),
            "--service.eval_splits", "seen_pairs", "unseen_pairs", "--service.eval_every", str(a.learner_eval_every),
            "--service.checkpoint_every", str(a.eval_every),
            "--service.start_workers", str(a.workers), "--service.keep_checkpoints", str(a.keep_checkpoints),
            *extra]


def actor_argv(a, run_config: Path) -> list[str]:
    """nav-actor's command line: the run's file (its run id and router) plus what is the actors' own."""
    rec = ["--record-paths", str((Path(a.out) / "paths").resolve())] if a.record_paths else []
    return ["-m", "nav_actors.main", "--config", str(run_config), "--workers", str(a.workers),
            "--connect-timeout", "120", "--nice", str(a.actor_nice), *rec]


def eval_argv(a, run_config: Path) -> list[str]:
    """nav-eval's command line: the run's file (dataset, run folder, run id, router, seed, W&B project and mode,
    no progress bars) plus what is the evaluator's own (its splits and workers)."""
    splits = [x for v in (a.eval_split or ["unseen_pairs"]) for x in v.split(",") if x]
    return ["-m", "nav_common.evaluation.cli", "--config", str(run_config),
            *(f for x in splits for f in ("--split", x)), "--workers", str(a.eval_workers)]


def final_evaluated(out: Path) -> bool:
    """nav-eval has a row for the newest checkpoint (the learner's last save) in eval.jsonl."""

    from nav_common.agent.checkpoint import list_checkpoints

    found = list_checkpoints(out / "checkpoints")
    if not found:
        return True
    try:
        steps = {json.loads(x).get("step") for x in (out / "eval.jsonl").read_text().splitlines() if x.strip()}
    except (OSError, ValueError):
        return False
    return found[-1][0] in steps


def _check(a) -> None:
    if a.keep_checkpoints < 0:
        raise UsageError(f"--keep-checkpoints must be >= 0, got {a.keep_checkpoints}")
    if not 0 <= a.actor_nice <= 19:
        raise UsageError(f"--actor-nice must be in 0..19 (a niceness increment), got {a.actor_nice}")
    for name in ("workers", "envs", "pairs", "eval_pairs", "learner_threads", "eval_workers"):
        if getattr(a, name) < 1:
            flag = {"envs": "num-envs"}.get(name, name.replace("_", "-"))
            raise UsageError(f"--{flag} must be >= 1, got {getattr(a, name)}")
    if a.minutes < 0 or a.steps < 0 or a.eval_every < 0 or a.learner_eval_every < 0:
        raise UsageError("--minutes, --steps, --checkpoint-every and --service.eval_every must be >= 0")
    from nav_common.errors import EvalError
    from nav_common.evaluation.cli import parse_splits

    try:
        parse_splits(a.eval_split or ["unseen_pairs"])
    except EvalError as e:
        raise UsageError(f"--eval-split: {e}") from None
    if not a.minutes and not a.steps:
        raise UsageError("give a budget: --minutes M or --steps N (or both)")


def supervisor(out: Path) -> Supervisor:
    """nav-train's children, each leading its own process group (so Ctrl-C in the terminal reaches nav-train
    only, and a group kill reaches the actor workers nav-actor spawned), marked as this run's (RUN_ENV)."""
    # PASSIVE: OpenMP threads sleep instead of spinning at barriers (see nav_learner/learner.py)
    env = checkout_env({"OMP_WAIT_POLICY": "PASSIVE", **os.environ}, **{RUN_ENV: f"{out.resolve()}:{os.getpid()}"})
    return Supervisor(env=env, prefix=[sys.executable])


ERROR_LINE = re.compile(r"^(nav-[\w-]+: (internal )?error\b|[\w.]*(Error|Exception)\b:?)")


def last_line(path: Path) -> str:
    """The child's own error line from its log: the first `nav-x: error: ...` / `SomeError: ...` line (what it
    said first is the cause; later lines are consequences), else its last line."""
    try:
        lines = [x.strip() for x in path.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return ""
    errs = [x for x in lines if ERROR_LINE.match(x)]
    return (errs[:1] or lines[-1:] or [""])[0]


def wait_for_router(learner: subprocess.Popen, endpoint: str, timeout_s: float = 180.0) -> bool:
    """Until the learner's router accepts TCP connections (True) or the learner exits / timeout_s passes (False):
    a learner that fails at start is then reported at once instead of after the dashboard's connect retries."""

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while learner.poll() is None and time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.25)
    return False


def _made_dirs(path: Path) -> list[Path]:
    """The folders mkdir(parents=True) of `path` would create, innermost first."""
    made = []
    p = path.resolve()
    while not p.exists():
        made.append(p)
        p = p.parent
    return made


def _remove_if_empty(made: list[Path]) -> None:
    """Remove the folders this command made (innermost first) and empty folders under them; files stay."""
    if not made:
        return
    for root, _dirs, files in os.walk(made[0], topdown=False):
        if not files and not os.listdir(root):
            os.rmdir(root)
    for d in made[1:]:
        try:
            d.rmdir()
        except OSError:
            break


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, prog="nav-train")


def _main(argv: list[str]) -> int:
    a, extra = parser().parse_known_args(argv)  # before the heavy imports: --help answers at once
    from nav_common.transport.bus import free_port
    from nav_learner.benchmark import ensure_dataset
    from nav_learner.dashboard import Dashboard
    from nav_learner.service_config import RUN_CONFIG, child_argv, parse_args, save_config

    _check(a)
    out = Path(a.out)
    if a.dataset and a.data:
        raise UsageError("--dataset and --data are two dataset folders: give one")
    data = Path(a.dataset or a.data or out / "data")
    if a.dataset and not split_path(data, "train").is_file():
        raise UsageError(f"--dataset {data}: no {split_path(data, 'train')} (build it with nav-dataset build)")
    bench = dataclasses.replace(DEFAULT, train=a.pairs, unseen_pairs=a.eval_pairs,
                                seen_pairs=min(DEFAULT.seen_pairs, a.pairs))
    run = f"train-{uuid.uuid4().hex[:8]}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    from nav_common.cli.flags import canonical_argv
    from nav_learner.service_config import parser as learner_parser

    extra = canonical_argv(learner_parser(), extra)  # one spelling: the preset look reads it
    largv = learner_argv(a, extra, bench, data, run, endpoint)
    try:
        cfg, svc = parse_args(largv)  # every learner flag checked before anything starts
    except ValueError as e:
        raise UsageError(str(e)) from None
    if svc.min_workers > a.workers:
        raise UsageError(f"--service.min_workers {svc.min_workers} > --workers {a.workers}: the learner would wait "
                         "forever; lower --service.min_workers or raise --workers")
    made = _made_dirs(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        if not a.dataset:
            ensure_dataset(data, bench)
    except BaseException as e:  # a failed command leaves no empty folders behind
        _remove_if_empty(made)
        if isinstance(e, ValueError):
            raise UsageError(str(e)) from None
        raise

    stop, failed = {"sig": None, "finished": False}, {}
    learner = None  # bound before the handler can run

    def on_signal(signum, frame):
        stop["sig"] = signum
        stop["finished"] = learner is not None and learner.poll() == 0  # the run was over: nothing was cut short

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    kids = supervisor(out)
    dash = None
    try:
        run_config = save_config(out / RUN_CONFIG, cfg, svc)
        learner = kids.start("learner", ["-m", "nav_learner.learner_cli", *child_argv(run_config, svc)],
                             log=out / "learner.log")
        actors = kids.start("actors", actor_argv(a, run_config), log=out / "actors.log")
        evaluator = kids.start("evaluator", eval_argv(a, run_config), log=out / "evaluator.log")
        up = wait_for_router(learner, endpoint)
        dash = Dashboard(run, endpoint if up else None, out, a, live=not a.no_dashboard, connect_s=10)
        watchdog = time.monotonic() + 60 * a.minutes + 600 if a.minutes else None
        while learner.poll() is None and stop["sig"] is None:
            dash.poll(until=time.monotonic() + 0.5)
            if watchdog and time.monotonic() > watchdog:
                dash.note("the learner overran its budget by 10 minutes: stopping it")
                break
            if actors.poll() not in (None, 0):  # 0: told to stop by the learner at the end of its budget
                dash.note(f"nav-actor failed (exit {actors.returncode}): {last_line(out / 'actors.log')}")
                failed["actors"] = True
                break
            if evaluator.poll() not in (None, 0) and "evaluator" not in failed:  # training goes on without it
                failed["evaluator"] = False
                dash.note(f"nav-eval failed (exit {evaluator.returncode}): {last_line(out / 'evaluator.log')}")
        if learner.poll() is None:  # Ctrl-C / SIGTERM / watchdog: the learner saves and tells actors to stop
            kids.signal(learner, signal.SIGTERM)
        kids.stop("learner", wait_s=120)
        early = learner.returncode not in (0, None) and stop["sig"] is None  # it failed: nothing to wait for
        kids.stop("actors", wait_s=0 if early else 30)
        # The router went with the learner: nav-eval's last rows reach the dashboard through eval.jsonl.
        deadline = time.monotonic() + (0 if early else a.eval_wait)
        while (stop["sig"] is None and evaluator.poll() is None and not final_evaluated(out)
               and time.monotonic() < deadline):
            dash.poll(until=time.monotonic() + 0.5)
            dash.read_eval_file()
        dash.read_eval_file()
        if not early and stop["sig"] is None and evaluator.poll() is None and not final_evaluated(out):
            dash.note(f"nav-eval did not finish the final checkpoint within --eval-wait {a.eval_wait:g} s; "
                      f"evaluate it later: nav-eval --dataset {data} --watch {out} (or raise --eval-wait)")
        if evaluator.poll() not in (None, 0) and "evaluator" not in failed:
            dash.note(f"nav-eval failed (exit {evaluator.returncode}): {last_line(out / 'evaluator.log')}")
        kids.signal(evaluator, signal.SIGTERM, group=False)  # the leader only (its pool workers must not die first):
        # it finishes the checkpoint at hand, then exits
        kids.stop("evaluator", wait_s=0 if early else 30)
        dash.poll(until=time.monotonic() + 0.2)
    finally:
        if dash is not None:
            dash.close()
        kids.close()
        for s, h in old.items():
            signal.signal(s, h)
    code = learner.returncode
    if failed.get("actors"):
        print(f"nav-train: error: nav-actor failed: {last_line(out / 'actors.log')} (see {out / 'actors.log'})",
              file=sys.stderr)
        return 1
    if stop["sig"] is not None:
        if stop["finished"]:  # the learner had finished: only the wait for the last evaluation was cut
            print(f"nav-train: signal {stop['sig']} after training finished; run folder {out}", file=sys.stderr)
            return 0
        print(f"nav-train: stopped by signal {stop['sig']} before the end of the budget; run folder {out} "
              f"(continue it with the same command plus --service.resume)", file=sys.stderr)
        return 128 + int(stop["sig"])  # 130 for Ctrl-C, 143 for SIGTERM: schedulers see it did not finish
    if code != 0:
        print(f"nav-train: error: the learner exited with code {code}: {last_line(out / 'learner.log')} "
              f"(see {out / 'learner.log'})", file=sys.stderr)
        return code if code in (1, 2) else 1
    dash.summary()
    return 0


if __name__ == "__main__":
    sys.exit(main())
