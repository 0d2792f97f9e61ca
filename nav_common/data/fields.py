"""Per-goal geodesic fields stored with a dataset, memory-mapped so that every process of a machine shares one copy.

Computing a goal's field (F=2 fast marching, 30-90 ms on a paper-sized scene) inside env.reset would dominate
training: at the paper's scale (4 scenes x 2000 train pairs, + train_aug) no in-process LRU stays warm. The
dataset build already computes each episode's field to record its geodesic, so it also keeps it:

    DIR/fields/{scene}.u16    every goal's GoalField.raw (uint16, little-endian, C order) back to back
    DIR/fields/{scene}.npz    the index: header (JSON: format, scene id, grid fingerprint, byte count),
                              goals [n, 3] (as the episode files store them), snapped goals [n, 3],
                              boxes [n, 6] (offset, i0, j0, h, w, island), steps [n] (metres per quantum)

The .u16 file is opened with np.memmap (read-only): the OS page cache holds one copy for all workers, and a
process touches only the pages of the goals it draws. Opening reads only the small indexes; a store built for
another navigation grid than the one a process loads (the scene or the grid code changed) is detected by the
grid's fingerprint at the first lookup of that scene, warned about in one line and bypassed (fields are then
computed as without a store); a damaged or truncated store is a DatasetError when opened.

    store = open_field_store("data/pointnav")          # None when the dataset has no fields/
    env = PointNavBatchEnv(cfg, n, source, scenes, fields=store)
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import warnings
import zipfile
from pathlib import Path

import numpy as np

from nav_common.data.dataset import scene_name
from nav_common.files import atomic_write
from nav_common.errors import DatasetError, SceneError
from nav_common.sim.geodesic import _SEED_RADIUS_CELLS, GoalField, goal_key
from nav_common.sim.navgrid import NavGrid
from nav_common.data.scene_files import verify_scenes
from nav_common.sim.scenes import resolve_scene_file

FORMAT = "navfleet-fields/1"
FIELDS_DIR = "fields"


def grid_fingerprint(grid: NavGrid) -> str:
    """What a stored field depends on: the grid's geometry, navigability and island labels, and the FMM setup."""
    h = hashlib.sha1()
    spec = grid.spec
    h.update(json.dumps([spec.x0, spec.z0, spec.cell, list(spec.shape), 2, _SEED_RADIUS_CELLS]).encode())
    h.update(np.ascontiguousarray(grid.navigable, np.bool_).tobytes())
    h.update(np.ascontiguousarray(grid.islands, np.int32).tobytes())
    return h.hexdigest()


class SceneFieldWriter:
    """Appends one scene's GoalFields to DIR/fields/{scene}.u16 as they are computed (bounded memory)."""

    def __init__(self, root: str | Path, scene_id: str, grid: NavGrid):
        self.dir = Path(root) / FIELDS_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self.scene_id, self.name, self.fingerprint = scene_id, scene_name(scene_id), grid_fingerprint(grid)
        self._tmp = self.dir / f".{self.name}.u16.{os.getpid()}.tmp"
        self._f = open(self._tmp, "wb")
        self._goals, self._snapped, self._boxes, self._steps = [], [], [], []
        self._seen: set[tuple] = set()
        self._offset = 0

    def add(self, goal, field: GoalField) -> None:
        key = goal_key(self.scene_id, goal)
        if key in self._seen:  # a goal shared by two episodes is stored once
            return
        self._seen.add(key)
        raw = np.ascontiguousarray(field.raw, "<u2")
        self._f.write(raw.tobytes())
        self._goals.append(key[1:])
        self._snapped.append(field.goal.tolist())
        self._boxes.append([self._offset, field.i0, field.j0, raw.shape[0], raw.shape[1], field.island])
        self._steps.append(field.step)
        self._offset += raw.size

    def close(self) -> Path:
        self._f.close()
        header = {"format": FORMAT, "scene_id": self.scene_id, "grid": self.fingerprint, "values": self._offset,
                  "fields": len(self._goals), "dtype": "<u2", "unreachable": 65535}
        arrays = {"header": np.array(json.dumps(header, sort_keys=True)),
                  "goals": np.array(self._goals, np.float64).reshape(-1, 3),
                  "snapped": np.array(self._snapped, np.float64).reshape(-1, 3),
                  "boxes": np.array(self._boxes, np.int64).reshape(-1, 6),
                  "steps": np.array(self._steps, np.float64)}
        os.replace(self._tmp, self.dir / f"{self.name}.u16")
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # deterministic bytes: the same episodes give the same store
        atomic_write(self.dir / f"{self.name}.npz", buf.getvalue())
        return self.dir / f"{self.name}.u16"

    def abort(self) -> None:
        self._f.close()
        self._tmp.unlink(missing_ok=True)


