"""nav-study --dataset end to end on real scene files and a habitat episode file (tiny sizes), and on a
procedural set of a seed and families no other test uses."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nav_common.cli.dataset import main as dataset_main
from nav_common.data.dataset import dumps, read_split
from nav_learner.study.data import EVAL_SPLITS

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--train", "3", "--seen", "2", "--unseen", "2", "--aug", "2", "--max-geodesic", "6"]


def study(out: Path, *extra: str):
    # no expert evaluation and no path recording: these tests read neither (tests/study/test_study_e2e.py does),
    # and each is a nav-eval process more (paths: BC's final unseen-pair evaluation is made again with --paths)
    argv = [sys.executable, "-m", "nav_learner.study.cli", "--preset", "tiny", "--out", str(out), "--no-progress",
            "--no-expert_eval", "--no-record_paths", *extra]
    return subprocess.run(argv, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                          timeout=900)


def _check_results(out: Path, arms) -> dict:
    res = json.loads((out / "results.json").read_text())
    assert set(res["arms"]) == set(arms)
    for arm in arms:
        for split in EVAL_SPLITS:
            p = res["arms"][arm]["pooled"][split]["success"]
            assert 0.0 <= p["mean"] <= 1.0 and p["n"] >= 2
    assert (out / "report.md").is_file()
    return res


@pytest.mark.slow
def test_study_on_mesh_scenes_and_habitat_episodes(tmp_path, shared_data):
    """2 training scenes (habitat's test navmeshes, ids relative to --scene-dir), the unseen scenes taken from a
    habitat episode file on simple_room.glb (habitat's relative scene path): the study trains and evaluates."""
    from nav_common.sim.episode import sample_episode
    from nav_common.sim.scenes import SceneLibrary

    sid = "data/scene_datasets/habitat-test-scenes/simple_room.glb"
    grid = SceneLibrary(shared_data).get(sid).grid
    rng = np.random.default_rng(5)
    official = tmp_path / "val.json.gz"
    official.write_bytes(dumps([sample_episode(grid, sid, rng, str(i), island=grid.largest_island())
                                for i in range(3)]))
    data = tmp_path / "data"
    assert dataset_main(["build", "--out", str(data), "--scene-dir", str(shared_data), "--train-scenes",
                         "van-gogh-room.navmesh", "skokloster-castle.navmesh",
                         "--split-from", f"unseen_scenes={official}", *TINY]) == 0
    assert {e.scene_id for e in read_split(data, "unseen_scenes")} == {sid}
    out = tmp_path / "study"
    r = study(out, "--dataset", str(data), "--arms", "bc", "--bc_epochs", "1")
    assert r.returncode == 0, r.stderr[-2000:]
    _check_results(out, ["bc"])
    view_train = read_split(out / "views" / "all", "train")
    assert {e.scene_id for e in view_train} == {str((shared_data / s).resolve())
                                               for s in ("van-gogh-room.navmesh", "skokloster-castle.navmesh")}
    assert not (out / "data").exists()  # the study used the given folder, built nothing


@pytest.mark.slow
def test_study_on_a_procedural_set_of_other_families(tmp_path):
    """A procedural dataset built by nav-dataset with a seed no other test uses, warren training scenes and loft
    unseen scenes; nav-study --dataset runs on it."""
    data = tmp_path / "data"
    assert dataset_main(["build", "--out", str(data), "--scene-set-seed", "8117", "--seed", "8117",
                         "--scene-size", "0.5", "--train-family", "warren", "--val-family", "loft",
                         "--num-train-scenes", "2", "--num-val-scenes", "1", *TINY, "--unseen-scenes", "2"]) == 0
    m = json.loads((data / "dataset.json").read_text())
    assert m["scene_set"]["families"] == {"train": "warren", "val": "loft"}
    assert all("seed=8117" in s and s.endswith("style=warren") for s in m["scenes"]["train"])
    out = tmp_path / "study"
    r = study(out, "--dataset", str(data), "--arms", "bc", "--bc_epochs", "1")
    assert r.returncode == 0, r.stderr[-2000:]
    _check_results(out, ["bc"])
