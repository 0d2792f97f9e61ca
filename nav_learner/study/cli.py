"""nav-study: the paper's experiment end to end through the service, with figures and verdicts.

    nav-study --preset tiny|small|paper --out DIR [--seeds 0 1 2] [--arms ppo bc ...] [--config study.toml]
              [any StudyConfig field as a flag: --ppo_steps 400000 --bc_epochs 30 ...]
    nav-study --out DIR --report-only        (rebuild results / report / figures from finished runs, with the
                                              study's saved config DIR/study.json unless --config is given)
    nav-study --out DIR --tune               (the lr x epochs sweep on the dev split -> DIR/tune.json)
    nav-study --out DIR --pack DEST | --unpack SRC
                                             (finished runs as packs, to go on or report on another machine:
                                              nav_learner.study.archive)

Builds each seed's dataset once (nav_learner.study.plan), then for each seed and arm trains with nav-train
(learner + actor workers + nav-eval watching every checkpoint on the three splits) until the plateau test passes
or the cap, and evaluates the final checkpoint on every split (plus the diagnostics); a finished (arm, seed) is
skipped, an interrupted one resumes from its last checkpoint. Writes DIR/results.json (+ results.json.gz with the
per-episode rows), DIR/report.md and DIR/figures/*.png. Errors are one line (exit 2 for bad input).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
import dataclasses

from nav_common.cli.errors import UsageError, run_cli
from nav_common.cli.flags import Parser, add_alias
from nav_learner.study.config import StudyConfig  # a dataclass: --help loads no torch or simulator

CONFIG_FILE = "study.json"


def parser() -> argparse.ArgumentParser:
    from nav_common.config import add_dataclass_args

    p = Parser(prog="nav-study", description=__doc__.splitlines()[0])
    p.add_argument("--config", help="JSON or TOML file of StudyConfig fields (flags override it)")
    p.add_argument("--report-only", action="store_true", help="no training: report the finished runs in --out")
    p.add_argument("--tune", action="store_true", help="the lr x epochs sweep on the dev split (DIR/tune.json)")
    p.add_argument("--pack", metavar="DEST", help="pack every finished run into DEST (nav_learner.study.archive)")
    p.add_argument("--unpack", metavar="SRC", help="restore the packs in SRC (builds the seeds' datasets first)")
    add_dataclass_args(p, StudyConfig)
    add_alias(p, "--num-envs", "--envs")  # nav-train's, nav-eval's and the learner's name for it
    return p


def parse(argv: list[str]) -> tuple[StudyConfig, argparse.Namespace]:
    a = parser().parse_args(argv)
    try:
        cfg = _config(a)
    except ValueError as e:
        raise UsageError(str(e)) from None
    return cfg, a


def _config(a: argparse.Namespace) -> StudyConfig:
    """--report-only without --config reads the study's own saved config (the runs were made with it), not the
    preset's defaults; a training run takes a --tune choice (DIR/tune.json) under the flags actually given."""

    from nav_common.config import config_from_args
    from nav_learner.study.tune import tuned_values

    out = Path(vars(a).get("out") or StudyConfig.out)
    saved = out / CONFIG_FILE
    if a.report_only and not a.config and saved.is_file():
        return config_from_args(StudyConfig, a, file=saved).check()
    cfg = config_from_args(StudyConfig, a)
    if not a.tune:
        tuned = {k: v for k, v in tuned_values(Path(cfg.out)).items() if k not in vars(a)}
        cfg = dataclasses.replace(cfg, **tuned)
    return cfg.check()


def _console():
    from rich.console import Console

    return Console(stderr=True)


def main(argv: list[str] | None = None) -> int:
    return run_cli(_main, argv, prog="nav-study")


