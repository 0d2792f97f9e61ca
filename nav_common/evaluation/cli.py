"""nav-eval: the paper's metrics on the paper's splits, for one checkpoint, every checkpoint of a run, or the expert.

  nav-eval --dataset D --split unseen_scenes --checkpoint RUN/checkpoints/ckpt-000100.pt [--workers 2]
  nav-eval --dataset D --split all --watch RUN [--exit-when-idle 600]
  nav-eval --dataset D --split seen_pairs --expert --out DIR        (the shortest-path expert, same code path)
  nav-eval --dataset D --split unseen_pairs --watch RUN --connect tcp/HOST:7447 --run ID
      (also learns of checkpoints from the learner's announcements on nav/ID/checkpoint, and publishes each
       eval.jsonl line on nav/ID/metrics/eval: nav_common/evaluation/link.py; SIGTERM ends --watch cleanly)

Actions are sampled (the paper's protocol) unless --greedy. The checkpoint's own env config is used; --env.*
flags override it, and a camera that differs from the one the checkpoint was trained for is an error, as is
any --policy.* setting the checkpoint's architecture does not have. Outputs go to the run folder (or --out):
eval/{ckpt}-{split}.json (per-episode rows + aggregate), a line per (checkpoint, split) in eval.jsonl, and
with --viz K, eval/viz/{ckpt}/{split}-NNNN.png (map, paths, legend, scale bar); with --video K,
eval/video/{ckpt}/{split}-NNNN.mp4 (or .gif: --video-format gif; nav_common/evaluation/video.py); with --paths,
every episode's path (x, z in cm) in eval/{ckpt}-{split}.paths.jsonl.gz (nav_common/agent/path_record.py).
Bad input: one line on stderr, exit 2.

  nav-eval --config RUN/run_config.json --split unseen_pairs      (how nav-train starts it)
      The run's one config (nav-train's run_config.json, a run folder's config.json, a nav-learner --config file)
      gives --dataset (its service.eval_data, else its dataset), --seed, --scene-dir, --no-progress, --wandb and
      --wandb-mode, and unless --checkpoint / --expert is given, --watch (its service.out) with --run and
      --connect (its service.run; its service.connect, else service.endpoint). Flags given beside it win; it
      wins over $NAVFLEET_RUN / $NAVFLEET_CONNECT. The env and policy come from each checkpoint, as without it.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

from nav_common.cli.errors import run_cli
from nav_common.cli.flags import Parser, typed
from nav_common.errors import EvalError
from nav_common.run_config import load_run_config

EVAL_SPLITS = ("seen_pairs", "unseen_pairs", "unseen_scenes")


class _Parser(Parser):
    def error(self, message):  # argparse prints usage + message; the CLI promises one line
        raise EvalError(f"{message} (see {self.prog} --help)")


def parser() -> argparse.ArgumentParser:
    from nav_common import wandb_log
    from nav_common.agent.policy_config import PolicyConfig  # settings modules: --help loads no torch or trimesh
    from nav_common.config import add_dataclass_args
    from nav_common.sim.settings import EnvConfig

    ap = _Parser(prog="nav-eval", description="Evaluate PointNav checkpoints on the paper's splits.")
    ap.add_argument("--config", metavar="FILE",
                    help="the run's config file (nav-train's run_config.json, a run's config.json): --dataset, "
                         "--watch, --run, --connect, --seed ... default to its settings; flags win")
    ap.add_argument("--dataset", help="a `nav-dataset build` folder (required unless --config gives one)")
    ap.add_argument("--split", action="append", required=True,
                    help=f"{', '.join(EVAL_SPLITS)} or all; repeat or comma-separate for several")
    what = ap.add_mutually_exclusive_group()  # one is required: run() checks it (--config may give --watch)
    what.add_argument("--checkpoint", help="one checkpoint file")
    what.add_argument("--watch", metavar="RUN", help="a run folder: evaluate each of its checkpoints once, in order")
    what.add_argument("--expert", action="store_true", help="evaluate the shortest-path expert")
    ap.add_argument("--out", help="output folder (default: the run folder of the checkpoint)")
    ap.add_argument("--workers", type=int, default=1, help="spawned worker processes (1 torch thread each)")
    ap.add_argument("--num-envs", type=int, default=8, help="envs stepped together in a worker")
    ap.add_argument("--chunk", type=int, default=32, help="episodes per work unit (results depend on it, not on --workers)")
    ap.add_argument("--seed", type=int, default=0, help="seeds action sampling and the bootstrap")
    ap.add_argument("--greedy", action="store_true", help="argmax actions instead of sampling")
    ap.add_argument("--device", default="cpu", help="where the policy runs: cpu (default) | cuda | cuda:N | auto")
    ap.add_argument("--episodes", type=int, default=0, help="only the first N episodes of each split (0: all)")
    ap.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples for the 95%% CIs of SPL and the other means (SR: Wilson score interval)")
    ap.add_argument("--viz", type=int, default=0, metavar="K", help="top-down PNGs of the first K episodes per split")
    ap.add_argument("--video", type=int, default=0, metavar="K",
                    help="a video of each of the first K episodes per split: depth, map with the path so far, "
                         "goal vector, action (eval/video/)")
    ap.add_argument("--video-format", default="mp4", choices=("mp4", "gif"),
                    help="mp4 (default; codec mp4v: VLC, mpv, QuickTime) or gif (plays anywhere, larger)")
    ap.add_argument("--paths", action="store_true",
                    help="also save every episode's path (x, z in cm) beside its result: eval/{ckpt}-{split}.paths.jsonl.gz")
    ap.add_argument("--scene-dir", help="folder that relative scene paths resolve against")
    ap.add_argument("--poll", type=float, default=2.0, help="--watch: seconds between folder scans")
    ap.add_argument("--exit-when-idle", type=float, default=None, metavar="S",
                    help="--watch: stop after S seconds without a new checkpoint (default: watch forever)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--wandb", metavar="PROJECT",
                    help="also log the curves (per checkpoint and split) to this Weights & Biases project")
    ap.add_argument("--wandb-mode", default="auto", choices=wandb_log.MODES,  # (Parser: --wandb_mode too)
                    help="auto (default): $WANDB_MODE, else online; offline writes files only")
    ap.add_argument("--connect", metavar="ENDPOINT", help="--watch: the learner's zenoh router (tcp/HOST:PORT; default $NAVFLEET_CONNECT)")
    ap.add_argument("--zenoh-config", metavar="FILE", help="--watch: a zenoh json5 client config (its settings win; default $NAVFLEET_ZENOH_CONFIG)")
    ap.add_argument("--run", help="the run id of the learner's keys nav/<run>/... (with --connect / --zenoh-config; default $NAVFLEET_RUN)")
    add_dataclass_args(ap, EnvConfig, prefix="env.")
    add_dataclass_args(ap, PolicyConfig, prefix="policy.")
    return ap


WHAT = "one of the arguments --checkpoint --watch --expert is required"


def from_config(a, given: set[str]) -> None:
    """The settings nav-eval takes from the run's config file (a.config) where no flag gave them (see the module
    docstring); EvalError for a bad file (one line)."""

    try:
        rf = load_run_config(a.config)
    except ValueError as e:
        raise EvalError(str(e)) from None
    cfg, svc = rf.train, rf.service
    values = {"dataset": ("service.eval_data", svc.eval_data) if svc.eval_data else ("dataset", cfg.dataset),
              "seed": ("seed", cfg.seed), "scene_dir": ("scene_dir", cfg.scene_dir),
              "no_progress": ("progress", not cfg.progress), "wandb": ("wandb", cfg.wandb),
              "wandb_mode": ("wandb_mode", cfg.wandb_mode)}
    if not {"checkpoint", "expert"} & given:  # watching the run: its folder, run id and router
        values.update(watch=("service.out", svc.out), run=("service.run", svc.run), connect=rf.router())
    rf.take(a, given, values)


def parse_splits(values: list[str]) -> list[str]:
    names = [s.strip() for v in values for s in v.split(",") if s.strip()]
    out = []
    for s in names:
        if s == "all":
            out += [x for x in EVAL_SPLITS if x not in out]
        elif s not in EVAL_SPLITS:
            raise EvalError(f"unknown split {s!r}: use {', '.join(EVAL_SPLITS)} or all")
        elif s not in out:
            out.append(s)
    return out


def load_splits(dataset: str | Path, splits: list[str], limit: int = 0) -> dict:
    from nav_common.data.dataset import read_split, split_path

    root = Path(dataset)
    if not root.is_dir():
        raise EvalError(f"dataset {root}: no such folder (build one with nav-dataset build --out {root})")
    have = [s for s in EVAL_SPLITS if split_path(root, s).is_file()]
    out = {}
    for s in splits:
        if not split_path(root, s).is_file():
            raise EvalError(f"dataset {root} has no split {s!r} (it has: {', '.join(have) or 'none'})")
        eps = read_split(root, s)
        if not eps:
            raise EvalError(f"dataset {root}: split {s!r} has no episodes")
        out[s] = eps[:limit] if limit > 0 else eps
    return out


def _flags(args, prefix: str) -> dict:
    """The --prefix.* flags actually typed, as a nested dict (argparse leaves the others out)."""
    out: dict = {}
    for dest, v in vars(args).items():
        if dest.startswith(prefix):
            if isinstance(v, list) and len(v) == 1 and isinstance(v[0], str):
                v = v[0]  # one token "64,64": coerce() reads it
            *sections, leaf = dest[len(prefix):].split(".")
            node = out
            for s in sections:
                node = node.setdefault(s, {})
            node[leaf] = v
    return out


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


class Evaluator:
    """Everything one nav-eval invocation shares: splits, settings, outputs. `evaluate(path)` does one checkpoint
    (or the expert with path None) on every split; `on_line` sees every eval.jsonl record (the zenoh publisher
    hooks in there)."""

    def __init__(self, args, splits: dict, on_line=None):
        from rich.console import Console

        self.a, self.splits, self.on_line = args, splits, on_line
        from nav_common.evaluation.output import TensorBoardCurves

        self.curves, self.wandb = TensorBoardCurves(), None
        self.env_flags, self.policy_flags = _flags(args, "env."), _flags(args, "policy.")
        width = max(130, int(os.environ.get("COLUMNS", "0") or 0))
        self.console = Console(stderr=True, width=width)  # progress and notes; the table goes to stdout
        self.out_console = Console(width=width)
        self.lines: list[dict] = []
        self.settings = {"dataset": str(Path(args.dataset).resolve()), "splits": list(splits),
                         "episodes": args.episodes, "seed": args.seed, "greedy": args.greedy,
                         "num_envs": args.num_envs, "chunk": args.chunk, "bootstrap": args.bootstrap,
                         "env": self.env_flags, "policy": self.policy_flags}
        self.tag = hashlib.sha256(json.dumps(self.settings, sort_keys=True).encode()).hexdigest()[:8]
        if args.wandb:  # files under $WANDB_DIR, else the output folder
            from nav_common.wandb_log import WandbRun

            self.wandb = WandbRun(args.wandb, args.wandb_mode, {"nav_eval": self.settings},
                                  args.out or args.watch or None, job_type="eval")

    def close(self) -> None:
        self.curves.close()
        if self.wandb is not None:
            self.wandb.close()

    def env_config(self, base: dict):
        from nav_common.config import from_dict
        from nav_common.sim.env import EnvConfig

        try:
            return from_dict(EnvConfig, _merge(base, self.env_flags))
        except ValueError as e:
            raise EvalError(f"env config: {e}") from None

    def evaluate(self, path: Path | None, out_dir: Path) -> list[dict]:
        from nav_common.agent.checkpoint import load_checkpoint, policy_from_checkpoint
        from nav_common.agent.path_record import write_eval_paths
        from nav_common.evaluation import output
        from nav_common.evaluation.runner import ActorSpec
        from nav_common.evaluation.stats import aggregate
        from nav_common.sim.scenes import SceneLibrary

        a = self.a
        if path is None:
            env_cfg, spec, name = self.env_config({}), ActorSpec("expert"), "expert"
            header = {"checkpoint": "expert", "step": 0, "env_steps": 0, "algo": "expert"}
        else:
            ckpt = load_checkpoint(path)
            env_cfg = self.env_config(ckpt.env_config)
            policy_from_checkpoint(ckpt, camera=env_cfg.camera, policy=self.policy_flags)  # checks, one line
            spec, name = ActorSpec("checkpoint", str(Path(path).resolve()), a.greedy, a.seed,
                                   a.device), Path(path).stem  # --device
            header = {"checkpoint": str(Path(path).resolve()), "step": ckpt.update, "env_steps": ckpt.env_steps, "algo": ckpt.algo}
        header.update(tag=self.tag, settings=self.settings)
        lines = []
        for split, eps in self.splits.items():
            t0 = time.perf_counter()
            rows = self._run(spec, eps, env_cfg, f"{name} {split}")
            agg = aggregate(rows, a.seed, a.bootstrap)
            agg["wall_s"] = round(time.perf_counter() - t0, 3)
            res = output.write_result(out_dir, name, split, header, rows, agg)
            if a.paths:
                write_eval_paths(res, rows)
            line = output.jsonl_line(header, split, agg, res)
            if output.append_jsonl(out_dir / "eval.jsonl", line):
                self.curves.add(out_dir, line)
                if self.wandb is not None:
                    self.wandb.log(line.get("env_steps") or line["step"],
                                   {m: line[m] for m in output.SUMMARY_METRICS}, f"eval/{split}")
            if a.viz:
                output.draw_rows([r for r in rows if r["index"] < a.viz], eps, SceneLibrary(a.scene_dir),
                                 out_dir / "eval" / "viz" / name, split)  # (--paths records every row's path)
            if a.video:
                self._videos(spec, eps, env_cfg, out_dir / "eval" / "video" / name, split)
            if self.on_line is not None:
                self.on_line(line)
            self.console.print(f"{name} {split}: success {agg['success']:.3f} spl {agg['spl']:.3f} "
                               f"({agg['episodes']} episodes, {agg['wall_s']:.1f} s)")
            lines.append(line)
        self.lines += lines
        return lines

    def _videos(self, spec, eps, env_cfg, folder: Path, split: str) -> None:
        from nav_common.evaluation.runner import _make_actor
        from nav_common.evaluation.video import episode_video
        from nav_common.sim.scenes import SceneLibrary

        actor, scenes = _make_actor(spec), SceneLibrary(self.a.scene_dir)
        for i in range(min(self.a.video, len(eps))):
            path, _ = episode_video(actor, eps[i], i, scenes, env_cfg, folder / f"{split}-{i:04d}.{self.a.video_format}")
            self.console.print(f"video {path}")

    def _run(self, spec, eps, env_cfg, label: str) -> list[dict]:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from nav_common.evaluation.runner import evaluate_episodes

        a = self.a
        kw = dict(scene_dir=a.scene_dir, dataset=a.dataset, workers=a.workers, num_envs=a.num_envs, chunk=a.chunk,
                  record=set(range(len(eps) if a.paths else a.viz)))
        if a.no_progress:
            return evaluate_episodes(spec, eps, env_cfg, **kw)
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      console=self.console) as prog:
            task = prog.add_task(label, total=len(eps))
            return evaluate_episodes(spec, eps, env_cfg, progress=lambda n: prog.advance(task, n), **kw)


def run(argv: list[str] | None = None, announcements=None, on_line=None, stop=None) -> int:
    """The CLI as a function. `announcements`: a queue of (update, path) items for --watch (the zenoh subscriber
    feeds it); `on_line`: called with every eval.jsonl record; `stop`: a threading.Event ending --watch."""
    argv = sys.argv[1:] if argv is None else list(argv)
    p = parser()
    a = p.parse_args(argv)
    if a.config:
        from_config(a, typed(p, argv))
    if not a.dataset:
        raise EvalError(f"the following arguments are required: --dataset (or --config FILE giving one) "
                        f"(see {p.prog} --help)")
    if not (a.checkpoint or a.watch or a.expert):
        raise EvalError(f"{WHAT} (or --config FILE: --watch its run folder) (see {p.prog} --help)")
    if a.watch:  # launch files pass these by environment (nav_common.cli.env); a flag wins
        from nav_common.cli import env as envvars
        a.connect = a.connect or envvars.env(envvars.CONNECT)
        a.zenoh_config = a.zenoh_config or envvars.env(envvars.ZENOH_CONFIG)
        run_flag = a.run
        a.run = a.run or envvars.env(envvars.RUN)
    connected = bool(a.connect or a.zenoh_config)
    if a.watch and not connected and not run_flag:
        a.run = None  # NAVFLEET_RUN alone (a job that exports it to every step): nothing to connect to, so unused
    if connected and not a.watch:
        raise EvalError("--connect / --zenoh-config work with --watch RUN only")
    if connected and not a.run:
        raise EvalError("--connect / --zenoh-config need --run ID (the learner's --service.run)")
    if a.run and not connected:
        raise EvalError("--run needs --connect ENDPOINT or --zenoh-config FILE")
    try:  # a --device torch cannot use is one line, before any worker starts
        from nav_common import wandb_log
        from nav_common.agent.device import resolve
        resolve(a.device)
        wandb_log.check(a.wandb, a.wandb_mode, "--wandb")
    except ValueError as e:
        raise EvalError(str(e)) from None
    splits = load_splits(a.dataset, parse_splits(a.split), a.episodes)
    link = None
    if connected:
        if not Path(a.watch).is_dir():
            raise EvalError(f"--watch {a.watch}: no such run folder")
        from nav_common.evaluation.link import EvalLink
        from nav_common.transport.bus import BusError

        try:
            link = EvalLink(a.run, a.watch, a.connect, a.zenoh_config)
        except (BusError, ValueError) as e:
            raise EvalError(str(e)) from None
        announcements = announcements if announcements is not None else link.announcements
        user_line = on_line

        def on_line(line, user_line=user_line):
            link.publish(line)
            if user_line:
                user_line(line)
    try:
        return _run(a, splits, announcements, on_line, stop)
    finally:
        if link is not None:
            link.close()


def _run(a, splits, announcements, on_line, stop) -> int:
    import signal
    import threading

    from nav_common.evaluation import output
    from nav_common.evaluation.watch import watch

    ev = Evaluator(a, splits, on_line)
    if a.expert:
        if not a.out:
            raise EvalError("--expert needs --out DIR (there is no run folder to write into)")
        ev.evaluate(None, Path(a.out))
    elif a.checkpoint:
        p = Path(a.checkpoint)
        out = Path(a.out) if a.out else (p.parent.parent if p.parent.name == "checkpoints" else p.parent)
        ev.evaluate(p, out)
    else:
        run_dir = Path(a.watch)
        if not run_dir.is_dir():
            raise EvalError(f"--watch {run_dir}: no such run folder")
        out = Path(a.out) if a.out else run_dir
        old = None
        if stop is None and threading.current_thread() is threading.main_thread():
            stop = threading.Event()  # SIGTERM (nav-train's stop): finish the checkpoint at hand, then end
            old = signal.signal(signal.SIGTERM, lambda *_: stop.set())
        ev.console.print(f"watching {run_dir / 'checkpoints'} (state eval/state-{ev.tag}.json)")
        try:
            watch(run_dir, lambda step, path: ev.evaluate(path, out), state_path=out / "eval" / f"state-{ev.tag}.json",
                  announcements=announcements, poll_s=a.poll, stop=stop, idle_exit_s=a.exit_when_idle,
                  report=lambda msg: print(f"nav-eval: {msg}", file=sys.stderr), settings=ev.settings)
        finally:
            if old is not None:
                signal.signal(signal.SIGTERM, old)
    ev.close()
    if ev.lines:
        output.table(ev.lines, ev.out_console)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_cli(run, argv, prog="nav-eval")


if __name__ == "__main__":
    sys.exit(main())
