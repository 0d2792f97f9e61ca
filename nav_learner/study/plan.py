"""Which dataset each seed uses, its views, and the expert's evaluation on it.

With `vary_data_seed`, training seed k draws its own pairs (data seed data_seed + k) on the same scene set, for
every arm alike: the arms of one seed stay paired episode by episode, the seed-level interval covers pair sampling
as well as training, and the scenes (what claim 5 is about) are the same in every seed. Seed k's dataset is
DIR/data when its data seed is the configured one (k = 0, or vary_data_seed off), else DIR/data-seed<k>/data;
its views sit beside it (views/).
"""
from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

from nav_learner.study import data as study_data
from nav_learner.study.arms import ARMS, VIEWS
from nav_learner.study.config import StudyConfig
from nav_learner.study.data import EVAL_SPLITS
from nav_common.data.dataset import read_split, write_split

DEV_VIEW = "dev"


def seed_config(cfg: StudyConfig, seed: int) -> StudyConfig:
    """The config whose `out` / `data_seed` build seed `seed`'s dataset (the study's own for the base seed)."""
    if not cfg.vary_data_seed or seed == 0:
        return cfg
    return dataclasses.replace(cfg, out=str(Path(cfg.out) / f"data-seed{seed}"), data_seed=cfg.data_seed + seed)


def study_dataset(cfg: StudyConfig, log=print) -> Path:
    """The study's data: the given --dataset folder (checked), else DIR/data built from the config."""
    if cfg.dataset:
        return study_data.use_dataset(cfg.dataset)
    return study_data.build_dataset(cfg, log=log, train_family=cfg.train_family, val_family=cfg.val_family)


def seed_views(cfg: StudyConfig, seed: int, arms, log=print) -> dict[str, Path]:
    """{view name: folder} for the arms, built (data once, views each start) for seed `seed`."""
    sc = seed_config(cfg, seed)
    data = study_dataset(sc, log)
    root = Path(sc.out) / "views"
    return {v: study_data.make_view(data, root, v, *VIEWS[v]) for v in {ARMS[a].view for a in arms}}


def built_views(cfg: StudyConfig, seed: int) -> tuple[dict[str, Path], Path] | None:
    """({view name: folder}, data folder) as an earlier run left them for seed `seed` (nothing is built or
    rewritten: a run may be reading them); None when that seed has no dataset yet."""
    sc = seed_config(cfg, seed)
    data = Path(cfg.dataset) if cfg.dataset else Path(sc.out) / "data"
    root = Path(sc.out) / "views"
    if not data.is_dir() or not root.is_dir():
        return None
    return {v.name: v for v in root.iterdir() if v.is_dir()}, data


def expert_eval(cfg: StudyConfig, seed: int, view: Path, log_file: Path, env) -> dict[str, str]:
    """The shortest-path expert on the `all` view's splits (claim 4's margin); {split: result file}. Run once."""
    out = Path(seed_config(cfg, seed).out) / "expert"
    files = {s: out / "eval" / f"expert-{s}.json" for s in EVAL_SPLITS}
    missing = [s for s, f in files.items() if not f.is_file()]
    if missing:
        argv = [sys.executable, "-m", "nav_common.evaluation.cli", "--dataset", str(view), "--expert", "--out",
                str(out), "--seed", str(seed), "--workers", str(cfg.eval_workers), "--no-progress",
                "--env.max_steps", str(cfg.max_steps), "--env.camera.width", str(cfg.camera), "--env.camera.height",
                str(cfg.camera), *[f for s in missing for f in ("--split", s)]]
        log_file.parent.mkdir(parents=True, exist_ok=True)
        with open(log_file, "ab") as f:
            r = subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        if r.returncode != 0:
            raise RuntimeError(f"the expert's evaluation exited with code {r.returncode} (see {log_file})")
    return {s: str(f) for s, f in files.items()}


def dev_view(cfg: StudyConfig, log=print) -> Path:
    """DIR/views/dev: train as the `all` view; every eval split holds the dev pairs: the first dev_pairs train_aug
    pairs of each training scene, disjoint from every split a verdict reads (only bc_aug trains on train_aug, and
    no tuning run is bc_aug). The tuning runs evaluate its unseen_pairs only."""

    data = study_dataset(cfg, log)
    view = study_data.make_view(data, Path(cfg.out) / "views", DEV_VIEW, None, False)
    per: dict[str, list] = {}
    for e in read_split(data, "train_aug"):
        per.setdefault(e.scene_id, []).append(e)
    dev = [e for eps in per.values() for e in eps[:cfg.dev_pairs]]
    if not dev:
        raise ValueError("--tune needs --train_aug >= 1 and --dev_pairs >= 1 (the dev split comes from train_aug)")
    for split in EVAL_SPLITS:  # no verdict split stays in the dev view
        write_split(view, split, dev)
    return view
