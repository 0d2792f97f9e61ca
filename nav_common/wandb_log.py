"""Weights & Biases beside TensorBoard, opt-in (`--wandb PROJECT`): the same rows, one W&B run per process.

wandb is imported only when a run starts, so without the flag it is neither needed nor loaded. Its mode is
`--wandb_mode online|offline|disabled`; "auto" leaves it to wandb (WANDB_MODE, else online). Offline runs
are files only (no network): `wandb sync DIR/wandb/offline-run-*` uploads them later. Every row carries
its x (env steps) as the `env_steps` key rather than wandb's own step, which must only grow: the learner's
eval rows and nav-eval's checkpoints (a resumed run, a re-evaluation) are logged at earlier x too.
"""
from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path
from nav_common.cli.errors import one_line, UsageError

MODES = ("auto", "online", "offline", "disabled")
X = "env_steps"


def check(project: str | None, mode: str = "auto", flag: str = "--wandb") -> None:
    """A one-line ValueError for what cannot start; nothing is imported."""
    if mode not in MODES:
        raise ValueError(f"{flag}_mode {mode!r}: expected {', '.join(MODES)}")
    if project is not None and not project.strip():
        raise ValueError(f"{flag}: give a project name")
    if project and importlib.util.find_spec("wandb") is None:
        raise ValueError(f"{flag} {project}: the wandb package is not installed (pip install wandb)")


class WandbRun:
    """One wandb run; `log(x, row, prefix)` logs the finite numbers of `row` as prefix/key at x."""

    def __init__(self, project: str, mode: str = "auto", config: dict | None = None, folder: str | Path | None = None,
                 job_type: str | None = None, name: str | None = None):
        check(project, mode)
        import wandb

        # WANDB_DIR wins; else the run's own folder, so a run's W&B files live beside its tb/ and checkpoints
        folder = os.environ.get("WANDB_DIR") or (str(folder) if folder else None)
        if folder:
            Path(folder).mkdir(parents=True, exist_ok=True)
        try:
            self.run = wandb.init(project=project, mode=None if mode == "auto" else mode, config=config or {},
                                  dir=folder, job_type=job_type, name=name, reinit="create_new")
        except wandb.errors.Error as e:  # not logged in, no network, a bad project: what the user can fix

            raise UsageError(f"--wandb {project}: {one_line(e)} (or --wandb_mode offline: files only)") from None
        self.run.define_metric(X)
        self.run.define_metric("*", step_metric=X)

    def log(self, x: int, row: dict, prefix: str = "train") -> None:
        keys = {f"{prefix}/{k}": float(v) for k, v in row.items()
                if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}
        self.run.log({**keys, X: int(x)})

    def close(self) -> None:
        self.run.finish()
