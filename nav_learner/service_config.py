"""nav-learner's one config (LearnerConfig: the TrainConfig fields plus a `service` section, the --service.*
flags) and its command line.

One file holds a whole run: `nav-learner --config run.toml` reads the TrainConfig keys at the top level and the
service keys under `[service]`; the run folder's saved config.json ({"train": ..., "service": ...}) is read too,
so a run's config can be handed on as it was saved. Flags override the file.
"""
from __future__ import annotations

from nav_common.run_config import (RUN_CONFIG, LearnerConfig, ServiceConfig, TrainConfig, file_dict,  # noqa: F401
                                   save_config)
from nav_common.transport import keys
from nav_common.cli.flags import Parser, add_alias, canonical_argv
from nav_common.config import add_dataclass_args, config_from_args
from nav_learner.resume import resolve_resume, split_resume_auto
from nav_common.cli import env as envvars


def child_argv(config, svc: ServiceConfig) -> list[str]:
    """A learner child's command line: the resolved config file, plus the resume decision already made on the
    same folder (the file's `resume: false` cannot say that starting fresh over checkpoints was meant)."""
    return ["--config", str(config), "--service.resume" if svc.resume else "--no-service.resume"]


def parser():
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

    p = parser()
    argv, resume_auto = split_resume_auto(canonical_argv(p, list(argv or [])))  # one spelling for resume's look
    args = p.parse_args(argv)
    file = file_dict(args.config) if args.config else {}
    cfg, svc = config_from_args(LearnerConfig, args, file=file).split()
    cfg.check()
    # Launch files pass these by environment; a flag or the config file wins (nav-train's children inherit
    # its environment, and their run id is in the file). NAVFLEET_CONNECT is not read here: a job that exports
    # it to every step must not turn the learner into a client of its own actors' router address.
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
