"""nav-study: the paper's experiment end to end through the service, with figures and verdicts.

    nav-study --preset tiny|small|paper --out DIR [--seeds 0 1 2] [--arms ppo bc ...] [--config study.toml]
              [any StudyConfig field as a flag: --ppo_steps 400000 --bc_epochs 30 ...]
    nav-study --out DIR --report-only        (rebuild results.json / report.md / figures from finished runs)

Builds DIR/data once (nav_learner.study.data), then for each seed and arm trains with nav-train (learner + actor
workers + nav-eval watching every checkpoint on the three splits) and evaluates the final checkpoint on every
split; a finished (arm, seed) is skipped, an interrupted one resumes from its last checkpoint. Writes
DIR/results.json, DIR/report.md and DIR/figures/*.png. Errors are one line (exit 2 for bad input).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from nav_common.cli.errors import UsageError, run_cli
from nav_learner.study.config import StudyConfig

CONFIG_FILE = "study.json"


def parser() -> argparse.ArgumentParser:
    from nav_common.config import add_dataclass_args

    p = argparse.ArgumentParser(prog="nav-study", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="JSON or TOML file of StudyConfig fields (flags override it)")
    p.add_argument("--report-only", action="store_true", help="no training: report the finished runs in --out")
    add_dataclass_args(p, StudyConfig)
    p.add_argument("--dataset", metavar="DIR", help="run on this nav-dataset build folder instead of building DIR/data "
                                                    "(scene files, habitat episode files, another scene-set seed)")
    from nav_common.sim.procgen_layout import STYLES
    for role in ("train", "val"):
        p.add_argument(f"--{role}-family", choices=sorted(STYLES), default="apartment",
                       help=f"procedural generator family of the {role} scenes (unseen scenes of another family)")
    return p


def parse(argv: list[str]) -> tuple[StudyConfig, argparse.Namespace]:
    from nav_common.config import config_from_args

    a = parser().parse_args(argv)
    try:
        cfg = config_from_args(StudyConfig, a).check()
    except ValueError as e:
        raise UsageError(str(e)) from None
    return cfg, a


def _console():
    from rich.console import Console

    return Console(stderr=True)


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, prog="nav-study")


def _main(argv: list[str]) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from nav_common.config import to_dict
    from nav_learner.study import data as study_data
    from nav_learner.study.arms import ARMS, VIEWS
    from nav_learner.study.report import write_figures, write_report
    from nav_learner.study.results import build_results
    from nav_learner.study.runner import Interrupted, StudyError, read_done, run_arm, run_dir, progress_of

    cfg, a = parse(argv)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    con = _console()
    done: dict[str, dict[int, dict]] = {}
    failed: list[str] = []
    if not a.report_only:
        try:
            data = study_data.use_dataset(a.dataset) if a.dataset else study_data.build_dataset(
                cfg, log=con.print, train_family=a.train_family, val_family=a.val_family)
        except ValueError as e:
            raise UsageError(str(e)) from None
        (out / CONFIG_FILE).write_text(json.dumps(to_dict(cfg), indent=2) + "\n")
        views = {v: study_data.make_view(data, out / "views", v, *VIEWS[v]) for v in {ARMS[x].view for x in cfg.arms}}
        jobs = [(seed, arm) for seed in cfg.seeds for arm in cfg.arms]
        t0 = time.monotonic()
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                      TimeElapsedColumn(), console=con, disable=not cfg.progress) as prog:
            total = prog.add_task("study", total=len(jobs), info="")
            for seed, name in jobs:
                arm = ARMS[name]
                run = run_dir(cfg, name, seed)
                unit = "env steps" if arm.algo == "ppo" else "epochs"
                task = prog.add_task(f"{name} seed {seed}", total=1.0, info="")

                def tick(arm=arm, run=run, task=task, unit=unit):
                    d, t = progress_of(arm, cfg, run)
                    prog.update(task, completed=d / t, info=f"{d:,.0f}/{t:,.0f} {unit}")

                was_done = read_done(run) is not None
                try:
                    rec = run_arm(arm, cfg, seed, views[arm.view], tick)
                except Interrupted:
                    con.print(f"stopped during {name} seed {seed}: rerun the same command to resume it")
                    return 130
                except StudyError as e:  # one arm's failure does not stop the others (a long unattended run)
                    failed.append(str(e))
                    prog.update(task, info="FAILED")
                    prog.advance(total)
                    continue
                done.setdefault(name, {})[seed] = rec
                prog.update(task, completed=1.0, info="skipped (finished before)" if was_done else
                            f"done in {rec['wall_s'] / 60:.1f} min")
                prog.advance(total)
        con.print(f"{len(jobs) - len(failed)} of {len(jobs)} runs finished ({(time.monotonic() - t0) / 60:.1f} min)")
    else:
        for name in cfg.arms:
            for seed in cfg.seeds:
                rec = read_done(run_dir(cfg, name, seed))
                if rec:
                    done.setdefault(name, {})[seed] = rec
        if not done:
            raise UsageError(f"--report-only: no finished run under {out / 'runs'} (run nav-study without it first)")
    if not done:
        print(f"nav-study: error: {failed[0]}", file=sys.stderr)
        return 1
    results = build_results(cfg, done)
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    write_figures(results, out)
    report = write_report(results, out, f"nav-study report ({out})")
    for v in results["verdicts"]:
        con.print(f"({v['id']}) {v['claim']}: [bold]{v['verdict']}[/bold]")
    con.print(f"wrote {out / 'results.json'}, {report} and {out / 'figures'}")
    for line in failed:
        print(f"nav-study: error: {line}", file=sys.stderr)
    return 1 if failed else 0  # a failed arm: rerun to retry it (the finished ones are kept)


if __name__ == "__main__":
    sys.exit(main())
