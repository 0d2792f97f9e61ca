"""nav-study's pure parts: the verdict logic on fixed numbers, the intervals, the config, the noisy demos."""
from __future__ import annotations

import numpy as np
import pytest

from nav_learner.study import stats
from nav_learner.study.verdicts import (CLAIMS, FAILS, HOLDS, INCONCLUSIVE, MISSING, UNDER_TRAINED, all_verdicts,
                                        test_ci as ci_test)

ARMS = ("ppo", "bc", "bc_aug", "ppo_1scene", "bc_1scene")


def results_with(diff: dict[str, tuple[float, float, float]], seen_sr: dict[str, float] | None = None,
                 default=(0.2, 0.1, 0.3)) -> dict:
    """A results dict: every arm converged (seen SR 0.95) unless `seen_sr` says otherwise, every diff the claims
    need set to `default` (mean, lo, hi) unless `diff` overrides it by key."""
    sr = {a: 0.95 for a in ARMS} | (seen_sr or {})
    arms = {a: {"pooled": {"seen_pairs": {"success": {"mean": s}}}} for a, s in sr.items()}
    diffs = {}
    for c in CLAIMS:
        for p in c["parts"]:
            m, lo, hi = diff.get(p.key, default)
            diffs[p.key] = {"mean": m, "ci": [lo, hi]}
    return {"arms": arms, "diffs": diffs}


def holding(claim_id: int) -> dict:
    """Numbers under which claim `claim_id`'s every part holds: 'beats' parts clearly positive, 'close' and
    'not_worse' parts inside the margin."""
    out = {}
    for p in next(c for c in CLAIMS if c["id"] == claim_id)["parts"]:
        out[p.key] = (0.2, 0.1, 0.3) if p.test == "beats" else (0.01, -0.02, 0.03)
    return out


def verdict(results: dict, claim_id: int) -> str:
    return next(v for v in all_verdicts(results, 0.8, 0.05) if v["id"] == claim_id)["verdict"]


@pytest.mark.parametrize("claim_id", [1, 2, 3, 4, 5])
def test_each_claim_holds_fails_inconclusive_and_under_trained(claim_id):
    good = holding(claim_id)
    assert verdict(results_with(good), claim_id) == HOLDS
    parts = next(c for c in CLAIMS if c["id"] == claim_id)["parts"]
    first = parts[0]
    # the first part contradicted: a 'beats' that goes the other way, or a 'close'/'not_worse' far outside the margin
    contra = (-0.2, -0.3, -0.1) if first.test == "beats" else (0.3, 0.2, 0.4)
    assert verdict(results_with({**good, first.key: contra}), claim_id) == FAILS
    # a CI straddling zero and reaching past the margin decides nothing
    assert verdict(results_with({**good, first.key: (0.02, -0.1, 0.12)}), claim_id) == INCONCLUSIVE
    # an arm below the seen-pairs SR bar: under-trained, even though every part holds
    arm = next(c for c in CLAIMS if c["id"] == claim_id)["arms"][-1]
    res = results_with(good, seen_sr={arm: 0.5})
    v = next(x for x in all_verdicts(res, 0.8, 0.05) if x["id"] == claim_id)
    assert v["verdict"] == UNDER_TRAINED and v["under_trained"] == {arm: 0.5}
    assert all(p["result"] == HOLDS for p in v["parts"])  # the numbers are still shown
    del res["arms"][arm]
    assert verdict(res, claim_id) == MISSING


def test_ci_tests_on_fixed_numbers():
    assert ci_test("beats", 0.01, 0.2, 0.05) == HOLDS
    assert ci_test("beats", -0.03, 0.04, 0.05) == FAILS  # equivalent within the margin: no win
    assert ci_test("beats", -0.2, -0.01, 0.05) == FAILS
    assert ci_test("beats", -0.03, 0.2, 0.05) == INCONCLUSIVE
    assert ci_test("close", -0.04, 0.04, 0.05) == HOLDS
    assert ci_test("close", 0.06, 0.2, 0.05) == FAILS
    assert ci_test("close", 0.0, 0.2, 0.05) == INCONCLUSIVE
    assert ci_test("not_worse", -0.3, 0.05, 0.05) == HOLDS  # the newcomer even better: still "nearly matches"
    assert ci_test("not_worse", 0.06, 0.1, 0.05) == FAILS
    assert ci_test("not_worse", 0.0, 0.1, 0.05) == INCONCLUSIVE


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


def test_paired_diff_pairs_by_episode_and_seed():
    row = lambda s, p: {"success": s, "spl": p}  # noqa: E731
    a = {0: {"x|1": row(1, 0.5), "x|2": row(1, 0.9), "y|3": row(0, 0)}, 1: {"x|1": row(1, 0.6), "x|2": row(1, 1)}}
    b = {0: {"x|1": row(0, 0), "x|2": row(1, 0.9)}, 1: {"x|1": row(1, 0.6), "x|2": row(0, 0)}}
    d = stats.paired_diff(a, b, "success")
    assert d["n"] == 2 and d["seeds"] == 2  # y|3 has no partner in b: left out
    assert d["mean"] == pytest.approx(0.5)  # seed 0: (1 + 0) / 2, seed 1: (0 + 1) / 2
    assert d["ci_seeds"] is not None and d["ci"][0] <= min(d["ci_seeds"][0], d["ci_episodes"][0])
    gap = stats.paired_diff(a, None, "gap")  # an arm's own SR - SPL
    assert gap["mean"] == pytest.approx(np.mean([(0.5 + 0.1 + 0) / 3, (0.4 + 0) / 2]))
    assert stats.paired_diff(a, {5: a[0]}, "spl") is None  # no common seed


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
    from nav_learner.study.arms import ARMS, learner_flags
    from nav_learner.study.config import StudyConfig

    cfg = from_dict(StudyConfig, {"preset": preset}).check()
    got = {name: parse_args(learner_flags(arm, cfg))[0] for name, arm in ARMS.items()}  # the learner's own checks
    assert got["ppo_maxent"].ppo.entropy_coef > got["ppo"].ppo.entropy_coef
    assert got["bc_noisy"].bc.demo_noise == cfg.demo_noise > 0 and got["bc"].bc.demo_noise == 0.0
    assert {t.algo for t in got.values()} == {"ppo", "bc"} and got["ppo"].env.camera.width == cfg.camera
