"""Scene-loading flags shared by every CLI that reads scenes (nav-dataset show/check, nav-demo).

    --up-axis {y,z,auto}   up axis of mesh files (default auto: the axis with the most horizontal area)
    --drop-stray           drop geometry cut off from the scene by >= 10 m of empty space
    --max-grid-cells N     refuse navigability grids above N cells (default 20 M)
"""
from __future__ import annotations

import argparse
import warnings

from typing import TYPE_CHECKING

from nav_common.errors import SceneError, SceneWarning
from nav_common.sim.settings import MAX_GRID_CELLS, UP_AXES  # not the simulator: --help loads no trimesh

if TYPE_CHECKING:
    from nav_common.sim.scenes import SceneLibrary


def add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--up-axis", choices=UP_AXES, default="auto",
                   help="up axis of mesh-file scenes (auto: detected; procedural scenes and navmeshes are Y-up)")
    p.add_argument("--drop-stray", action="store_true",
                   help="drop parts of a mesh file cut off from the rest by >= 10 m of empty space")
    p.add_argument("--max-grid-cells", type=int, default=MAX_GRID_CELLS, metavar="N",
                   help=f"largest navigability grid to build (default {MAX_GRID_CELLS:,} cells)")


def scene_library(a: argparse.Namespace, prog: str) -> SceneLibrary:
    """A SceneLibrary with the flags of `add_scene_args` (and --scene-dir when the command has it).
    Scene warnings print as one line each ("PROG: warning: ..."), the CLI's promise for every message."""
    from nav_common.sim.scenes import SceneLibrary

    if a.max_grid_cells < 1:
        raise SceneError(f"--max-grid-cells must be positive, got {a.max_grid_cells}")
    _one_line_scene_warnings(prog)
    return SceneLibrary(getattr(a, "scene_dir", None), a.up_axis, drop_stray=a.drop_stray, max_cells=a.max_grid_cells)


def _one_line_scene_warnings(prog: str) -> None:
    """SceneWarnings print as "PROG: warning: ..." (no source line); other warnings keep Python's format."""
    fmt = getattr(warnings.formatwarning, "_fallback", warnings.formatwarning)

    def one_line(message, category, *args, **kw):
        if issubclass(category, SceneWarning):
            return f"{prog}: warning: {str(message).splitlines()[0]}\n"
        return fmt(message, category, *args, **kw)

    one_line._fallback = fmt
    warnings.formatwarning = one_line
