"""nav-demo: a short look at the simulator. Builds a default scene, lets the shortest-path expert and
a random agent drive the same episodes, and writes what they saw plus top-down maps as PNGs.

    nav-demo --out out/demo [--scene proc://train/0?seed=0] [--episodes 3] [--seed 0] [--res 128]
             [--up-axis y|z|auto] [--drop-stray] [--max-grid-cells N] [--export-glb FILE.glb]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from nav_common.cli.errors import UsageError, run_cli
from nav_common.cli.flags import Parser, add_alias
from nav_common.cli.scene_args import add_scene_args, scene_library

# numpy, OpenCV, rich and the simulator load in the functions that use them: --help answers at once.

RANDOM_PATH = (40, 40, 200)


def random_walk(ep, scenes, cfg, rng):
    """A forward-biased random agent that never calls STOP: the baseline every learner must beat (`scenes` a
    SceneLibrary, `cfg` an EnvConfig, `rng` a numpy Generator)."""
    import numpy as np

    from nav_common.sim.env import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, PointNavBatchEnv

    env = PointNavBatchEnv(cfg, 1, lambda b: ep, scenes, auto_reset=False)
    env.reset()
    positions = [env.pos[0].copy()]
    while True:
        a = rng.choice([MOVE_FORWARD, TURN_LEFT, TURN_RIGHT], p=[0.7, 0.15, 0.15])
        _, _, te, tr, infos = env.step([a])
        positions.append(env.pos[0].copy())
        if te[0] or tr[0]:
            return np.array(positions), infos[0]["metrics"]


def run(args) -> dict:
    import cv2
    import numpy as np
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from nav_common.sim import topdown
    from nav_common.sim.episode import sample_episode
    from nav_common.sim.expert import demonstrate
    from nav_common.sim.geodesic import DistanceField
    from nav_common.sim.mesh_io import export_glb
    from nav_common.sim.settings import CameraSpec, EnvConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    console = Console()
    scenes = scene_library(args, "nav-demo")
    cfg = EnvConfig(camera=CameraSpec(args.res, args.res, rgb=True))
    with console.status(f"building {args.scene} (mesh, navigability grid)"):
        asset = scenes.get(args.scene)
    if args.export_glb:  # the scene as the simulator sees it: Y-up, per-face colours
        console.print(f"wrote {export_glb(asset.mesh, args.export_glb)}")
    grid = asset.grid
    rng = np.random.default_rng(args.seed)
    episodes = [sample_episode(grid, args.scene, rng, str(i), island=grid.largest_island()) for i in range(args.episodes)]
    big = topdown.map_image(grid)
    rows = []
    with Progress(console=console) as progress:
        task = progress.add_task("expert and random agent", total=len(episodes))
        for i, ep in enumerate(episodes):
            demo = demonstrate(ep, scenes, cfg)
            walk, rnd = random_walk(ep, scenes, cfg, rng)
            geo = DistanceField(grid, np.asarray(ep.goal_position)).path(np.asarray(ep.start_position))
            topdown.draw_path(big, grid, walk, RANDOM_PATH, thickness=1)
            topdown.draw_episode(big, grid, ep, geodesic_path=geo, expert_path=demo.positions, label=str(i))
            # What the expert saw: six frames evenly spaced along its trajectory.
            picks = np.linspace(0, len(demo.actions) - 1, 6).round().astype(int)
            strip = topdown.hstack([topdown.titled(np.vstack([topdown.depth_image(demo.obs["depth"][t], 160),
                                                              topdown.rgb_image(demo.obs["rgb"][t], 160)]), f"t={t}")
                                    for t in picks])
            cv2.imwrite(str(out / f"episode{i}_frames.png"), strip)
            rows.append({"episode": i, "geodesic": ep.geodesic_distance, "expert": demo.metrics, "random": rnd})
            progress.advance(task)
    cv2.imwrite(str(out / "topdown.png"), big)
    table = Table(title=f"{args.scene}: {grid.navigable_area(grid.largest_island()):.1f} m² navigable")
    for col in ("episode", "geodesic m", "expert SR", "expert SPL", "expert steps", "random SR", "random soft-SPL"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(str(r["episode"]), f"{r['geodesic']:.2f}", f"{r['expert']['success']:.0f}",
                      f"{r['expert']['spl']:.3f}", str(r["expert"]["steps"]), f"{r['random']['success']:.0f}",
                      f"{r['random']['soft_spl']:.3f}")
    console.print(table)
    summary = {"scene": args.scene, "episodes": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    console.print(f"wrote {out}/topdown.png, episode*_frames.png and summary.json")
    return summary


def parser() -> Parser:
    ap = Parser(prog="nav-demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/demo", help="folder for the PNGs and summary.json")
    ap.add_argument("--scene", default="proc://train/0?seed=0", help="a scene id (procedural or a mesh file)")
    ap.add_argument("--scene-dir", default=None, help="folder that mesh-file scene ids are relative to")
    add_scene_args(ap)
    ap.add_argument("--export-glb", metavar="FILE.glb", help="also write the scene mesh (Y-up, coloured) as binary glTF")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--camera", dest="res", type=int, default=128, metavar="N",
                    help="square camera of N x N pixels (nav-study's --camera)")
    ap.add_argument("--seed", type=int, default=0)
    add_alias(ap, "--res", "--camera")  # the old spelling
    return ap


def _main(argv) -> int:
    args = parser().parse_args(argv)
    if args.episodes < 1 or args.res < 1:
        raise UsageError("--episodes and --camera must be positive integers")
    run(args)
    return 0


def main(argv=None) -> int:
    """The console script: errors are one line (nav_common.cli.errors: 2 bad input, 1 internal, 130 Ctrl-C)."""
    return run_cli(_main, argv, prog="nav-demo")


if __name__ == "__main__":
    sys.exit(main())
