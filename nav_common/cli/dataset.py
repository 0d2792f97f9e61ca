"""nav-dataset: build, show and check PointNav episode datasets (habitat's json.gz format).

  nav-dataset build --out DIR [--preset paper|small] [--seed N] [--num-train-scenes K] [--train N ...]
                    [--train-scenes A.glb dir/ ... --val-scenes ...] [--split-from unseen_scenes=val.json.gz]
                    (nav_common.cli.dataset_build)
  nav-dataset show DIR --out PNGDIR [--split S] [--episodes N]      (or --scene ID instead of DIR)
  nav-dataset check DIR|FILE [--scene-dir D] [--snap M]
  show and check read scenes with [--up-axis y|z|auto] [--drop-stray] [--max-grid-cells N] (cli/scene_args.py)

Errors are one line on stderr: exit 2 for bad input, 1 for an internal error (nav_common.cli.errors);
`check` also exits 1 when it finds problems. --debug or NAVFLEET_DEBUG=1 shows the traceback.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# Light modules only at the top (--help answers at once); numpy, the simulator and the dataset code are imported
# by the subcommand that uses them.
from nav_common.cli.console import make_console, print_splits, progress_bar
from nav_common.cli.errors import run_cli
from nav_common.cli.flags import Parser, add_alias
from nav_common.errors import DatasetError, EpisodeError
from nav_common.data.split_sizes import SPLITS
from nav_common.cli.scene_args import add_scene_args
from nav_common.sim.settings import SNAP_TOLERANCE



class _Parser(Parser):
    def error(self, message):  # argparse prints usage + message; the CLI promises one line
        raise DatasetError(f"{message} (see {self.prog} --help)")


# -- build (nav_common.cli.dataset_build) ------------------------------------------------------------------
from nav_common.cli.dataset_build import MANIFEST, cmd_build  # noqa: E402  (it imports nothing of this module)


# -- check ----------------------------------------------------------------------------------------------
def _find_splits(path: Path) -> tuple[dict[str, Path], dict | None]:
    """split name -> top file, and the manifest when there is one."""
    from nav_common.data.dataset import split_path

    if path.is_file():
        name = path.name.removesuffix(".gz").removesuffix(".json")
        return {name: path}, None
    if not path.is_dir():
        raise DatasetError(f"{path}: no such file or folder")
    mpath = path / MANIFEST
    if mpath.is_file():
        try:
            manifest = json.loads(mpath.read_text())
            order = sorted(manifest["splits"], key=lambda s: (SPLITS.index(s) if s in SPLITS else len(SPLITS), s))
            files = {s: path / manifest["splits"][s]["path"] for s in order}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            raise DatasetError(f"{mpath}: not a nav-dataset manifest ({type(e).__name__}: {e})") from None
        return files, manifest
    files = {s: split_path(path, s) for s in SPLITS if split_path(path, s).is_file()}
    files.update({p.parent.name: p for p in sorted(path.glob("*/*.json.gz")) if p.name == f"{p.parent.name}.json.gz"})
    if not files and (path / f"{path.name}.json.gz").is_file():
        files = {path.name: path / f"{path.name}.json.gz"}
    if not files:
        raise DatasetError(f"{path}: no episode files ({{split}}/{{split}}.json.gz) found")
    return files, None


def cmd_check(a) -> int:
    import numpy as np

    from nav_common.cli.scene_args import scene_library
    from nav_common.data.dataset import read_split
    from nav_common.data.splits import check_episodes, check_splits
    from nav_common.sim.geodesic import FieldCache
    from nav_common.sim.settings import EpisodeRules

    files, manifest = _find_splits(Path(a.path))
    splits = {s: read_split(p) for s, p in files.items()}  # DatasetError on any corrupt file
    if manifest and manifest.get("scene_files"):  # a changed scene file: every stored measurement is stale
        from nav_common.data.scene_files import verify_scenes
        if a.scene_dir is None:
            a.scene_dir = manifest.get("scene_dir")
        verify_scenes(manifest["scene_files"], a.scene_dir, where=str(a.path))
    rules = EpisodeRules(**manifest["rules"]) if manifest and isinstance(manifest.get("rules"), dict) else EpisodeRules()
    lib, cache = scene_library(a, "nav-dataset"), FieldCache()
    problems = check_splits(splits)
    with progress_bar() as prog:
        task = prog.add_task("checking episodes", total=sum(len(v) for v in splits.values()))
        for s, eps in splits.items():
            if a.sample and len(eps) > a.sample:  # geometry on a fixed random subset; cross-split checks see all
                idx = np.random.default_rng(0).choice(len(eps), a.sample, replace=False)
                eps = [eps[i] for i in sorted(idx)]
            problems += check_episodes(s, eps, lib, rules, snap=a.snap, cache=cache)
            prog.advance(task, len(splits[s]))
    if manifest:
        for s, v in manifest["splits"].items():
            if isinstance(v, dict) and v.get("episodes") != len(splits[s]):
                problems.append(_problem("split size differs from manifest", s, "-",
                                         f"manifest says {v.get('episodes')}, file has {len(splits[s])}"))
    per_split: dict[str, int] = {}
    by_kind: dict[str, list] = {}
    for p in problems:
        per_split[p.split] = per_split.get(p.split, 0) + 1
        by_kind.setdefault(p.kind, []).append(p)
    print_splits(f"check {a.path}", splits, per_split)
    for kind, ps in by_kind.items():
        p = ps[0]
        print(f"problem: {kind}: {len(ps)} episode{'s' if len(ps) > 1 else ''} "
              f"(e.g. {p.split} episode {p.episode_id}: {p.detail})", file=sys.stderr)
    if not by_kind:
        make_console().print(f"ok: {sum(len(v) for v in splits.values())} episodes in {len(splits)} splits")
    return 1 if by_kind else 0


def _problem(*args):
    from nav_common.data.splits import Problem
    return Problem(*args)


# -- show -----------------------------------------------------------------------------------------------
def cmd_show(a) -> int:
    import cv2
    import numpy as np

    from nav_common.cli.scene_args import scene_library
    from nav_common.data.dataset import read_split, scene_name
    from nav_common.sim import topdown as td
    from nav_common.sim.episode import sample_episode
    from nav_common.sim.env import EnvConfig
    from nav_common.sim.expert import demonstrate
    from nav_common.sim.geodesic import DistanceField
    from nav_common.sim.render import CameraSpec

    if (a.path is None) == (a.scene is None):
        raise DatasetError("show needs a dataset folder or --scene ID (one of them)")
    lib = scene_library(a, "nav-dataset")
    if a.scene is not None:
        grid = lib.get(a.scene).grid
        rng = np.random.default_rng(a.seed)
        episodes, split = [sample_episode(grid, a.scene, rng, str(i)) for i in range(a.episodes)], "sampled"
    else:
        files, _ = _find_splits(Path(a.path))
        split = a.split or next((s for s in SPLITS if s in files), next(iter(files)))
        if split not in files:
            raise DatasetError(f"{a.path}: no split {split!r} (have {', '.join(files)})")
        episodes = read_split(files[split])[: a.episodes]
    cfg = EnvConfig(camera=CameraSpec(a.resolution, a.resolution, rgb=a.rgb))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    maps: dict[str, np.ndarray] = {}
    written = []
    legend = [item for item in td.LEGEND if item[0] != "agent"] + [("expert path", td.EXPERT)]  # no agent here
    for ep in episodes:
        asset = lib.get(ep.scene_id)  # SceneError ("scene file ... not found") for absent scenes
        grid, px = asset.grid, a.px
        base = maps.setdefault(ep.scene_id, td.map_image(grid, px))
        try:
            geo = DistanceField(grid, np.asarray(ep.goal_position)).path(np.asarray(ep.start_position))
        except EpisodeError:
            geo = None
        try:
            expert = demonstrate(ep, lib, cfg, render=False).positions
        except EpisodeError:
            expert = None
        td.draw_episode(base, grid, ep, px, geo, expert, label=ep.episode_id)
        one = td.draw_episode(td.map_image(grid, px), grid, ep, px, geo, expert)
        pts = [ep.start_position, ep.goal_position, *([] if geo is None else geo), *([] if expert is None else expert)]
        frames = td.render_start(asset, ep, cfg.camera)
        depth = td.depth_image(frames["depth"])
        panels = [td.titled(td.with_legend(td.crop_around(one, grid, pts, px), px, legend), f"{split} "
                            f"{ep.episode_id}: geodesic {ep.geodesic_distance or float('nan'):.2f} m"),
                  td.titled(td.hstack([depth, td.depth_colorbar(depth.shape[0], cfg.camera.max_depth)], pad=2),
                            "depth at start")]
        if "rgb" in frames:
            panels.append(td.titled(td.rgb_image(frames["rgb"]), "rgb at start"))
        p = out / f"{split}_{scene_name(ep.scene_id)}_{ep.episode_id}.png"
        cv2.imwrite(str(p), td.hstack(panels))
        written.append(p)
    for sid, img in maps.items():
        p = out / f"map_{scene_name(sid)}.png"
        cv2.imwrite(str(p), td.titled(td.with_legend(img, a.px, legend),
                                      f"{sid}: {split}, {sum(e.scene_id == sid for e in episodes)} episodes"))
        written.append(p)
    make_console().print(f"wrote {len(written)} images to {out}")
    return 0


# -- entry point ----------------------------------------------------------------------------------------
def parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="nav-dataset", description="Build, show and check PointNav episode datasets.")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    from nav_common.cli.dataset_build import add_build_args

    b = sub.add_parser("build", help="sample the paper's splits on procedural scenes or scene files")
    add_build_args(b)
    s = sub.add_parser("show", help="draw top-down maps, episodes and start frames as PNGs")
    s.add_argument("path", nargs="?", help="dataset folder or episode file")
    s.add_argument("--scene", help="draw freshly sampled episodes of this scene id instead")
    s.add_argument("--out", required=True, help="folder for the PNGs")
    s.add_argument("--split", help="split to draw (default: the first present)")
    s.add_argument("--episodes", type=int, default=4)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--px", type=float, default=40.0, help="pixels per metre")
    s.add_argument("--camera", dest="resolution", type=int, default=128, metavar="N",
                   help="square camera of the start frames, N x N pixels")
    s.add_argument("--rgb", action="store_true")
    s.add_argument("--scene-dir", help="folder holding scene files named by relative scene ids")
    add_scene_args(s)
    add_alias(s, "--resolution", "--camera")  # the old spelling
    c = sub.add_parser("check", help="validate schema, splits and geometry; exit 1 on problems")
    c.add_argument("path", help="dataset folder or one episode file")
    c.add_argument("--scene-dir", help="folder holding scene files named by relative scene ids")
    add_scene_args(c)
    c.add_argument("--snap", type=float, default=SNAP_TOLERANCE,
                   help=f"start/goal distance to the navigable area allowed (m; default the env's {SNAP_TOLERANCE})")
    c.add_argument("--sample", type=int, default=0,
                   help="recompute geometry for at most N episodes per split (0: all; ~7 ms each)")
    return ap


def _main(argv: list[str]) -> int:
    a = parser().parse_args(argv)
    return {"build": cmd_build, "check": cmd_check, "show": cmd_show}[a.cmd](a)


def main(argv: list[str] | None = None) -> int:
    """The console script: errors are one line (nav_common.cli.errors: 2 bad input, 1 internal, 130 Ctrl-C)."""
    return run_cli(_main, argv, prog="nav-dataset")


if __name__ == "__main__":
    sys.exit(main())
