import os
from pathlib import Path

import pytest
import torch
import trimesh

torch.set_num_threads(1)  # the suite runs on 2 cores; keep torch from oversubscribing them
os.environ.setdefault("OMP_NUM_THREADS", "1")

# PPO's first-minibatch ratio is exactly 1 in exact arithmetic. An actor's [1, N] forward and the learner's [T, n]
# forward may pick different BLAS/oneDNN kernels on another CPU (AMD vs Intel), so "actors and learner agree" means
# agreement to float32 rounding, never bit equality.
RATIO_TOL = 1e-5

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
HABITAT_DATA = SHARED / "data" / "habitat"


def box_room(width: float = 6.0, depth: float = 4.0, height: float = 2.5, wall: float = 0.1, boxes=()) -> trimesh.Trimesh:
    """An axis-aligned room centred at the origin: floor top at y=0, walls' inner faces at +-width/2, +-depth/2.
    `boxes` = [(cx, cz, sx, sz, h)] furniture boxes standing on the floor."""
    T = trimesh.transformations.translation_matrix
    w, d = width + 2 * wall, depth + 2 * wall
    parts = [trimesh.creation.box((w, 0.1, d), T([0, -0.05, 0])), trimesh.creation.box((w, 0.1, d), T([0, height + 0.05, 0]))]
    for sx in (-1, 1):
        parts.append(trimesh.creation.box((wall, height, d), T([sx * (width + wall) / 2, height / 2, 0])))
    for sz in (-1, 1):
        parts.append(trimesh.creation.box((w, height, wall), T([0, height / 2, sz * (depth + wall) / 2])))
    for cx, cz, sx, sz, h in boxes:
        parts.append(trimesh.creation.box((sx, h, sz), T([cx, h / 2, cz])))
    return trimesh.util.concatenate(parts)


def assert_one_line(exc: pytest.ExceptionInfo, *words: str) -> None:
    """A user-facing error: one short line that names what was wrong."""
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) < 300, msg
    for w in words:
        assert w in msg, msg


@pytest.fixture
def shared_data() -> Path:
    if not HABITAT_DATA.is_dir():
        pytest.skip(f"shared habitat data not found at {HABITAT_DATA}")
    return HABITAT_DATA
