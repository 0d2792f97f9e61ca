"""LEARNING BAR: PPO learns the walled room (tests/agent/test_learning.py) and what it learns needs sight.

Runs by default (CI too): the proof that PPO learns through this code. Deselect with `pytest -m "not learning"`.
Budget and the numbers it reached, on the 50 held-out pairs across the wall, actions sampled, 100-step cap, 40x40
depth, GRU-128, 200 training pairs (habitat's rules), 16 envs x 64 steps, 2 epochs x 4 minibatches, lr 1e-3
annealed:

  150K env steps (146 updates, ~150 CPU-s of training): success 0.68 (seed 2, asserted) / 0.66 (seed 0), SPL
      0.56 / 0.57; with depth zeroed at evaluation 0.00 for both; the blind GoalHeadingController 0.00.
  Longer, for reference: 200K gave 0.88 / 0.86 / 0.82 / 0.84 for seeds 0-3 (0.80 for seed 2 on another kernel
      path) and 300K passed 0.8; the bar here is set with a margin of ~0.15 under the measured value, which is
      what a 150K budget buys in a suite that must stay short.
"""
import pytest

from nav_common.agent.evaluate import evaluate
from nav_learner.local_trainer import train_ppo
from nav_learner.train_config import TrainConfig
from tests.agent.test_learning import (BLIND_MAX, WALLED, GoalHeadingController, ZeroDepth,  # noqa: F401
                                      bar_env, bar_policy, bar_ppo, scenes, walled_pairs)

PPO_SEED, PPO_STEPS = 2, 150_000
PPO_BAR = 0.5  # measured 0.68 (seed 2) / 0.66 (seed 0) at 150K; blind and depth-zeroed 0.00


@pytest.fixture(scope="module")
def walled_ppo(scenes, walled_pairs):
    cfg = TrainConfig(seed=PPO_SEED, num_envs=16, total_env_steps=PPO_STEPS, anneal_lr=True, scenes=[WALLED],
                      progress=False, torch_threads=1, env=bar_env(), policy=bar_policy(critic=True), ppo=bar_ppo())
    return train_ppo(cfg, walled_pairs[0], scenes)


@pytest.mark.learning
def test_learning_bar_ppo_walled_room_heldout_pairs(scenes, walled_pairs, walled_ppo):
    policy, history = walled_ppo
    held = walled_pairs[1]
    sampled = evaluate(policy, held, scenes, bar_env(), deterministic=False, seed=0)
    blind = evaluate(GoalHeadingController(), held, scenes, bar_env())
    print(f"PPO {history[-1]['env_steps']} env steps / {len(history)} updates: held-out success "
          f"{sampled['success']:.2f} (SPL {sampled['spl']:.2f}) sampled; blind controller {blind['success']:.2f}")
    assert sampled["success"] >= PPO_BAR, sampled  # the paper samples actions at evaluation
    assert blind["success"] <= BLIND_MAX


@pytest.mark.learning
def test_learning_bar_ppo_success_falls_without_depth(scenes, walled_pairs, walled_ppo):
    policy, _ = walled_ppo
    held = walled_pairs[1]
    sight = evaluate(policy, held, scenes, bar_env(), seed=0)
    blind = evaluate(ZeroDepth(policy), held, scenes, bar_env(), seed=0)
    print(f"PPO held-out success {sight['success']:.2f} with depth, {blind['success']:.2f} with depth zeroed")
    # The property: sight carries most of the success (trained longer, goal vector and memory alone reach ~0.25).
    assert blind["success"] <= sight["success"] - 0.4 and blind["success"] <= 0.3
