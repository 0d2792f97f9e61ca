"""The console output nav-dataset's subcommands share: version, progress bars, split tables (rich, imported
only when something is printed, so `--help` stays cheap)."""
from __future__ import annotations

import os
from pathlib import Path
from importlib.metadata import version


def navfleet_version() -> str:
    try:
        return version("navfleet")
    except Exception:  # not installed (running from a checkout)
        return "unknown"


def progress_bar():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=make_console(stderr=True), transient=False)


def make_console(stderr: bool = False):
    from rich.console import Console
    return Console(stderr=stderr, width=max(100, int(os.environ.get("COLUMNS", "0") or 0)))


def split_bytes(split_dir: Path) -> str:
    n = sum(f.stat().st_size for f in split_dir.rglob("*.json.gz"))
    return f"{n / 1024:.1f} KiB"


def print_splits(title, splits, problems, extra_col=None) -> None:
    import numpy as np

    from rich.table import Table
    t = Table(title=title)
    for c in ("split", "episodes", "scenes", "mean geodesic (m)", *(extra_col[:1] if extra_col else ()), "problems"):
        t.add_column(c, justify="left" if c == "split" else "right")
    for s, eps in splits.items():
        geo = [e.geodesic_distance for e in eps if e.geodesic_distance is not None]
        row = [s, str(len(eps)), str(len({e.scene_id for e in eps})), f"{np.mean(geo):.2f}" if geo else "-"]
        if extra_col:
            row.append(extra_col[1](s))
        n = problems.get(s, 0)
        row.append(f"[red]{n}[/red]" if n else "0")
        t.add_row(*row)
    make_console().print(t)
