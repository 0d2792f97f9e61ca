"""Finished (arm, seed) runs as packs: what a study made in parts on machines that do not keep their disks needs
to go on elsewhere and to be reported there.

    nav-study --out DIR --pack DEST     every finished run under DIR/runs -> DEST/runs/<arm>/seed<k>.tar.xz
    nav-study --out DIR --unpack SRC    SRC/runs/*/seed*.tar.xz -> DIR/runs/<arm>/seed<k>/ (after building the
                                        seeds' datasets, which must be the ones the packs were trained on)

A pack holds the run folder without its checkpoints and TensorBoard files (done.json, log.jsonl, eval.jsonl, the
per-checkpoint per-episode rows eval/, the diagnostics diag/, the training paths paths/, the logs) and pack.json:
the arm, the seed, the folder it came from and the fingerprint of the dataset view it trained and was evaluated on
(the episodes of every split and the dataset's build settings). Unpacking refuses a pack whose fingerprint differs
from the view built here, and rewrites the paths done.json and eval.jsonl name to the new folder. An unpacked run
is final: without checkpoints it cannot be trained further (nav_learner.study.runner.run_arm says so), but it is
skipped and reported like one trained here. The seeds' expert evaluations travel in DEST/expert/seed<k>.tar.xz.
"""
from __future__ import annotations

import hashlib
import io
import json
import lzma
import shutil
import tarfile
from pathlib import Path

from nav_learner.study.arms import ARMS
from nav_learner.study.config import StudyConfig
from nav_learner.study.data import MANIFEST, episodes_of

PACK = "pack.json"
LEFT_OUT = ("checkpoints", "tb")  # the weights (MBs each; a pack is final) and TensorBoard's copy of log.jsonl
VIEW_SPLITS = ("train", "seen_pairs", "unseen_pairs", "unseen_scenes")
# StudyConfig fields that do not change what a run trains on or how (which runs, where, the report's statistics, the
# tuning sweep's grid, speed): a pack may be unpacked into a study that sets them otherwise; any other field must agree
NOT_TRAINING = {"out", "seeds", "arms", "progress", "bootstrap", "margin", "gap_scale", "gap_floor", "expert_eval",
                "tune_lr_factors", "tune_ppo_epochs", "tune_bc_epochs", "tune_fraction", "dev_pairs",
                "learner_threads", "eval_workers", "minutes"}


class PackError(ValueError):
    """A pack that cannot be used here; the message says which and why."""


def fingerprint(view: Path, data: Path) -> str:
    """sha256 of the view's episodes (every split, every field that makes an episode) and of the dataset's build
    settings (DIR/data/study-data.json: families, sizes, seeds): two machines building the same preset and seed
    get the same one."""
    h = hashlib.sha256()
    try:
        h.update(json.dumps(json.loads((Path(data) / MANIFEST).read_text()), sort_keys=True).encode())
    except (OSError, ValueError):
        h.update(b"no-manifest")
    for split in VIEW_SPLITS:
        if not (Path(view) / split).exists():
            continue
        rows = [[e.scene_id, e.episode_id, e.start_position, e.start_rotation, e.goal_position, e.geodesic_distance]
                for e in episodes_of(view, split)]
        h.update(json.dumps([split, rows]).encode())
    return h.hexdigest()


def config_mismatch(packed: dict, cfg: StudyConfig) -> list[str]:
    """'field=value (this study: value)' for every training field of `packed` (a StudyConfig as a dict) that
    differs from cfg's."""
    from nav_common.config import to_dict

    here = to_dict(cfg)
    return [f"{k}={packed[k]!r} (this study: {here.get(k)!r})" for k in sorted(packed)
            if k not in NOT_TRAINING and packed[k] != here.get(k)]


def _rewrite(obj, old: list[str], new: str):
    """Every string in obj (dicts and lists walked) that starts with one of `old` (folder + '/') gets `new`."""
    if isinstance(obj, dict):
        return {k: _rewrite(v, old, new) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_rewrite(v, old, new) for v in obj]
    if isinstance(obj, str):
        for o in old:
            if obj.startswith(o + "/"):
                return new + obj[len(o):]
    return obj


