"""A LEARNING BAR through the real service at its defaults: `nav-train` (nav-learner, the zenoh router, at policy
lag 1; nav-actor --workers 2 with 8 envs each; nav-eval --watch as the evaluator) as real processes on a free
loopback port, every algorithm setting nav-train's own. The test's are the problem: a small walled room, its
pairs, a 60-step cap and the env-step budget. The bar reads nav-eval's eval.jsonl (not the learner's numbers) and
sets beside it, on the same held-out pairs, the blind GoalHeadingController (tests/agent/test_learning.py) and the
trained policy with depth zeroed: what the service learned must need sight.

The room `proc://room/3?w=4&d=3&wall=1`: two 2 x 3 m halves, the inner wall's 0.8 m doorway at z = 0.55 (off-centre). Held-out
pairs start and end on opposite sides, the straight line blocked (geodesic / Euclidean >= 1.3). The 60-step cap
(~2x a sighted path) leaves little time to feel along the wall for the doorway: with 150 steps the trained policy
did about as well with depth zeroed (0.40 vs 0.42 at 50K, in-process trainer), so that bar would not show sight.

Measured (nav-eval's held-out success, actions sampled; this 2-core box at load 4-7, the suite running beside):
  100K env steps (98 updates): seed 0 0.30, 0.25, 0.30 (three runs: the service is not bit-reproducible), seed 1 0.38,
  seed 2 0.45; at 60K 0.30 / 0.33 / 0.20 (too close to a bar; the single-process walled-room bar needs 300K steps
  for 0.8). Depth zeroed (in-process, same pairs, the 100K policies): 0.05, 0.05, 0.05 (seed 0), 0.03 (seed 2). The blind
  controller: 0.03. A 100-step cap or pairs up to 2.5 m learned no faster (seed 0: 0.28 / 0.35 at 80K). So the bar
  is 0.15: 5x the blind controller, 0.6x the lowest run. Wall time: 160-272 s at load 5-7 (~225 CPU-s).
"""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tests.agent.test_learning import GoalHeadingController, ZeroDepth, euclid
from tests.service.test_nav_train import reap, rows, wait_gone

from nav_common.agent.checkpoint import list_checkpoints, load_checkpoint, policy_from_checkpoint
from nav_common.agent.evaluate import evaluate
from nav_common.config import from_dict
from nav_common.data.dataset import write_split
from nav_common.data.splits import PairIndex
from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import EpisodeRules
from nav_common.sim.scenes import SceneLibrary
from nav_learner.local_trainer import sample_episodes

ROOT = Path(__file__).resolve().parents[2]
ROOM = "proc://room/3?w=4&d=3&wall=1"
MAX_STEPS, TRAIN_PAIRS, HELD_PAIRS, MAX_GEODESIC = 60, 100, 40, 3.0
STEPS, SEED = 100_000, 0
BAR, BLIND_MAX = 0.15, 0.1  # nav-eval's held-out success must reach BAR; the blind controller stay <= it


def walled_split(scenes: SceneLibrary):
    """TRAIN_PAIRS training pairs by habitat's rules; HELD_PAIRS held-out pairs across the wall, none within 0.1 m
    of a training pair, their straight line blocked."""
    rules = EpisodeRules(max_geodesic=MAX_GEODESIC)
    train = sample_episodes(scenes, [ROOM], TRAIN_PAIRS, seed=0, prefix="train", rules=rules)
    index = PairIndex()
    for ep in train:
        index.add(ep.scene_id, ep.start_position, ep.goal_position)
    held = [ep for ep in sample_episodes(scenes, [ROOM], 400, seed=1, prefix="held", rules=rules)
            if np.sign(ep.start_position[0]) != np.sign(ep.goal_position[0])
            and ep.geodesic_distance >= 1.3 * euclid(ep)
            and index.find(ep.scene_id, ep.start_position, ep.goal_position) is None][:HELD_PAIRS]
    assert len(held) == HELD_PAIRS
    return train, held


def nav_train(out: Path, data: Path, seed: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    return subprocess.Popen(
        [sys.executable, "-m", "nav_learner.nav_train", "--out", str(out), "--dataset", str(data),
         "--steps", str(STEPS), "--minutes", "0", "--seed", str(seed), "--eval-every", "0", "--no-dashboard",
         "--env.max_steps", str(MAX_STEPS)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.mark.slow
@pytest.mark.learning
def test_learning_bar_through_the_service_at_its_defaults(tmp_path):
    scenes = SceneLibrary()
    train, held = walled_split(scenes)
    data, out = tmp_path / "data", tmp_path / "run"
    for split, eps in (("train", train), ("seen_pairs", train[:HELD_PAIRS]), ("unseen_pairs", held)):
        write_split(data, split, eps)
    p = nav_train(out, data, SEED)
    try:
        _, stderr = p.communicate(timeout=900)
        assert p.returncode == 0, stderr[-3000:]
        assert wait_gone(out) == []
    finally:
        reap(p, out)
    log = rows(out / "log.jsonl")
    assert log[-1]["env_steps"] >= STEPS and all(r["live_workers"] == 2 for r in log)
    assert {r["policy_lag"] for r in log[1:]} == {1}  # the service's default lag, every update after the first
    step, path = list_checkpoints(out / "checkpoints")[-1]
    final = [r for r in rows(out / "eval.jsonl") if r["step"] == step and r["split"] == "unseen_pairs"]
    assert len(final) == 1 and final[0]["episodes"] == HELD_PAIRS, rows(out / "eval.jsonl")
    learned = final[0]["success"]  # nav-eval's number: actions sampled, every held-out pair once

    ckpt = load_checkpoint(path)
    env = from_dict(EnvConfig, ckpt.env_config)
    assert env.max_steps == MAX_STEPS
    policy = policy_from_checkpoint(ckpt)
    blind = evaluate(GoalHeadingController(), held, scenes, env)["success"]
    sight = evaluate(policy, held, scenes, env, seed=SEED)["success"]
    no_depth = evaluate(ZeroDepth(policy), held, scenes, env, seed=SEED)["success"]
    print(f"service, {log[-1]['env_steps']} env steps / {len(log)} updates: nav-eval held-out success {learned:.2f} "
          f"(in-process {sight:.2f}, depth zeroed {no_depth:.2f}); blind controller {blind:.2f}")
    assert learned >= BAR and blind <= BLIND_MAX
    assert no_depth <= 0.5 * sight  # without sight it loses at least half of its success (measured: ~90 %)
