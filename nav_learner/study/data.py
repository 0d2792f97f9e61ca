"""The study's dataset (built once) and the per-arm views of it that nav-train and nav-eval read.

DIR/data is a `nav-dataset build`-style folder made by the same code (nav_common.data.splits.build_splits:
habitat layout, the paper's splits, a goal-field store), on procedural scenes of the preset's size and with its
geodesic cap - knobs `nav-dataset build` does not expose. DIR/data/study-data.json records the definition; a
folder built for another definition is refused.

A view (DIR/views/<name>) is a dataset folder whose train split is what an arm trains on and whose seen_pairs /
unseen_pairs hold only the pairs of the arm's training scenes (the 1-scene arms are evaluated on the pairs of
their one scene, as in the paper's ablation); unseen_scenes is the full split, fields/ a symlink to the store.
Views are cheap (json.gz files) and rewritten on every start from DIR/data, so they can never go stale.

`nav-study --dataset D` uses any built folder instead of DIR/data (`use_dataset`: procedural with another
scene-set seed, scene files, habitat's episode files through --split-from); scene ids relative to the build's
--scene-dir are written into the views as absolute paths (nav-train / nav-eval get no scene dir), and the field
store finds their fields by file stem (nav_common.data.fields.FieldStore).
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from nav_common.data.dataset import read_split, split_path, write_split
from nav_common.data.fields import FIELDS_DIR, check_scene_files
from nav_common.data.splits import SplitSizes, build_splits
from nav_common.sim.episode import Episode, EpisodeRules
from nav_common.sim.procgen import default_scene_set
from nav_learner.study.config import StudyConfig
from nav_common.errors import DatasetError
from nav_common.sim.scenes import file_scene_options, resolve_scene_file

MANIFEST = "study-data.json"
EVAL_SPLITS = ("seen_pairs", "unseen_pairs", "unseen_scenes")
ALL_SPLITS = ("train", "train_aug", *EVAL_SPLITS)
AUG_PREFIX = "aug-"  # train_aug episode ids are renamed in views: the learner keys BC demos by episode id


def build_dataset(cfg: StudyConfig, log=print, train_family: str = "apartment", val_family: str = "apartment") -> Path:
    """DIR/data, built unless a folder of the same definition is already there. `train_family` / `val_family`:
    the procedural generator family of each split (nav-study --train-family/--val-family)."""
    data = Path(cfg.out) / "data"
    manifest, want = data / MANIFEST, cfg.dataset_definition()
    families = {"train": train_family, "val": val_family}
    if families != {"train": "apartment", "val": "apartment"}:  # older study folders keep their definition
        want = {**want, "families": families}
    if manifest.exists():
        got = json.loads(manifest.read_text())
        if got != want:
            diff = sorted(k for k in want if got.get(k) != want[k])
            raise ValueError(f"{data} was built for another dataset ({', '.join(diff)} differ): use another --out "
                             "or the same dataset settings")
        if all(split_path(data, s).is_file() for s in ALL_SPLITS):
            return data
    scene_set = default_scene_set(cfg.scene_set_seed, cfg.num_train_scenes, cfg.num_val_scenes, size=cfg.scene_size,
                                  train_style=train_family, val_style=val_family)
    sizes = SplitSizes(train=cfg.train, seen_pairs=cfg.seen_pairs, unseen_pairs=cfg.unseen_pairs,
                       train_aug=cfg.train_aug, unseen_scenes=cfg.unseen_scenes,
                       num_train_scenes=cfg.num_train_scenes, num_val_scenes=cfg.num_val_scenes)
    log(f"building the study dataset in {data}: {cfg.num_train_scenes} training scenes x {cfg.train} pairs, "
        f"{cfg.unseen_scenes} pairs over {cfg.num_val_scenes} unseen scenes, geodesic 1-{cfg.max_geodesic:g} m")
    data.mkdir(parents=True, exist_ok=True)
    splits = build_splits(scene_set, sizes, cfg.data_seed, EpisodeRules(max_geodesic=cfg.max_geodesic),
                          workers=min(2, os.cpu_count() or 1), fields_dir=data)
    for s in ALL_SPLITS:
        write_split(data, s, splits[s])
    manifest.write_text(json.dumps(want, indent=2, sort_keys=True) + "\n")
    return data


def use_dataset(path: str | Path) -> Path:
    """A `nav-dataset build` folder as the study's data: every split the arms read present, training and unseen
    scenes non-empty, its scene files unchanged (DatasetError, one line, otherwise)."""

    data = Path(path)
    if not (data / "dataset.json").is_file():
        raise DatasetError(f"--dataset {data}: not a nav-dataset build folder (no dataset.json); make one with "
                           "nav-dataset build --out DIR")
    missing = [s for s in ALL_SPLITS if not split_path(data, s).is_file()]
    if missing:
        raise DatasetError(f"--dataset {data}: split {missing[0]} is missing; rebuild it with nav-dataset build")
    for s in ("train", "seen_pairs", "unseen_scenes"):
        if not read_split(data, s):
            raise DatasetError(f"--dataset {data}: split {s} is empty; the study evaluates on it: rebuild with "
                               f"--{'unseen-scenes' if s == 'unseen_scenes' else s.split('_')[0]} > 0")
    check_scene_files(data)
    return data


def _absolute_ids(data: Path):
    """Episode -> episode with a scene id that resolves without a scene dir (identity for most datasets)."""
    try:
        manifest = json.loads((data / "dataset.json").read_text())
    except (OSError, ValueError):
        return lambda e: e
    scene_dir = manifest.get("scene_dir")
    if not scene_dir:
        return lambda e: e

    memo: dict[str, str] = {}

    def fix(e: Episode) -> Episode:
        sid = e.scene_id
        if sid not in memo:
            path, sep, query = sid.partition("?")
            memo[sid] = sid if sid.startswith("proc://") or Path(path).is_absolute() else (
                str(resolve_scene_file(sid, scene_dir).resolve()) + sep + query)
            file_scene_options(memo[sid])  # the options survive the rewrite
        return dataclasses.replace(e, scene_id=memo[sid])

    return fix


def train_scenes(data: Path) -> list[str]:
    """The training scenes in dataset order (the first is the 1-scene arms' scene)."""
    seen: dict[str, None] = {}
    for e in read_split(data, "train"):
        seen.setdefault(e.scene_id, None)
    return list(seen)


def make_view(data: Path, root: Path, name: str, num_scenes: int | None, aug: bool) -> Path:
    """DIR/views/<name>: train (+ train_aug, renamed) of the first `num_scenes` training scenes (None: all),
    seen/unseen pairs of those scenes, unseen_scenes as is, the field store linked."""
    view = root / name
    scenes = set(train_scenes(data)[:num_scenes] if num_scenes else train_scenes(data))
    fix = _absolute_ids(data)
    keep = lambda eps: [fix(e) for e in eps if e.scene_id in scenes]  # noqa: E731
    train = keep(read_split(data, "train"))
    if aug:
        train += [dataclasses.replace(e, episode_id=AUG_PREFIX + e.episode_id) for e in keep(read_split(data, "train_aug"))]
    write_split(view, "train", train)
    for s in ("seen_pairs", "unseen_pairs"):
        write_split(view, s, keep(read_split(data, s)))
    write_split(view, "unseen_scenes", [fix(e) for e in read_split(data, "unseen_scenes")])
    link = view / FIELDS_DIR
    if not link.exists() and (data / FIELDS_DIR).is_dir():
        os.symlink(os.path.relpath((data / FIELDS_DIR).resolve(), view.resolve()), link)
    return view


def episode_keys(view: Path, split: str) -> list[str]:
    """'scene|episode_id' per row index of a view's split: how eval rows of different views are paired."""
    return [f"{e.scene_id}|{e.episode_id}" for e in read_split(view, split)]


def episodes_of(view: Path, split: str) -> list[Episode]:
    return read_split(view, split)
