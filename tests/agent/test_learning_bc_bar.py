"""LEARNING BAR: BC learns the walled room (tests/agent/test_learning.py) from the expert, and what it learns
needs sight.

Runs by default (CI too): the proof that BC learns through this code. Deselect with `pytest -m "not learning"`.
Budget and the numbers it reached on the 50 held-out pairs across the wall (100-step cap, 40x40 depth, GRU-128):
the expert's trajectories for the 200 training pairs, 20 epochs of batch 8, lr 2e-3: success 0.86 / 0.82 for
seeds 0 / 1; trained and evaluated with depth zeroed 0.22 (seed 0). 10 epochs reach only 0.60 / 0.64: the
budget stays at 20.
"""
import numpy as np
import pytest

from nav_common.agent.evaluate import evaluate
from nav_common.sim.env import STOP
from nav_learner.bc import BCConfig
from nav_learner.local_trainer import collect_demos, train_bc
from nav_learner.train_config import TrainConfig
from tests.agent.test_learning import WALLED, ZeroDepth, bar_env, bar_policy, scenes, walled_pairs  # noqa: F401

BC_DEMOS, BC_EPOCHS, BC_BAR = 200, 20, 0.7


@pytest.fixture(scope="module")
def walled_demos(scenes, walled_pairs):
    demos = collect_demos(walled_pairs[0][:BC_DEMOS], scenes, bar_env())
    assert all(d["actions"][-1] == STOP for d in demos)  # every expert trajectory ends with STOP
    return demos


@pytest.mark.learning
def test_learning_bar_bc_needs_depth(scenes, walled_pairs, walled_demos):
    held = walled_pairs[1]
    bc = BCConfig(lr=2e-3, adam_eps=1e-5, epochs=BC_EPOCHS, batch_size=8, max_grad_norm=1.0)
    cfg = TrainConfig(algo="bc", seed=0, scenes=[WALLED], progress=False, torch_threads=1, env=bar_env(),
                      policy=bar_policy(critic=False), bc=bc)
    sight, _ = train_bc(cfg, walled_demos, scenes)
    blind, _ = train_bc(cfg, [{**d, "obs": {**d["obs"], "depth": np.zeros_like(d["obs"]["depth"])}}
                              for d in walled_demos], scenes)
    with_depth = evaluate(sight, held, scenes, bar_env(), seed=0)["success"]
    without = evaluate(ZeroDepth(blind), held, scenes, bar_env(), seed=0)["success"]
    print(f"BC {len(walled_demos)} demos x {BC_EPOCHS} epochs: held-out success {with_depth:.2f} with depth, "
          f"{without:.2f} trained and evaluated with depth zeroed")
    assert with_depth >= BC_BAR and without <= with_depth - 0.4
