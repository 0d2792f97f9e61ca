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


def scene_library(mesh: trimesh.Trimesh, name: str = "room"):
    """A SceneLibrary holding `mesh` (with its nav grid) as scene `name`."""
    # lazy: only the tests that build scenes load the simulator
    from nav_common.sim.navgrid import build_navgrid
    from nav_common.sim.scenes import SceneAsset, SceneLibrary

    lib = SceneLibrary()
    lib.add(SceneAsset(name, mesh, build_navgrid(mesh)))
    return lib


@pytest.fixture(scope="module")
def room():
    """The 6 x 4 m box room as scene "room" (a test file may define its own `room`)."""
    return scene_library(box_room(6.0, 4.0))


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


# The fast tier (`pytest -m "not slow"`) leaves out what starts the whole service, trains to a bar or waits out
# real deadlines: these files as a whole (each test starts routers, learners and workers), tests marked
# `learning` or `soak`, and the single tests named here (each > ~15 s on 2 cores, measured from the suite's
# timeline). The full suite (CI) runs everything. SLOW_FILES are file names, wherever under tests/ they sit: names
# stay unique across the folders (pytest_configure below refuses a duplicate or a name that is gone).
SLOW_FILES = {"test_netns.py", "test_fuzz.py", "test_faults.py", "test_study_e2e.py", "test_study_datasets.py",
              "test_ranks.py", "test_service.py", "test_bench.py", "test_eval_connect.py", "test_nav_train.py",
              "test_paper_preset.py", "test_identity.py", "test_acl.py", "test_service_learning.py", "test_learning.py",
              "test_learning_ppo_bar.py", "test_learning_bc_bar.py",
              "test_service_rules.py", "test_dataset.py", "test_dataset_jobs.py", "test_scene_sets.py"}
SLOW_TESTS = {"test_same_rows_whatever_the_worker_count", "test_policy_preset_flag_then_overrides",
              "test_real_processes_one_line_and_exit_code", "test_augmented_bc_caches_each_split",
              "test_learner_path_with_device_cpu", "test_k8s_secret_files_are_zenoh_configs_with_the_acl",
              "test_fmm_matches_visibility_graph_oracle", "test_bc_learns_memory_task", "test_ppo_trains_on_train_and",
              "test_quantised_chunk_keeps_first_ratio_one", "test_nav_dataset_build_export_glb",
              "test_exactly_once_in_order_while", "test_nav_eval_watch_end_to_end", "test_trainer_rows_and_eval_curves",
              "test_nav_learner_refuses_cuda_without_one", "test_bad_input_is_one_line_and_exit_2"}


def pytest_configure(config):
    names = [p.name for p in Path(__file__).parent.rglob("test_*.py")]
    twice, gone = sorted({n for n in names if names.count(n) > 1}), sorted(SLOW_FILES - set(names))
    if twice or gone:
        raise pytest.UsageError(f"tests/: file names must be unique (twice: {twice}) and SLOW_FILES must exist (gone: {gone})")


# The suite runs on 2 cores as two pytest-xdist workers, each taking whole files (`--dist loadfile`, in
# pyproject) in collection order (`--no-loadscope-reorder`): the costliest files go first, so the run does not end
# with one worker alone on a long file. Most costly first, from the suite's `--durations` on 2 cores; any other
# file keeps its place after these.
HEAVY_FIRST = ("test_learning_ppo_bar.py", "test_paper_preset.py", "test_study_e2e.py", "test_identity.py",
               "test_service.py", "test_faults.py", "test_learning_bc_bar.py", "test_service_learning.py",
               "test_nav_train.py", "test_study_datasets.py", "test_soak.py", "test_netns.py", "test_service_rules.py",
               "test_fuzz.py", "test_bench.py", "test_dataset.py", "test_ranks.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's tests keep their order
    for item in items:
        name = item.name.split("[")[0]
        if (item.path.name in SLOW_FILES or item.get_closest_marker("learning") or item.get_closest_marker("soak")
                or any(name.startswith(t) for t in SLOW_TESTS)):
            item.add_marker(pytest.mark.slow)