def _main(argv: list[str]) -> int:
    cfg, a = parse(argv)
    from nav_learner.study.report import write_figures, write_report
    from nav_learner.study.results import build_results, write_results

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    con = _console()
    if a.tune:
        return _tune(cfg, con)
    if a.pack or a.unpack:
        return _archive(a, cfg, con)
    failed: list[str] = []
    if a.report_only:
        done, expert = _finished(cfg)
        if not done:
            raise UsageError(f"--report-only: no finished run under {out / 'runs'} (run nav-study without it first)")
    else:
        done, expert, failed, rc = _train_all(cfg, con)
        if rc is not None:
            return rc
    if not done:
        print(f"nav-study: error: {failed[0]}", file=sys.stderr)
        return 1
    results = build_results(cfg, done, expert)
    slim, gz = write_results(results, out)
    write_figures(results, out)
    report = write_report(results, out, f"nav-study report ({out})")
    for v in results["verdicts"]:
        con.print(f"({v['id']}) {v['claim']}: [bold]{v['verdict']}[/bold]")
    con.print(f"wrote {slim}, {gz}, {report} and {out / 'figures'}")
    for line in failed:
        print(f"nav-study: error: {line}", file=sys.stderr)
    return 1 if failed else 0  # a failed arm: rerun to retry it (the finished ones are kept)


def _archive(a: argparse.Namespace, cfg: StudyConfig, con) -> int:
    """--pack DEST / --unpack SRC: the study's tune.json travels with the packs (it sets the training config)."""
    import shutil

    from nav_learner.study import archive, plan
    from nav_learner.study.tune import TUNE_FILE

    if a.pack and a.unpack:
        raise UsageError("--pack and --unpack: give one of them")
    src = Path(a.unpack or a.pack)
    if a.unpack:
        if not (src / "runs").is_dir():
            raise UsageError(f"--unpack {src}: no runs/ folder of packs there (make them with --pack)")
        if (src / TUNE_FILE).is_file() and not (Path(cfg.out) / TUNE_FILE).is_file():
            shutil.copyfile(src / TUNE_FILE, Path(cfg.out) / TUNE_FILE)
            cfg = _config(a)  # the tuned values it carries are part of the config the packs were trained with
        try:
            archive.check_configs(cfg, src)
        except archive.PackError as e:
            raise UsageError(str(e)) from None
    views, data = {}, {}
    for seed in cfg.seeds:
        if a.pack:  # as the runs left them (a run may be reading them now)
            got = plan.built_views(cfg, seed)
            if got:
                views[seed], data[seed] = got
            continue
        try:
            views[seed] = plan.seed_views(cfg, seed, [*cfg.arms, "ppo"], log=con.print)
            data[seed] = plan.study_dataset(plan.seed_config(cfg, seed), log=con.print)
        except ValueError as e:
            raise UsageError(str(e)) from None
    try:
        if a.unpack:
            n = archive.unpack(cfg, src, views, data, log=con.print)
            con.print(f"unpacked {n} runs into {Path(cfg.out) / 'runs'}")
            return 0
        n = archive.pack(cfg, src, views, data, log=con.print)
    except archive.PackError as e:
        raise UsageError(str(e)) from None
    for name in (CONFIG_FILE, TUNE_FILE):
        if (Path(cfg.out) / name).is_file():
            shutil.copyfile(Path(cfg.out) / name, src / name)
    con.print(f"packed {n} runs into {src / 'runs'}")
    return 0


def _finished(cfg: StudyConfig) -> tuple[dict, dict]:
    from nav_learner.study.data import EVAL_SPLITS
    from nav_learner.study.plan import seed_config
    from nav_learner.study.runner import read_done, run_dir

    done: dict[str, dict[int, dict]] = {}
    expert: dict[int, dict[str, str]] = {}
    for name in cfg.arms:
        for seed in cfg.seeds:
            rec = read_done(run_dir(cfg, name, seed))
            if rec:
                done.setdefault(name, {})[seed] = rec
    for seed in cfg.seeds:
        files = {s: Path(seed_config(cfg, seed).out) / "expert" / "eval" / f"expert-{s}.json" for s in EVAL_SPLITS}
        if all(f.is_file() for f in files.values()):
            expert[seed] = {s: str(f) for s, f in files.items()}
    return done, expert


def _progress(con, cfg):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), console=con, disable=not cfg.progress)


