"""nav-learner, the command: parse the flags, load the training episodes, run one Learner or --ranks R of them.

Here rather than in nav_learner.learner so that learner <- ranks <- this has no import circle.
"""
from __future__ import annotations

import os
import signal

# As nav_learner.learner does, before anything loads torch (its OpenMP): parse_args' device check does now.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from nav_learner.service_config import parse_args  # noqa: E402  (the flags' dataclasses: --help loads no torch)


def main(argv: list[str] | None = None) -> int:
    from nav_common.cli.errors import run_cli

    return run_cli(_main, argv, prog="nav-learner")


def _main(argv: list[str] | None = None) -> int:
    """nav-learner --algo ppo|bc [--run ID] [--endpoint tcp/127.0.0.1:7447 | --connect ...] [--out DIR] ..."""
    try:
        cfg, svc = parse_args(argv)  # --help ends here, before the imports below load torch, zenoh and trimesh
        from nav_common.sim.scenes import SceneLibrary
        from nav_learner.episodes import sample_episodes
        from nav_learner.learner import Learner

        if svc.ranks != 1:  # data-parallel learners (DD-PPO): nav_learner.ranks spawns and runs them
            from nav_learner.ranks import check, run_ranks
            check(cfg, svc)
            return run_ranks(list(argv or []), svc.ranks)
        scenes = SceneLibrary(cfg.scene_dir)
        if cfg.episode_file:
            from nav_common.data.dataset import read_episodes_file
            episodes = read_episodes_file(cfg.episode_file)
        else:
            episodes = sample_episodes(scenes, cfg.scenes, cfg.episodes_per_scene, cfg.seed, cfg.rules, "train")
        learner = Learner(cfg, svc, episodes)
    except (ValueError, RuntimeError, OSError) as e:  # bad config, files or router: one line, exit 2
        from nav_common.cli.errors import UsageError

        raise UsageError(str(e)) from None

    def on_signal(signum, frame):
        learner.stopping = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    learner.run()
    return 1 if learner.failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
