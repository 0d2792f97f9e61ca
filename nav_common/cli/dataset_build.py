"""nav-dataset build: the paper's splits on procedural scenes, on scene files, or from habitat's own episode files.

  nav-dataset build --out DIR [--preset paper|small] [--seed N] [--scene-set-seed N] [--train N --seen N ...]
  nav-dataset build --out DIR --train-scenes A.glb B.glb --val-scenes scenes/val/ [--scene-dir D]
                    [--scene-dataset X.scene_dataset_config.json] [--up-axis y|z|auto] [--max-geodesic M]
  nav-dataset build --out DIR --train-scenes ... --split-from unseen_scenes=pointnav/gibson/v1/val/val.json.gz

Scene arguments: nav_common.data.scene_files. --split-from: nav_common.data.official. The dataset is built in a
hidden sibling folder and renamed onto --out at the end: a failed build leaves --out as it was, and an earlier
dataset there is replaced whole (never mixed with the new one). Every scene is loaded and checked before any
sampling, so a bad scene is one line naming its file and what to change.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from pathlib import Path

from nav_common.errors import DatasetError, EpisodeError, SceneError

MANIFEST, FORMAT = "dataset.json", "navfleet-pointnav-v1"


def add_build_args(b) -> None:
    from nav_common.data.split_sizes import PRESETS, SPLITS  # settings modules: --help loads no simulator
    from nav_common.sim.settings import MAX_GRID_CELLS, UP_AXES

    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    b.add_argument("--seed", type=int, default=0, help="episode sampling seed")
    b.add_argument("--scene-set-seed", type=int, default=0, help="seed of the procedural scene set")
    b.add_argument("--scene-size", type=float, default=1.0,
                   help="size factor of the procedural scenes (1: Gibson-sized apartments; the study's small: 0.6)")
    from nav_common.sim.settings import STYLE_CODES  # procgen_layout.STYLES' names, without numpy
    for role in ("train", "val"):
        b.add_argument(f"--{role}-family", choices=sorted(STYLE_CODES), default="apartment",
                       help=f"procedural generator family of the {role} scenes (nav_common.sim.procgen_layout)")
    b.add_argument("--train-scenes", nargs="+", metavar="SCENE",
                   help="training scene files, folders, globs, a *.scene_dataset_config.json or its scene ids "
                        "(instead of the procedural set)")
    b.add_argument("--val-scenes", nargs="+", metavar="SCENE", help="validation (unseen) scenes, as --train-scenes")
    b.add_argument("--scene-dir", help="folder scene paths and habitat scene ids resolve against; ids are then "
                                       "stored relative to it (pass the same --scene_dir to nav-train / nav-eval)")
    b.add_argument("--scene-dataset", metavar="CONFIG", help="habitat *.scene_dataset_config.json resolving bare "
                                                             "scene ids (default: the one in --scene-dir, if any)")
    b.add_argument("--up-axis", choices=UP_AXES, default="auto",
                   help="up axis of mesh scenes (auto: detected); an explicit axis is kept in the scene ids")
    b.add_argument("--drop-stray", action="store_true", help="drop mesh parts cut off by >= 10 m of empty space")
    b.add_argument("--max-grid-cells", type=int, default=MAX_GRID_CELLS, metavar="N")
    b.add_argument("--max-geodesic", type=float, help="longest start-goal geodesic sampled (m; habitat's 30)")
    b.add_argument("--split-from", action="append", default=[], metavar="SPLIT=FILE",
                   help=f"take split SPLIT ({', '.join(SPLITS)}) from a habitat episode file as it is (its "
                        "geodesics re-measured and reported; episodes of missing scenes dropped and listed)")
    b.add_argument("--num-train-scenes", type=int)
    b.add_argument("--num-val-scenes", type=int)
    for flag, what in (("--train", "train pairs per training scene"), ("--seen", "seen pairs per training scene"),
                       ("--unseen", "unseen pairs per training scene"), ("--aug", "train_aug pairs per training scene"),
                       ("--unseen-scenes", "unseen-scene pairs in total")):
        b.add_argument(flag, type=int, help=what)
    b.add_argument("--per-scene", action="store_true", help="habitat's content/{scene}.json.gz layout")
    b.add_argument("--with-shortest-paths", action="store_true", help="store the expert's actions (shortest_paths)")
    b.add_argument("--export-glb", action="store_true", help="also write each procedural scene mesh to DIR/scenes/*.glb")
    b.add_argument("--jobs", type=int, default=1, help="worker processes (one scene each at a time)")
    b.add_argument("--no-fields", dest="fields", action="store_false",
                   help="do not store the goals' geodesic fields in DIR/fields (the env then computes them)")


def _split_from(items: list[str]) -> dict[str, Path]:
    from nav_common.data.splits import SPLITS

    out = {}
    for it in items:
        split, sep, path = it.partition("=")
        if not sep or split not in SPLITS or not path:
            raise DatasetError(f"--split-from {it!r}: expected SPLIT=FILE with SPLIT one of {', '.join(SPLITS)}")
        if split in out:
            raise DatasetError(f"--split-from: split {split!r} given twice")
        if not Path(path).is_file():
            raise DatasetError(f"--split-from {split}={path}: no such file")
        out[split] = Path(path)
    return out


def _scene_set(a):
    """(SceneSet, whether it is made of files)."""
    from nav_common.data.scene_files import resolve_scene_args
    from nav_common.sim.procgen import SceneSet, default_scene_set
    from nav_common.sim.scenes import with_options

    if not a.train_scenes and not a.val_scenes:
        extra = {"size": a.scene_size} if a.scene_size != 1.0 else {}
        return default_scene_set(a.scene_set_seed, train_style=a.train_family, val_style=a.val_family,
                                 **extra), False
    ids = {}
    for role, items in (("train", a.train_scenes or []), ("val", a.val_scenes or [])):
        got = resolve_scene_args(items, a.scene_dir, a.scene_dataset, what=f"--{role}-scenes")
        ids[role] = tuple(with_options(s, a.up_axis, a.drop_stray) for s in got)
    both = set(ids["train"]) & set(ids["val"])
    if both:
        raise DatasetError(f"scene {sorted(both)[0]!r} is in --train-scenes and --val-scenes: unseen scenes must "
                           "be other scenes")
    return SceneSet("files", ids["train"], ids["val"]), True


def _sizes(a, scene_set, from_files: bool, taken: dict):
    from nav_common.data.splits import PRESETS

    sizes = PRESETS[a.preset]
    if from_files:  # a scene list means "these scenes": all of them unless a count is given
        sizes = dataclasses.replace(sizes, num_train_scenes=len(scene_set.train), num_val_scenes=None)
    over = {"train": a.train, "seen_pairs": a.seen, "unseen_pairs": a.unseen, "train_aug": a.aug,
            "unseen_scenes": a.unseen_scenes, "num_train_scenes": a.num_train_scenes, "num_val_scenes": a.num_val_scenes}
    sizes = dataclasses.replace(sizes, **{k: v for k, v in over.items() if v is not None})
    # a split taken from a file is not sampled
    sizes = dataclasses.replace(sizes, **{s: 0 for s in taken if s != "seen_pairs"})
    if "train" in taken and "seen_pairs" not in taken:
        raise DatasetError("--split-from train=FILE: give seen_pairs too (--split-from seen_pairs=FILE), they are "
                           "drawn from train")
    if "seen_pairs" in taken:
        sizes = dataclasses.replace(sizes, seen_pairs=0)
    if not scene_set.train and "train" not in taken:
        sizes = dataclasses.replace(sizes, num_train_scenes=0, train=0, seen_pairs=0, unseen_pairs=0, train_aug=0)
        if not taken:
            raise DatasetError("--val-scenes without --train-scenes: give the training scenes too")
    try:
        sizes.validate()
    except ValueError as e:
        raise DatasetError(str(e)) from None
    if sizes.unseen_scenes and not scene_set.val and sizes.num_val_scenes != 0 and from_files:
        raise DatasetError(f"{sizes.unseen_scenes} unseen_scenes episodes asked but no --val-scenes: give validation "
                           "scenes, --split-from unseen_scenes=FILE or --unseen-scenes 0")
    return sizes


def _check_scenes(lib, ids, rules, scene_dir) -> None:
    """Load every scene now: one line naming the file for a scene that cannot hold the split."""
    from nav_common.sim.scenes import resolve_scene_file

    for sid in ids:
        name = sid if sid.startswith("proc://") else str(resolve_scene_file(sid, scene_dir))
        try:
            grid = lib.get(sid).grid
        except SceneError as e:
            raise DatasetError(f"{name}: cannot be loaded: {e}") from None
        label = grid.largest_island()
        r = grid.island_radius(label) if len(grid.island_ids) else 0.0
        if r < rules.min_island_radius:
            raise DatasetError(f"{name}: no navigable island of radius >= {rules.min_island_radius} m (the largest: "
                               f"{r:.2f} m, {grid.navigable_area():.1f} m² navigable): drop this scene or check its "
                               "up axis (--up-axis) and navmesh")


def _prepare_out(out: Path) -> Path:
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MANIFEST).is_file())):
        raise DatasetError(f"--out {out}: exists and is not a nav-dataset folder (no {MANIFEST}): choose another "
                           "--out or empty it")
    for stale in out.parent.glob(f".{out.name}.building-*"):  # a build killed by a signal left it
        pid = stale.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = out.parent / f".{out.name}.building-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    return tmp


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _commit(tmp: Path, out: Path) -> None:
    """Rename the finished build onto out; an earlier dataset there is moved aside first, then deleted."""
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        os.replace(out, old)
    os.replace(tmp, out)
    shutil.rmtree(old, ignore_errors=True)


def cmd_build(a) -> int:
    out = Path(a.out)
    taken = _split_from(a.split_from)
    scene_set, from_files = _scene_set(a)
    sizes = _sizes(a, scene_set, from_files, taken)
    tmp = _prepare_out(out)
    try:
        _build(a, tmp, scene_set, from_files, sizes, taken)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _commit(tmp, out)
    return 0


def _build(a, out: Path, scene_set, from_files, sizes, taken) -> None:
    from nav_common.cli.console import make_console, progress_bar, split_bytes, print_splits, navfleet_version
    from nav_common.cli.scene_args import scene_library
    from nav_common.data.dataset import write_split
    from nav_common.data.demos import attach_shortest_paths
    from nav_common.files import atomic_write
    from nav_common.data.fields import FIELDS_DIR
    from nav_common.data.official import summary_line, take_split
    from nav_common.data.scene_files import scene_records
    from nav_common.data.splits import SPLITS, build_splits, check_splits
    from nav_common.sim.episode import EpisodeRules

    rules = EpisodeRules() if a.max_geodesic is None else EpisodeRules(max_geodesic=a.max_geodesic)
    if not rules.min_geodesic < rules.max_geodesic:
        raise DatasetError(f"--max-geodesic {a.max_geodesic:g}: must be above the {rules.min_geodesic:g} m minimum")
    lib = scene_library(a, "nav-dataset")
    train_ids = scene_set.scene_ids("train")[: sizes.num_train_scenes]
    val_ids = scene_set.scene_ids("val")[: sizes.num_val_scenes]
    own_val = not from_files and "unseen_scenes" not in taken  # the procedural set's own val scenes, as before
    if not own_val and not sizes.unseen_scenes:
        val_ids = []  # nothing to sample there (e.g. unseen_scenes from --split-from)
    if from_files:
        _check_scenes(lib, train_ids + val_ids, rules, a.scene_dir)
    t0 = time.perf_counter()
    fields = out if a.fields else None
    reports = {}
    with progress_bar() as prog:
        task = prog.add_task("sampling episodes" + (" and storing their fields" if a.fields else ""), total=None)
        try:
            splits = build_splits(scene_set, sizes if own_val else
                                  dataclasses.replace(sizes, num_val_scenes=len(val_ids)), a.seed, rules,
                                  workers=a.jobs, fields_dir=fields, scene_dir=a.scene_dir,
                                  scenes=lib if a.jobs <= 1 else None,
                                  progress=lambda done, total: prog.update(task, completed=done, total=total))
        except EpisodeError as e:
            raise DatasetError(f"{e}: ask for fewer pairs (--train/--seen/--unseen/--aug/--unseen-scenes), a larger "
                               "--max-geodesic, or drop the scene") from None
        written = set(train_ids + val_ids)
        for s, path in taken.items():
            t2 = prog.add_task(f"{s}: re-measuring {path.name}'s geodesics", total=None)
            splits[s], reports[s] = take_split(path, s, lib, fields, skip_fields=written,
                                               tick=lambda n, t=t2: prog.advance(t, n))
            written |= {e.scene_id for e in splits[s]}
        if a.with_shortest_paths:
            from nav_common.sim.env import EnvConfig
            task = prog.add_task("expert shortest paths", total=sum(len(v) for v in splits.values()))
            for s in SPLITS:
                splits[s] = attach_shortest_paths(splits[s], lib, EnvConfig(), progress=None)
                prog.advance(task, len(splits[s]))
    problems = check_splits(splits)
    if problems and taken:
        p = problems[0]
        raise DatasetError(f"--split-from: {len(problems)} cross-split problem(s), e.g. {p.kind} ({p.split} episode "
                           f"{p.episode_id}: {p.detail}): use files whose scenes and pairs are disjoint")
    elapsed = time.perf_counter() - t0
    all_train = list(dict.fromkeys(train_ids + [e.scene_id for s in ("train", "unseen_pairs", "train_aug")
                                                for e in splits[s]]))
    all_val = list(dict.fromkeys(val_ids + [e.scene_id for e in splits["unseen_scenes"]]))
    manifest = {"format": FORMAT, "navfleet_version": navfleet_version(), "preset": a.preset, "seed": a.seed,
                "scene_set": {"name": scene_set.name, "seed": None if from_files else a.scene_set_seed,
                              **({"families": {"train": a.train_family, "val": a.val_family}}
                                 if not from_files and (a.train_family, a.val_family) != ("apartment",) * 2 else {})},
                "scenes": {"train": all_train if from_files or taken else train_ids,
                           "val": all_val if from_files or taken else val_ids},
                "sizes": dataclasses.asdict(sizes), "rules": dataclasses.asdict(rules), "per_scene": a.per_scene,
                "with_shortest_paths": a.with_shortest_paths, "splits": {}}
    if from_files or taken:
        present = {e.scene_id for v in splits.values() for e in v}
        manifest["scene_dir"] = None if a.scene_dir is None else str(Path(a.scene_dir).resolve())
        manifest["scene_files"] = scene_records(sorted(present), a.scene_dir)
    if taken:
        manifest["split_from"] = reports
    if a.fields:
        files = sorted((out / FIELDS_DIR).glob("*.u16"))
        manifest["fields"] = {"path": FIELDS_DIR, "scenes": len(files), "bytes": sum(f.stat().st_size for f in files)}
    for s in SPLITS:
        p = write_split(out, s, splits[s], per_scene=a.per_scene)
        manifest["splits"][s] = {"path": str(p.relative_to(out)), "episodes": len(splits[s])}
    if a.export_glb:
        from nav_common.data.dataset import scene_name
        from nav_common.sim.mesh_io import export_glb
        from nav_common.sim.procgen import generate_scene
        (out / "scenes").mkdir(parents=True, exist_ok=True)
        for sid in train_ids + val_ids:
            if sid.startswith("proc://"):
                export_glb(generate_scene(sid), out / "scenes" / f"{scene_name(sid)}.glb")
    # No timestamps: the same arguments must give the same bytes.
    atomic_write(out / MANIFEST, (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode())
    print_splits("dataset " + a.out, splits, {}, extra_col=("bytes", lambda s: split_bytes(out / s)))
    for s, rep in reports.items():
        make_console().print(summary_line(s, rep))
    make_console().print(f"built in {elapsed:.1f} s: {len(manifest['scenes']['train'])} training and "
                     f"{len(manifest['scenes']['val'])} validation scenes"
                     + (f"; goal fields {manifest['fields']['bytes'] / 2**20:.1f} MiB in {a.out}/{FIELDS_DIR}"
                        if a.fields else ""))
