"""The paper preset (DD-PPO's ResNet-50 + 2-layer LSTM-512) really runs: nav-train --policy.preset paper and
nav-study --preset paper start, train a few updates and evaluate on CPU with tiny step counts (64x64, the
smallest camera ResNet-50 takes), through the real service (learner, actor workers, nav-eval)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from nav_common.agent.checkpoint import list_checkpoints
from nav_common.agent.policy import PolicyConfig

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
PAPER = PolicyConfig.PRESETS["paper"]


def _is_paper_net(policy: dict) -> None:
    for k, v in PAPER.items():  # resnet50, lstm, 2 layers, hidden 512, visual 512
        assert policy[k] == v, (k, policy[k], v)
    assert policy["depth"] == [64, 64]


@pytest.mark.slow
def test_nav_train_policy_preset_paper_trains_and_evaluates(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "nav_learner.nav_train", "--out", str(out), "--workers", "1",
                        "--envs", "2", "--pairs", "10", "--eval-pairs", "2", "--eval-every", "0",
                        "--policy.preset", "paper", "--env.camera.width", "64", "--env.camera.height", "64",
                        "--policy.depth", "64", "64", "--env.max_steps", "10", "--ppo.rollout_steps", "4",
                        "--ppo.epochs", "1", "--steps", "16", "--minutes", "10", "--no-dashboard"],
                       capture_output=True, text=True, timeout=900, env=ENV)
    assert r.returncode == 0, r.stderr[-2000:]
    _is_paper_net(json.loads((out / "config.json").read_text())["train"]["policy"])  # not the benchmark's 128
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [x["update"] for x in rows if "policy_loss" in x][-1] == 2  # 16 steps = 2 updates of 4 x 2
    assert list_checkpoints(out / "checkpoints")
    evals = [json.loads(x) for x in (out / "eval.jsonl").read_text().splitlines()]
    assert evals and 0.0 <= evals[-1]["success"] <= 1.0


@pytest.mark.slow
def test_nav_study_preset_paper_runs_its_network_with_tiny_counts(tmp_path):
    out = tmp_path / "study"
    tiny = ["--scene_size", "0.5", "--num_train_scenes", "2", "--num_val_scenes", "1", "--train", "6",
            "--seen_pairs", "3", "--unseen_pairs", "3", "--train_aug", "4", "--unseen_scenes", "4",
            "--max_geodesic", "2.5", "--camera", "64", "--max_steps", "24", "--workers", "1", "--envs", "2",
            "--rollout_steps", "8", "--ppo_epochs", "1", "--ppo_steps", "16", "--minutes", "5",
            "--ppo_checkpoint_every", "0", "--bootstrap", "200", "--learner_threads", "1", "--eval_workers", "1",
            # no budget extension and no extra final evaluations (the preset's own are for a cluster); no expert
            # evaluation and no path recording (nothing here reads them; paths: unseen_pairs evaluated again)
            "--cap_factor", "1", "--no-greedy_eval", "--extra_eval_seeds", "0", "--no-expert_eval",
            "--no-record_paths"]
    # --ppo_steps 16 = one update of 8 steps x 2 envs; --ppo_checkpoint_every 0: its one checkpoint is the final
    # one (none of the untrained start), for the study to evaluate on every split
    r = subprocess.run([sys.executable, "-m", "nav_learner.study.cli", "--preset", "paper", "--out", str(out),
                        "--no-progress", "--arms", "ppo", "--seeds", "0", *tiny],
                       capture_output=True, text=True, timeout=1200, env=ENV)
    assert r.returncode == 0, r.stderr[-2000:]
    run = out / "runs" / "ppo" / "seed0"
    cfg = json.loads((run / "config.json").read_text())
    _is_paper_net(cfg.get("train", cfg)["policy"])
    res = json.loads((out / "results.json").read_text())
    assert "ppo" in res["arms"] and list_checkpoints(run / "checkpoints")