def _add_bytes(tar: tarfile.TarFile, name: str, body: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(body), 0, 0o644
    tar.addfile(info, io.BytesIO(body))


def _write_tar(dest: Path, folder: Path, meta: dict | None, skip=()) -> None:
    """folder's files (sorted, mtime 0: the same run packs to the same bytes) + pack.json, atomically."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_suffix(".tmp")
    with tarfile.open(tmp, "w:xz", preset=6) as tar:
        for f in sorted(p for p in folder.rglob("*") if p.is_file()):
            rel = f.relative_to(folder)
            if rel.parts[0] not in skip:
                _add_bytes(tar, str(rel), f.read_bytes())
        if meta is not None:
            _add_bytes(tar, PACK, (json.dumps(meta, indent=2) + "\n").encode())
    tmp.replace(dest)


def pack(cfg: StudyConfig, dest: Path, views: dict[int, dict[str, Path]], data: dict[int, Path], log=print) -> int:
    """Pack every finished run of cfg.arms x cfg.seeds (views / data: per seed, as plan.seed_views and
    plan.study_dataset give them); returns how many were written (a pack already there for the same done.json is
    kept as it is)."""
    from nav_common.config import to_dict
    from nav_learner.study.plan import seed_config
    from nav_learner.study.runner import read_done, run_dir

    out, n = Path(cfg.out), 0
    try:  # the config the runs were trained with (nav-study saves it at every start), not only this call's flags
        trained = json.loads((out / "study.json").read_text())
    except (OSError, ValueError):
        trained = to_dict(cfg)
    diff = config_mismatch(trained, cfg)
    if diff:
        raise PackError(f"--pack: {out} was trained with {', '.join(diff[:3])}: pack it with the flags it was run with")
    for seed in cfg.seeds:
        for name in cfg.arms:
            run = run_dir(cfg, name, seed)
            done = read_done(run)
            if not done or seed not in views:
                continue
            target = Path(dest) / "runs" / name / f"seed{seed}.tar.xz"
            done_sha = hashlib.sha256((run / "done.json").read_bytes()).hexdigest()
            if target.is_file() and _meta(target).get("done_sha256") == done_sha:
                continue
            meta = {"arm": name, "seed": seed, "from_out": [str(out), str(out.resolve())], "config": trained,
                    "fingerprint": fingerprint(views[seed][ARMS[name].view], data[seed]), "done_sha256": done_sha}
            _write_tar(target, run, meta, LEFT_OUT)
            log(f"packed {name} seed {seed} -> {target} ({target.stat().st_size / 1e6:.1f} MB)")
            n += 1
        expert = Path(seed_config(cfg, seed).out) / "expert" / "eval"
        if expert.is_dir():
            _write_tar(Path(dest) / "expert" / f"seed{seed}.tar.xz", expert, None)
    return n


def _meta(path: Path) -> dict:
    try:
        with tarfile.open(path, "r:xz") as tar:
            return json.loads(tar.extractfile(PACK).read())
    except (OSError, EOFError, KeyError, ValueError, lzma.LZMAError, tarfile.TarError, AttributeError) as e:
        raise PackError(f"{path}: not a nav-study pack ({type(e).__name__}); pack it again with --pack") from None


def packs_in(src: Path) -> list[tuple[Path, dict]]:
    return [(p, _meta(p)) for p in sorted((Path(src) / "runs").glob("*/seed*.tar.xz"))]


def check_configs(cfg: StudyConfig, src: Path) -> None:
    """PackError unless every pack in src of cfg's arms and seeds was trained with cfg's training settings (checked
    before any dataset is built)."""
    for path, meta in packs_in(src):
        if meta.get("arm") in cfg.arms and meta.get("seed") in cfg.seeds:
            diff = config_mismatch(meta.get("config", {}), cfg)
            if diff:
                raise PackError(f"{path}: trained with {', '.join(diff[:3])}{' ...' if len(diff) > 3 else ''}: "
                                "unpack it into a study with the settings it was trained with")


def _extract(path: Path, folder: Path) -> None:
    """Regular files only, each inside `folder` (a pack is data from elsewhere: no links, no '..')."""
    try:
        with tarfile.open(path, "r:xz") as tar:
            members = tar.getmembers()
            for m in members:
                if not m.isfile() or not (folder / m.name).resolve().is_relative_to(folder.resolve()):
                    raise PackError(f"{path}: member {m.name!r} is not a plain file inside the run folder")
            for m in members:
                target = folder / m.name
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(tar.extractfile(m).read())
    except (OSError, EOFError, lzma.LZMAError, tarfile.TarError) as e:
        raise PackError(f"{path}: unreadable pack ({type(e).__name__}: {e}); fetch or pack it again") from None


def unpack(cfg: StudyConfig, src: Path, views: dict[int, dict[str, Path]], data: dict[int, Path],
           log=print) -> int:
    """Restore the packs of cfg.arms x cfg.seeds found in src whose run is not finished here; returns how many."""
    from nav_learner.study.plan import seed_config
    from nav_learner.study.runner import DONE, read_done, run_dir

    check_configs(cfg, src)
    n = 0
    for path, meta in packs_in(src):
        name, seed = meta.get("arm"), meta.get("seed")
        if name not in cfg.arms or seed not in cfg.seeds or seed not in views:
            continue
        run = run_dir(cfg, name, seed)
        if read_done(run):
            continue
        here = fingerprint(views[seed][ARMS[name].view], data[seed])
        if here != meta.get("fingerprint"):
            raise PackError(f"{path}: trained on another dataset than the one built here for seed {seed} "
                            f"(fingerprint {str(meta.get('fingerprint'))[:12]} vs {here[:12]}): unpack it into a "
                            "study with the same preset, data settings and seed")
        if run.exists():  # an unfinished run trained here: never overwritten
            raise PackError(f"{run} holds an unfinished run: move it away to unpack {path} there")
        # into a sibling folder first, renamed into place when whole: an interrupted unpack leaves no half run
        tmp = run.with_name(run.name + ".unpacking")
        shutil.rmtree(tmp, ignore_errors=True)
        _extract(path, tmp)
        new = str(Path(cfg.out).resolve())
        old = [str(o).rstrip("/") for o in meta.get("from_out", [])]
        rows = [json.loads(x) for x in (tmp / "eval.jsonl").read_text().splitlines() if x.strip()]
        (tmp / "eval.jsonl").write_text("".join(json.dumps(_rewrite(r, old, new)) + "\n" for r in rows))
        done = _rewrite(json.loads((tmp / DONE).read_text()), old, new)
        done["packed"] = {"from": str(path), "fingerprint": here}
        (tmp / DONE).write_text(json.dumps(done, indent=2) + "\n")
        (tmp / PACK).unlink()
        tmp.rename(run)
        log(f"unpacked {name} seed {seed} <- {path}")
        n += 1
    for seed in cfg.seeds:
        ex = Path(src) / "expert" / f"seed{seed}.tar.xz"
        target = Path(seed_config(cfg, seed).out) / "expert" / "eval"
        if ex.is_file() and not target.is_dir():
            _extract(ex, target)
    return n
