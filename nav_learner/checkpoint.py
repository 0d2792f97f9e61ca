"""Checkpoints: plain tensors and dicts through torch.save, read back with torch.load(weights_only=True).

Written atomically: a temp file in the same folder, flushed and fsync'ed, then os.replace, then the folder
fsync'ed - a learner killed at any instant leaves either the previous checkpoint or the new one, never a torn
file. Names are ckpt-<update:08d>.pt so the latest is the largest name.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import torch

_NAME = re.compile(r"^ckpt-(\d{8})\.pt$")


def path_for(folder: str | Path, update: int) -> Path:
    return Path(folder) / f"ckpt-{update:08d}.pt"


def save(folder: str | Path, update: int, state: dict) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    final = path_for(folder, update)
    tmp = folder / f".{final.name}.tmp-{os.getpid()}"
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    dfd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)
    return final


def latest(folder: str | Path) -> Path | None:
    folder = Path(folder)
    if not folder.is_dir():
        return None
    names = sorted(p.name for p in folder.iterdir() if _NAME.match(p.name))
    return folder / names[-1] if names else None


def load(path: str | Path) -> dict:
    """weights_only=True: tensors, dicts, lists, numbers and strings only - no code runs on load."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"checkpoint {path} is unreadable ({type(e).__name__}): delete it or pass another "
                         f"--out to start fresh") from None
