"""nav-learner's one config (LearnerConfig: the TrainConfig fields plus a `service` section, the --service.*
flags) and its command line.

One file holds a whole run: `nav-learner --config run.toml` reads the TrainConfig keys at the top level and the
service keys under `[service]`; the run folder's saved config.json ({"train": ..., "service": ...}) is read too,
so a run's config can be handed on as it was saved. Flags override the file.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from nav_common.transport import keys
from nav_learner.train_config import TrainConfig


@dataclass
class ServiceConfig:
    run: str = "navfleet"  # run id: the key prefix nav/<run>/...
    endpoint: str = "tcp/127.0.0.1:7447"  # the router listens here
    connect: str | None = None  # join an existing router (client mode) instead of hosting one
    zenoh_config: str | None = None  # zenoh json5 file (its settings win)
    user: str | None = None  # usr/pwd authentication of this session
    password: str | None = None
    users_file: str | None = None  # router: user:password lines the clients must match
    out: str = "runs/navfleet"  # checkpoints/, log.jsonl, tb/
    resume: bool = False  # continue from the latest checkpoint in <out>/checkpoints ("auto": only if there is one;
    #   starting fresh over checkpoints needs --no-service.resume: nav_learner/resume.py)
    keep_checkpoints: int = 0  # keep the newest N checkpoints and every one nav-eval has not evaluated (0 = all)
    preempt_frac: float = 0.6  # DD-PPO: preempt stragglers once this share of workers delivered
    min_steps_frac: float = 0.25  # ... and they have done this share of T
    checkpoint_every: int = 10  # updates (PPO) / epochs (BC)
    minutes: float = 0.0  # stop after this wall time (0 = no limit)
    min_workers: int = 1  # a version starts once this many actors are live
    start_workers: int = 0  # the first version also waits (<= 120 s) for this many, so all start together
    worker_wait_s: float = 60.0  # fewer live actors than needed this long: say so (log, dashboard), keep waiting
    stop_actors: bool = True  # tell the actors to exit at the end
    policy_lag: int = 1  # 1 (default; a deviation from DD-PPO; bench/e2e.py: 1.23x lag 0's steps/s idle): actors
    #   collect with weights k while the learner updates on version k - 1's rollouts (Sample Factory's APPO style
    #   without V-trace): PPO's ratio and clip are taken against the behaviour policy k - 1, and GAE uses its
    #   values and bootstrap value, as collected. 0: DD-PPO's synchronous loop (update k trains on version k's
    #   rollouts; actors idle during the update)
    barrier_timeout_s: float = 0.0  # stop waiting for a live worker's chunk after this long (a lost chunk, a hung
    #   or silent worker the lease does not catch); 0 = auto: 10 s + 3x the median rollout time of recent chunks
    #   (an incarnation's first version: 60 s); < 0 = never (wait for the lease)
    eval_data: str | None = None  # dataset folder (habitat layout) with the held-out eval splits
    eval_splits: list[str] = field(default_factory=lambda: ["unseen_pairs"])  # splits of eval_data to evaluate
    eval_every: int = 0  # evaluate every k updates and at the end (0 = never); actions sampled unless
    #                      --eval.deterministic, seed --eval.seed, --eval.num_envs envs
    eval_episodes: int = 0  # the first n episodes of each split (0 = all)
    nan_limit: int = 3  # an update with a non-finite loss or weights is undone and counted; this many in a row
    #   stop the run (one line, exit 1); 0 = never stop
    ranks: int = 1  # data-parallel learner processes, each a shard of the actors (nav_learner.ranks)


@dataclass
class LearnerConfig(TrainConfig):
    """The learner process's whole config: parsed and checked as one, then split (`split()`) into the
    TrainConfig that checkpoints record and the ServiceConfig of this process."""
    service: ServiceConfig = field(default_factory=ServiceConfig)

    def split(self) -> tuple[TrainConfig, ServiceConfig]:
        train = {f.name: getattr(self, f.name) for f in dataclasses.fields(TrainConfig)}
        return TrainConfig(**train), self.service


def file_dict(path) -> dict:
    """A learner config file as LearnerConfig's dict: the saved {"train": ..., "service": ...} shape is
    flattened; anything else is read as is (TrainConfig keys plus a `service` table)."""
    from nav_common.config import load_file

    d = load_file(path)
    if not isinstance(d, dict):
        raise ValueError(f"config file {path}: the top level must be a table/object")
    if "train" in d and isinstance(d["train"], dict) and set(d) <= {"train", "service"}:
        return {**d["train"], "service": d.get("service", {})}
    return d


RUN_CONFIG = "run_config.json"  # nav-train's hand-over to its learner child


def save_config(path, cfg: TrainConfig, svc: ServiceConfig):
    """The configs as one file in the shape --config reads back exactly ({"train": ..., "service": ...}: the
    run folder's config.json, nav-train's run_config.json); returns `path`."""
    import json

    from nav_common.config import to_dict
    from nav_common.files import atomic_write

    # atomic: nav-eval, a resume and the children read it while a run may be writing it
    atomic_write(path, (json.dumps({"train": to_dict(cfg), "service": to_dict(svc)}, indent=2) + "\n").encode())
    return path


def child_argv(config, svc: ServiceConfig) -> list[str]:
    """A learner child's command line: the resolved config file, plus the resume decision already made on the
    same folder (the file's `resume: false` cannot say that starting fresh over checkpoints was meant)."""
    return ["--config", str(config), "--service.resume" if svc.resume else "--no-service.resume"]


def parser():
    from nav_common.cli.flags import Parser, add_alias
    from nav_common.config import add_dataclass_args

    p = Parser(prog="nav-learner", description="The distributed learner (hosts the zenoh router).")
    p.add_argument("--config", help="JSON or TOML file of the whole run: TrainConfig keys, a `service` table (or a "
                                    "run's saved config.json); flags override it")
    add_dataclass_args(p, LearnerConfig)
    # The names the other commands use for the same settings (nav-train, nav-actor, nav-eval), not in --help.
    for alias, flag in (("--ranks", "--service.ranks"), ("--run", "--service.run"),
                        ("--zenoh-config", "--service.zenoh_config"), ("--checkpoint-every", "--service.checkpoint_every"),
                        ("--keep-checkpoints", "--service.keep_checkpoints")):
        add_alias(p, alias, flag)
    return p


def parse_args(argv: list[str]) -> tuple[TrainConfig, ServiceConfig]:
    """The learner's configs from its command line; ValueError (one line) for any bad value or combination."""
    from nav_common.config import config_from_args

    from nav_learner.resume import resolve_resume, split_resume_auto

    from nav_common.cli.flags import canonical_argv

    p = parser()
    argv, resume_auto = split_resume_auto(canonical_argv(p, list(argv or [])))  # one spelling for resume's look
    args = p.parse_args(argv)
    file = file_dict(args.config) if args.config else {}
    cfg, svc = config_from_args(LearnerConfig, args, file=file).split()
    cfg.check()
    # Launch files pass these by environment; a flag or the config file wins (nav-train's children inherit
    # its environment, and their run id is in the file). NAVFLEET_CONNECT is not read here: a job that exports
    # it to every step must not turn the learner into a client of its own actors' router address.
    from nav_common.cli import env as envvars
    in_file = file.get("service", {}) if isinstance(file.get("service"), dict) else {}
    for flag, var in (("zenoh_config", envvars.ZENOH_CONFIG), ("run", envvars.RUN)):
        if envvars.env(var) and f"service.{flag}" not in vars(args) and flag not in in_file:
            setattr(svc, flag, envvars.env(var))
    keys.check_id(svc.run, "--service.run")
    if svc.eval_every < 0 or svc.eval_episodes < 0:
        raise ValueError("--service.eval_every and --service.eval_episodes must be >= 0")
    if svc.policy_lag not in (0, 1):
        raise ValueError(f"--service.policy_lag must be 0 or 1, got {svc.policy_lag}")
    if svc.eval_every and not svc.eval_data:
        raise ValueError("--service.eval_every needs --service.eval_data (a dataset folder with the eval splits)")
    if svc.keep_checkpoints < 0:
        raise ValueError(f"--service.keep_checkpoints must be >= 0, got {svc.keep_checkpoints}")
    resolve_resume(svc, argv, resume_auto)
    return cfg, svc
