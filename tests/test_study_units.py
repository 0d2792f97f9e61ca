"""nav-study's pure parts: the intervals, the config, the arms' commands, the noisy demos (the verdicts:
test_study_verdicts.py)."""
from __future__ import annotations

import numpy as np
import pytest

from nav_learner.study import stats

def test_intervals():
    lo, hi = stats.wilson(80, 100)
    assert (lo, hi) == pytest.approx((0.7112, 0.8666), abs=1e-4)  # the textbook Wilson interval for 80/100
    assert stats.wilson(0, 10)[0] == 0.0 and stats.wilson(10, 10)[1] == pytest.approx(1.0)
    x = np.random.default_rng(0).random(200)
    assert stats.bootstrap(x, 3) == stats.bootstrap(x, 3)  # seeded
    lo, hi = stats.bootstrap(x, 3)
    assert lo < x.mean() < hi and hi - lo < 0.1
    assert stats.t_interval([0.5]) is None
    lo, hi = stats.t_interval([0.4, 0.5, 0.6])
    assert lo < 0.5 < hi and hi - lo == pytest.approx(2 * 4.302653 * 0.1 / np.sqrt(3), rel=1e-4)


def test_config_errors_are_one_line(capsys):
    from nav_learner.study.cli import main

    assert main(["--preset", "tiny", "--arms", "ppo", "dqn"]) == 2
    assert "unknown arm 'dqn'" in capsys.readouterr().err
    assert main(["--preset", "tiny", "--seen_pairs", "50"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--seen_pairs 50 > --train" in err
    assert main(["--preset", "huge"]) == 2


def test_noisy_demos_are_seeded_and_sub_optimal():
    from nav_common.sim.env import EnvConfig
    from nav_common.sim.episode import sample_episode
    from nav_common.sim.render import CameraSpec
    from nav_common.sim.scenes import SceneLibrary
    from nav_common.sim.expert import demonstrate

    lib, sid = SceneLibrary(), "proc://room/0?w=4&d=4"
    grid = lib.get(sid).grid
    ep = sample_episode(grid, sid, np.random.default_rng(1), "0", island=grid.largest_island())
    cfg = EnvConfig(camera=CameraSpec(1, 1))
    clean = demonstrate(ep, lib, cfg, render=False)
    n1 = demonstrate(ep, lib, cfg, render=False, noise=0.4, rng=np.random.default_rng(7))
    n2 = demonstrate(ep, lib, cfg, render=False, noise=0.4, rng=np.random.default_rng(7))
    assert np.array_equal(n1.actions, n2.actions)  # same seed, same demo
    assert not np.array_equal(n1.actions, clean.actions)  # random moves mixed in
    n3 = demonstrate(ep, lib, cfg, render=False, noise=0.4, rng=np.random.default_rng(8))
    assert not np.array_equal(n1.actions, n3.actions)
    assert n1.metrics["success"] == 1.0  # the expert recovers and still stops at the goal
    with pytest.raises(ValueError, match="seeded rng"):
        demonstrate(ep, lib, cfg, render=False, noise=0.4)


@pytest.mark.parametrize("preset", ["tiny", "small", "paper"])
def test_every_arm_of_every_preset_is_a_valid_learner_command(preset):
    from nav_common.config import from_dict
    from nav_learner.learner import parse_args
    from nav_learner.study.arms import ARMS, cap_budget, first_budget, learner_flags
    from nav_learner.study.config import StudyConfig

    cfg = from_dict(StudyConfig, {"preset": preset}).check()
    budget = lambda arm: ["--bc.epochs", str(first_budget(arm, cfg))] if arm.algo == "bc" else []  # noqa: E731
    got = {name: parse_args(learner_flags(arm, cfg) + budget(arm))[0] for name, arm in ARMS.items()}  # its checks
    assert got["ppo_maxent"].ppo.entropy_coef > got["ppo"].ppo.entropy_coef
    assert got["bc_noisy"].bc.demo_noise == cfg.demo_noise > 0 and got["bc"].bc.demo_noise == 0.0
    assert {t.algo for t in got.values()} == {"ppo", "bc"} and got["ppo"].env.camera.width == cfg.camera
    assert got["ppo_mc"].ppo.gae_lambda == 1.0 and got["ppo"].ppo.gae_lambda == cfg.ppo_gae_lambda < 1.0
    # the scene ablation's budgets: equal total (same env steps / N x epochs) and equal per-scene (1/N / same)
    n = cfg.num_train_scenes
    assert first_budget(ARMS["ppo_1scene"], cfg) == first_budget(ARMS["ppo"], cfg) == cfg.ppo_steps
    assert first_budget(ARMS["ppo_1scene_ps"], cfg) == round(cfg.ppo_steps / n)
    assert first_budget(ARMS["bc_1scene_tot"], cfg) == n * cfg.bc_epochs == n * got["bc"].bc.epochs
    assert got["bc_1scene"].bc.epochs == cfg.bc_epochs
    assert cap_budget(ARMS["ppo"], cfg) == round(cfg.ppo_steps * cfg.cap_factor)
    assert (len(cfg.seeds) >= 3) == (preset != "tiny")  # every preset but tiny: >= 3 seeds by default