def _ticker(prog, task, arm, cfg, run):
    from nav_learner.study.runner import progress_of

    unit = "env steps" if arm.algo == "ppo" else "epochs"

    def tick():
        d, t = progress_of(arm, cfg, run)
        prog.update(task, completed=min(1.0, d / t), info=f"{d:,.0f}/{t:,.0f} {unit} (first budget)")
    return tick


def _train_all(cfg: StudyConfig, con):
    """Every seed's data, expert evaluation and arms, seed by seed (a partial study has whole seeds)."""
    from nav_common.config import to_dict
    from nav_learner.study import plan
    from nav_learner.study.arms import ARMS
    from nav_learner.study.runner import Interrupted, StudyError, _env, read_done, run_arm, run_dir

    out = Path(cfg.out)
    (out / CONFIG_FILE).write_text(json.dumps(to_dict(cfg), indent=2) + "\n")
    done: dict[str, dict[int, dict]] = {}
    expert: dict[int, dict[str, str]] = {}
    failed: list[str] = []
    t0 = time.monotonic()
    jobs = [(seed, arm) for seed in cfg.seeds for arm in cfg.arms]
    with _progress(con, cfg) as prog:
        total = prog.add_task("study", total=len(jobs), info="")
        for seed in cfg.seeds:
            try:
                views = plan.seed_views(cfg, seed, [*cfg.arms, "ppo"], log=con.print)
            except ValueError as e:
                raise UsageError(str(e)) from None
            if cfg.expert_eval:
                try:
                    expert[seed] = plan.expert_eval(cfg, seed, views["all"], out / "expert.log", _env())
                except RuntimeError as e:
                    failed.append(str(e))
            for name in cfg.arms:
                arm, run = ARMS[name], run_dir(cfg, name, seed)
                task = prog.add_task(f"{name} seed {seed}", total=1.0, info="")
                was_done = read_done(run) is not None
                try:
                    rec = run_arm(arm, cfg, seed, views[arm.view], _ticker(prog, task, arm, cfg, run))
                except Interrupted:
                    con.print(f"stopped during {name} seed {seed}: rerun the same command to resume it")
                    return done, expert, failed, 130
                except StudyError as e:  # one arm's failure does not stop the others (a long unattended run)
                    failed.append(str(e))
                    prog.update(task, info="FAILED")
                    prog.advance(total)
                    continue
                done.setdefault(name, {})[seed] = rec
                prog.update(task, completed=1.0, info="skipped (finished before)" if was_done else
                            f"done in {rec['wall_s'] / 60:.1f} min, {'converged' if rec['converged'] else 'NOT converged'}")
                prog.advance(total)
    con.print(f"{len(jobs) - len(failed)} of {len(jobs)} runs finished ({(time.monotonic() - t0) / 60:.1f} min)")
    return done, expert, failed, None


def _tune(cfg: StudyConfig, con) -> int:
    from nav_learner.study import plan
    from nav_learner.study.runner import Interrupted, StudyError, run_arm
    from nav_learner.study.tune import TUNE_FILE, grid, run_tune

    try:
        view = plan.dev_view(cfg, log=con.print)
    except ValueError as e:
        raise UsageError(str(e)) from None
    with _progress(con, cfg) as prog:
        total = prog.add_task("tune", total=len(grid(cfg)), info="")

        def tick_for(name, arm, tcfg, run):
            prog.advance(total)
            return _ticker(prog, prog.add_task(name, total=1.0, info=""), arm, tcfg, run)
        try:
            body = run_tune(cfg, view, run_arm, tick_for)
        except Interrupted:
            con.print("stopped during --tune: rerun the same command to resume it")
            return 130
        except StudyError as e:
            print(f"nav-study: error: {e}", file=sys.stderr)
            return 1
    for algo, values in body["chosen"].items():
        con.print(f"{algo}: " + ", ".join(f"{k} = {v}" for k, v in values.items()))
    con.print(f"wrote {Path(cfg.out) / TUNE_FILE}: later runs into {cfg.out} use it (a flag still wins)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
