"""Resume safety and checkpoint retention for the learner's run folder (<out>/checkpoints).

- `--service.resume auto`: resume when the folder holds a checkpoint, start fresh otherwise (what a launch file
  that may be requeued or rescheduled wants). Bare `--service.resume` still demands a checkpoint.
- Starting fresh into a folder that holds checkpoints is refused unless asked with `--no-service.resume`
  (Sample Factory's --restart_behavior: a rerun of the same command must not silently overwrite a run).
- `--service.keep_checkpoints N` (nav-train --keep-checkpoints N): after each save, delete checkpoints beyond
  the newest N, but never one nav-eval has not evaluated yet (it is not in any eval/state-*.json "done").
"""
from __future__ import annotations

import json
from pathlib import Path

AUTO = "auto"


def split_resume_auto(argv: list[str]) -> tuple[list[str], bool]:
    """argv with `--service.resume auto` / `--service.resume=auto` turned into a plain `--service.resume`
    (the flag is a bool to argparse), and whether auto was asked for."""
    out, auto, i = [], False, 0
    while i < len(argv):
        a = argv[i]
        if a == "--service.resume=" + AUTO:
            out.append("--service.resume")
            auto = True
        elif a == "--service.resume" and i + 1 < len(argv) and argv[i + 1] == AUTO:
            out.append(a)
            auto, i = True, i + 1
        else:
            out.append(a)
        i += 1
    return out, auto


def resolve_resume(svc, argv: list[str], auto: bool) -> None:
    """Set svc.resume from the folder's contents; ValueError (one line, naming real flags) when it cannot go on."""
    from nav_common.agent.checkpoint import list_checkpoints  # lazy: --help reaches this module; no torch

    folder = Path(svc.out) / "checkpoints"
    found = list_checkpoints(folder)
    if auto:
        svc.resume = bool(found)
    elif svc.resume and not found:
        raise ValueError(f"--service.resume: no checkpoint in {folder} (drop --service.resume to start fresh, or "
                         "use --service.resume auto to resume only when there is one)")
    elif not svc.resume and found and "--no-service.resume" not in argv:
        raise ValueError(f"{folder} already holds {len(found)} checkpoint(s) (newest {found[-1][1].name}): add "
                         "--service.resume (or --service.resume auto) to continue that run, --no-service.resume to "
                         "start fresh over it, or choose another --service.out")


def evaluated_steps(out: Path) -> set[int]:
    """Steps some nav-eval --watch has finished (any settings): eval/state-*.json "done" keys."""
    steps: set[int] = set()
    for f in (Path(out) / "eval").glob("state-*.json"):
        try:
            steps |= {int(k) for k in json.loads(f.read_text()).get("done", {})}
        except (OSError, ValueError, AttributeError):
            continue  # a state file being replaced or damaged: keep everything rather than guess
    return steps


def prune_checkpoints(out: str | Path, keep: int, evaluated: set[int] | None = None) -> list[Path]:
    """Delete checkpoints of <out>/checkpoints beyond the newest `keep` (0: keep all) that nav-eval has
    evaluated. Returns the deleted paths."""
    from nav_common.agent.checkpoint import list_checkpoints

    if keep <= 0:
        return []
    found = list_checkpoints(Path(out) / "checkpoints")
    done = evaluated_steps(Path(out)) if evaluated is None else evaluated
    gone = []
    for step, path in found[:-keep]:
        if step in done:
            path.unlink(missing_ok=True)
            gone.append(path)
    return gone