class _SceneFields:
    def __init__(self, index_path: Path):
        where = str(index_path)
        try:
            with np.load(index_path, allow_pickle=False) as z:
                header = json.loads(str(z["header"]))
                goals, snapped, boxes, steps = z["goals"], z["snapped"], z["boxes"], z["steps"]
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
            raise DatasetError(f"{where}: not a field store index ({type(e).__name__}); rebuild with nav-dataset build") from None
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise DatasetError(f"{where}: field store format {header.get('format') if isinstance(header, dict) else '?'!r}, "
                               f"expected {FORMAT!r}; rebuild with nav-dataset build")
        n = len(goals)
        if not (header.get("fields") == n == len(snapped) == len(boxes) == len(steps)) or boxes.shape[1:] != (6,):
            raise DatasetError(f"{where}: inconsistent field store index; rebuild with nav-dataset build")
        data_path = index_path.with_suffix(".u16")
        size = data_path.stat().st_size if data_path.is_file() else -1
        if size != 2 * int(header["values"]):
            raise DatasetError(f"{data_path}: {max(size, 0)} bytes, its index expects {2 * int(header['values'])} "
                               "(truncated or stale); rebuild with nav-dataset build")
        if n and int((boxes[:, 0] + boxes[:, 3] * boxes[:, 4]).max()) > int(header["values"]):
            raise DatasetError(f"{where}: a field lies outside {data_path.name}; rebuild with nav-dataset build")
        self.scene_id, self.fingerprint, self.path = header["scene_id"], header["grid"], data_path
        # A plain ndarray view of the map: slicing it per goal costs no copy and no memmap bookkeeping.
        self.data = np.memmap(data_path, dtype="<u2", mode="r").view(np.ndarray) if size > 0 else np.zeros(0, "<u2")
        self.snapped, self.boxes, self.steps = snapped, boxes, steps
        self.index = {goal_key(self.scene_id, g): k for k, g in enumerate(goals)}
        self.checked: dict[int, bool] = {}  # id(grid) -> fingerprint matches


class FieldStore:
    """Stored GoalFields of a dataset's scenes; `get` has FieldCache's signature and returns None for a goal
    it does not hold (the env then computes that one)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.scenes: dict[str, _SceneFields] = {}
        for p in sorted((self.root / FIELDS_DIR).glob("*.npz")):
            sf = _SceneFields(p)
            self.scenes[sf.scene_id] = sf
        # A view may name a scene by another path (nav_learner.study.data makes relative ids absolute): the file
        # stem finds it; the grid fingerprint still decides whether the stored fields apply.
        self.by_name = {scene_name(sid): sf for sid, sf in self.scenes.items()}

    def __len__(self) -> int:
        return sum(len(s.index) for s in self.scenes.values())

    @property
    def nbytes(self) -> int:
        return sum(s.data.nbytes for s in self.scenes.values())

    def get(self, scene_id: str, grid: NavGrid, goal) -> GoalField | None:
        sf = self.scenes.get(scene_id) or self.by_name.get(scene_name(scene_id))
        if sf is None:
            return None
        k = sf.index.get(goal_key(sf.scene_id, goal))
        if k is None:
            return None
        ok = sf.checked.get(id(grid))
        if ok is None:
            ok = sf.checked[id(grid)] = grid_fingerprint(grid) == sf.fingerprint
            if not ok:
                warnings.warn(f"{sf.path}: stored fields were built for another navigation grid of {scene_id} "
                              "(scene or grid code changed): computing fields instead; rebuild with nav-dataset build",
                              stacklevel=2)
        if not ok:
            return None
        off, i0, j0, h, w, island = (int(v) for v in sf.boxes[k])
        return GoalField(grid, sf.snapped[k], island, sf.data[off:off + h * w].reshape(h, w), i0, j0, float(sf.steps[k]))


def open_field_store(dataset_dir: str | Path) -> FieldStore | None:
    """The field store a dataset build wrote under DIR/fields/, or None when there is none. A dataset built on
    scene files is refused (DatasetError) when one of them changed since (nav_common.data.scene_files)."""
    root = Path(dataset_dir)
    if not (root / FIELDS_DIR).is_dir() or not any((root / FIELDS_DIR).glob("*.npz")):
        return None
    check_scene_files(root)
    return FieldStore(root)


def check_scene_files(root: str | Path) -> None:
    """Refuse a dataset whose recorded scene files changed; scenes not found where the build found them are
    left to the scene loader (a consumer may pass another scene dir)."""

    mpath = Path(root) / "dataset.json"
    try:
        manifest = json.loads(mpath.read_text()) if mpath.is_file() else {}
    except (OSError, ValueError):
        return  # not ours to judge here: nav-dataset check reports a damaged manifest
    records, scene_dir = manifest.get("scene_files") or {}, manifest.get("scene_dir")
    present = {}
    for sid, files in records.items():
        try:
            resolve_scene_file(sid, scene_dir)
        except SceneError:
            continue
        present[sid] = files
    verify_scenes(present, scene_dir, where=str(root))
