"""nav-study end to end on the tiny preset, through the real service (nav-train: learner + actors + nav-eval):
every output with its structure, a rerun that skips finished arms, and an arm killed mid-training (its process
groups SIGKILLed) that resumes from its last checkpoint, then continues further when its budget grows."""
from __future__ import annotations

import gzip
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nav_common.agent.checkpoint import list_checkpoints
from nav_learner.study import coverage
from nav_learner.study.data import EVAL_SPLITS

ROOT = Path(__file__).resolve().parents[2]


def study(out: Path, *extra: str, popen: bool = False, preset: bool = True):
    argv = [sys.executable, "-m", "nav_learner.study.cli", *(["--preset", "tiny"] if preset else []), "--out",
            str(out), "--no-progress", *extra]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if popen:
        return subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                start_new_session=True)
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    """The tiny dataset built once (by nav-study's own builder), copied into each test's study folder."""
    from nav_learner.study.config import StudyConfig
    from nav_learner.study.data import build_dataset
    from nav_common.config import from_dict

    out = tmp_path_factory.mktemp("tiny-data")
    build_dataset(from_dict(StudyConfig, {"preset": "tiny", "out": str(out)}), log=lambda *a: None)
    return out / "data"


def test_tiny_study_end_to_end_and_rerun_skips(tmp_path, tiny_data):
    out = tmp_path / "study"
    shutil.copytree(tiny_data, out / "data", symlinks=True)
    r = study(out, "--arms", "ppo", "bc_noisy")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "results.json").read_text())
    assert set(res["arms"]) == {"ppo", "bc_noisy"}
    for arm in ("ppo", "bc_noisy"):
        a = res["arms"][arm]
        for split in EVAL_SPLITS:
            for m in ("success", "spl"):
                p = a["pooled"][split][m]
                assert 0.0 <= p["ci"][0] <= p["mean"] <= p["ci"][1] <= 1.0 and p["n"] >= 3 and p["seeds"] == 1
                assert set(p["per_seed"]["0"]) == {"mean", "ci", "n"}
            assert a["curves"]["0"]["eval"][split], f"{arm}: no learning curve on {split}"
        run = out / "runs" / arm / "seed0"
        done = json.loads((run / "done.json").read_text())
        assert Path(done["checkpoint"]) == list_checkpoints(run / "checkpoints")[-1][1]
        # the budget actually reached, in the arm's units, and the plateau evidence
        reached = done["reached"]
        if arm == "ppo":
            assert reached["env_steps"] >= 32 and reached["updates"] >= 2 and done["budget_unit"] == "env steps"
        else:
            assert reached["epochs"] == 2 and reached["env_steps"] == 0 and reached["gradient_steps"] > 0
        assert done["convergence"]["k"] == 3 and "reason" in done["convergence"]
        final = int(Path(done["checkpoint"]).stem.split("-")[1])
        assert done["convergence"]["last_steps"][-1] == final  # the plateau test saw the final checkpoint
        ps = a["per_seed"]["0"]
        assert ps["last_k_steps"] and len(ps["last_k_steps"]) <= 3 and ps["wall_s"] > 0
    learner_cfg = json.loads((out / "runs" / "bc_noisy" / "seed0" / "config.json").read_text())
    assert learner_cfg["train"]["bc"]["demo_noise"] == 0.2 and learner_cfg["train"]["algo"] == "bc"
    assert [v["id"] for v in res["verdicts"]] == ["1", "2", "3", "4", "5", "5b"]
    assert all(v["verdict"].startswith("inconclusive (") for v in res["verdicts"])  # tiny: arms missing, one seed
    assert set(res["expert_gap"]) == set(EVAL_SPLITS)  # the expert was evaluated (claim 4's margin)
    with gzip.open(out / "results.json.gz", "rt") as f:
        full = json.load(f)
    # the mechanism's coverage: ppo's actors recorded its training paths, its final unseen-pair evaluation its paths
    run = out / "runs" / "ppo" / "seed0"
    assert (run / "paths" / "w0.jsonl").stat().st_size > 0
    assert (run / "eval" / f"{Path(json.loads((run / 'done.json').read_text())['checkpoint']).stem}"
            "-unseen_pairs.paths.jsonl.gz").is_file()
    cov = res["mechanism"]["coverage"]
    assert cov["params"] == {"radius_m": 0.15, "min_points": 4, "direction": "forward",
                             "max_library_points": 2_000_000, "split": "unseen_pairs"}
    assert set(cov["arms"]) == {"ppo"}  # bc_noisy is not a coverage arm
    seed0 = cov["arms"]["ppo"]["per_seed"]["0"]
    if seed0["n"] == 0:
        assert seed0["note"] == "no successful episodes on unseen_pairs"
    else:
        libs = seed0["libraries"]
        assert set(libs) == {"own_rollouts", "own_rollouts_sized", "expert"}
        for v in libs.values():
            assert v["n"] == seed0["n"] and 0.0 <= v["coverage"] <= 1.0 and v["fragments"] >= 0 and v["longest"] >= 0
        size = seed0["library_size"]
        assert size["own_rollouts"]["episodes"] > 0 and size["expert"]["episodes"] == 12 and not size["subsampled"]
        assert size["own_rollouts_sized"]["points"] <= size["expert"]["points"]
    assert "| ppo | expert |" in (out / "report.md").read_text() or seed0["n"] == 0
    # the libraries from the real run (whatever the tiny policy's successes): the expert's own training paths are
    # one fragment each of the expert library; the recorded training episodes are the run's and move in steps
    rec = json.loads((run / "done.json").read_text())
    expert, own = coverage.expert_library(Path(rec["view"]), run), coverage.rollout_library(run)
    assert sum(map(len, expert.values())) == 12 and set(own) <= set(expert) and own
    libs = {s: coverage.Library(t) for s, t in expert.items()}
    stats = coverage.measure([(s, q) for s, t in expert.items() for q in t], libs, 0.15, 4)
    assert all(r["coverage"] == 1.0 and r["fragments"] == 1 for r in stats if r["points"] >= 4)
    assert all(np.all(np.hypot(*np.diff(q, axis=0).T) <= 0.265) for t in own.values() for q in t)
    rows = full["rows"]["ppo"]["0"]["unseen_pairs"]
    assert len(rows) == res["arms"]["ppo"]["pooled"]["unseen_pairs"]["success"]["n"]
    assert all("|" in k and 0.0 <= r["success"] <= 1.0 for k, r in rows.items())
    report = (out / "report.md").read_text()
    for head in ("## compr", "## aug_bc", "## ablate_scenes", "## Verdicts", "## Convergence and budgets",
                 "## Diagnostics", "## Mechanism", "## Distribution shift", "## Learning curves", "Deviations"):
        assert head in report
    assert "0.968" in report  # the paper's number beside ours
    assert "shift train -> unseen_scenes:" in report and res["distribution_shift"]["summary"]["shift"]
    for png in ("compr", "aug_bc", "ablate_scenes", "proposals", "curves-ppo", "curves-bc_noisy"):
        assert (out / "figures" / f"{png}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --report-only with no preset reads the study's own saved config, not the default (small) one
    (out / "results.json").unlink()
    r = study(out, "--report-only", preset=False)
    assert r.returncode == 0, r.stderr
    again = json.loads((out / "results.json").read_text())
    assert again["settings"]["bootstrap"] == 200 and again["settings"]["plateau_k"] == 3
    assert set(again["arms"]) == {"ppo", "bc_noisy"}
    # a rerun trains nothing: both arms are finished (nav-train's log is not touched)
    logs = {a: (out / "runs" / a / "seed0" / "nav-train.log").stat().st_mtime_ns for a in ("ppo", "bc_noisy")}
    r = study(out, "--arms", "ppo", "bc_noisy")
    assert r.returncode == 0, r.stderr
    assert logs == {a: (out / "runs" / a / "seed0" / "nav-train.log").stat().st_mtime_ns for a in logs}
    # packs (nav_learner.study.archive): unpacked into a fresh folder, the runs report the same numbers and a rerun
    # there trains nothing (the packs carry no checkpoints); a study with other training settings refuses them
    packs, other = tmp_path / "packs", tmp_path / "elsewhere"
    r = study(out, "--arms", "ppo", "bc_noisy", "--pack", str(packs))
    assert r.returncode == 0, r.stderr
    assert sorted(str(p.relative_to(packs)) for p in packs.rglob("*.tar.xz")) == [
        "expert/seed0.tar.xz", "runs/bc_noisy/seed0.tar.xz", "runs/ppo/seed0.tar.xz"]
    wrong = study(tmp_path / "wrong", "--arms", "ppo", "--ppo_lr", "0.01", "--unpack", str(packs))
    assert wrong.returncode == 2 and "trained with ppo_lr=" in wrong.stderr and "Traceback" not in wrong.stderr
    assert not (tmp_path / "wrong" / "runs").exists()
    shutil.copytree(tiny_data, other / "data", symlinks=True)
    r = study(other, "--arms", "ppo", "bc_noisy", "--unpack", str(packs))
    assert r.returncode == 0, r.stderr
    assert not (other / "runs" / "ppo" / "seed0" / "checkpoints").exists()
    r = study(other, "--arms", "ppo", "bc_noisy")
    assert r.returncode == 0, r.stderr
    assert not (other / "runs" / "ppo" / "seed0" / "checkpoints").exists()  # skipped: nothing was trained
    moved = json.loads((other / "results.json").read_text())
    for arm in ("ppo", "bc_noisy"):
        for split in EVAL_SPLITS:
            assert moved["arms"][arm]["pooled"][split]["success"]["mean"] == again["arms"][arm]["pooled"][split][
                "success"]["mean"]  # the same per-episode rows, read from the new folder
    assert [v["verdict"] for v in moved["verdicts"]] == [v["verdict"] for v in again["verdicts"]]
    assert moved["mechanism"]["coverage"]["arms"]["ppo"] == again["mechanism"]["coverage"]["arms"]["ppo"]


def _groups_of_run(run: Path) -> set[int]:
    """Process groups of nav-train's children for this run (they carry its marker in their environment)."""
    marker = f"NAVFLEET_TRAIN_RUN={run.resolve()}:".encode()
    groups = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            if marker in Path(f"/proc/{pid}/environ").read_bytes():
                groups.add(os.getpgid(int(pid)))
        except (OSError, ProcessLookupError):
            pass
    return groups


def test_killed_arm_resumes_from_its_last_checkpoint(tmp_path, tiny_data):
    out = tmp_path / "study"
    shutil.copytree(tiny_data, out / "data", symlinks=True)
    # 12 updates of 16 steps; no expert evaluation and no path recording: this test reads neither (the first test
    # does), and each costs a nav-eval process (paths: the final unseen-pair evaluation is made again with --paths)
    args = ("--arms", "ppo", "--ppo_steps", "192", "--ppo_checkpoint_every", "2", "--no-expert_eval",
            "--no-record_paths")
    run = out / "runs" / "ppo" / "seed0"
    p = study(out, *args, popen=True)
    try:
        deadline = time.monotonic() + 240
        while len(list_checkpoints(run / "checkpoints")) < 2 and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.2)
        assert p.poll() is None, "the study ended before it could be interrupted"
        groups = _groups_of_run(run)
        os.killpg(p.pid, signal.SIGKILL)  # nav-study and nav-train: as if the machine had gone
        for g in groups:
            os.killpg(g, signal.SIGKILL)
        p.wait(30)
        before = len((run / "log.jsonl").read_text().splitlines())
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert not (run / "done.json").exists()
    time.sleep(0.5)
    last = list_checkpoints(run / "checkpoints")[-1][0]
    assert 2 <= last < 12
    r = study(out, *args)
    assert r.returncode == 0, r.stderr
    done = json.loads((run / "done.json").read_text())
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines() if x.strip()]
    updates = [row["update"] for row in rows if "update" in row]
    assert updates[before] == last + 1  # the second attempt continued from the newest checkpoint, not from 0
    assert updates[before:] == list(range(last + 1, 13)) and updates[:before] == list(range(1, before + 1))
    assert Path(done["checkpoint"]).name == "ckpt-000012.pt"
    assert json.loads((run / "config.json").read_text())["service"]["resume"] is True
    # a larger budget later continues the finished arm from its final checkpoint (budgets are cumulative)
    r = study(out, "--arms", "ppo", "--ppo_steps", "224", "--ppo_checkpoint_every", "2", "--no-expert_eval",
              "--no-record_paths")
    assert r.returncode == 0, r.stderr
    updates = [json.loads(x)["update"] for x in (run / "log.jsonl").read_text().splitlines() if x.strip()]
    assert updates[-3:] == [12, 13, 14]
    assert Path(json.loads((run / "done.json").read_text())["checkpoint"]).name == "ckpt-000014.pt"
