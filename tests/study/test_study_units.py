"""nav-study's pure parts: the intervals, the config, the arms' commands, the noisy demos (the verdicts:
test_study_verdicts.py)."""
from __future__ import annotations

import json

import numpy as np

from nav_learner.study.config import StudyConfig
import pytest

from nav_learner.study import stats
from tests.conftest import assert_one_line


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
    from nav_learner.study.arms import ARMS, budget_flags, cap_budget, first_budget, learner_flags
    from nav_learner.study.config import StudyConfig

    cfg = from_dict(StudyConfig, {"preset": preset}).check()
    budget = lambda arm: ["--bc.epochs", str(first_budget(arm, cfg))] if arm.algo == "bc" else []  # noqa: E731
    got = {name: parse_args(learner_flags(arm, cfg) + budget(arm))[0] for name, arm in ARMS.items()}  # its checks
    assert got["ppo_maxent"].ppo.entropy_coef > got["ppo"].ppo.entropy_coef
    assert got["bc_noisy"].bc.demo_noise == cfg.demo_noise > 0 and got["bc"].bc.demo_noise == 0.0
    assert got["bc_hindsight"].bc.demo_noise == cfg.hindsight_noise > 0 and got["bc_hindsight"].bc.hindsight
    assert [n for n, t in got.items() if t.bc.hindsight] == ["bc_hindsight"]
    assert {t.algo for t in got.values()} == {"ppo", "bc"} and got["ppo"].env.camera.width == cfg.camera
    assert got["ppo_mc"].ppo.gae_lambda == 1.0 and got["ppo"].ppo.gae_lambda == cfg.ppo_gae_lambda < 1.0
    assert got["ppo_absgoal"].env.goal_frame == "start" and got["ppo"].env.goal_frame == "agent"
    assert got["ppo_nodist"].env.distance_reward == 0.0 and got["ppo"].env.distance_reward == 1.0
    # the scene ablation's budgets: equal total (same env steps / N x epochs) and equal per-scene (1/N / same)
    n = cfg.num_train_scenes
    assert first_budget(ARMS["ppo_1scene"], cfg) == first_budget(ARMS["ppo"], cfg) == cfg.ppo_steps
    assert first_budget(ARMS["ppo_1scene_ps"], cfg) == round(cfg.ppo_steps / n)
    assert first_budget(ARMS["bc_1scene_tot"], cfg) == n * cfg.bc_epochs == n * got["bc"].bc.epochs
    assert got["bc_1scene"].bc.epochs == cfg.bc_epochs
    assert cap_budget(ARMS["ppo"], cfg) == round(cfg.ppo_steps * cfg.cap_factor)

    # every arm is evaluated as often per first budget: the 1/N and N x arms checkpoint N times more / less often
    def evals(arm):
        f = budget_flags(arm, cfg, first_budget(arm, cfg))
        return first_budget(arm, cfg) / int(f[f.index("--checkpoint-every") + 1]) / (
            cfg.envs * cfg.workers * cfg.rollout_steps if arm.algo == "ppo" else 1)
    for a, b in (("ppo_1scene_ps", "ppo"), ("bc_1scene_tot", "bc")):  # tiny checkpoints every update: no fewer
        assert preset == "tiny" or evals(ARMS[a]) == pytest.approx(evals(ARMS[b]), rel=0.05), (a, preset)
    assert (len(cfg.seeds) >= 3) == (preset != "tiny")  # every preset but tiny: >= 3 seeds by default


def test_tune_choice_applies_under_the_flags(tmp_path):
    from nav_learner.study.cli import parse
    from nav_learner.study.tune import TUNE_FILE, grid

    out = tmp_path / "study"
    out.mkdir()
    base, _ = parse(["--preset", "tiny", "--out", str(out)])
    assert len(grid(base)) == len(base.tune_lr_factors) * (len(base.tune_ppo_epochs) + len(base.tune_bc_epochs))
    (out / TUNE_FILE).write_text(json.dumps({"chosen": {"ppo": {"ppo_lr": 0.003, "ppo_epochs": 2},
                                                        "bc": {"bc_lr": 0.0003, "bc_epochs": 7}}}))
    cfg, _ = parse(["--preset", "tiny", "--out", str(out)])
    assert (cfg.ppo_lr, cfg.ppo_epochs, cfg.bc_lr, cfg.bc_epochs) == (0.003, 2, 0.0003, 7)
    cfg, _ = parse(["--preset", "tiny", "--out", str(out), "--bc_epochs", "3"])  # a flag still wins
    assert cfg.bc_epochs == 3 and cfg.ppo_lr == 0.003
    cfg, _ = parse(["--preset", "tiny", "--out", str(out), "--tune"])  # a new sweep starts from the preset
    assert cfg.ppo_lr == base.ppo_lr


def _fake_run(run, curve_sr, keys=("a|0", "a|1")):
    """A run folder as nav-eval leaves it: eval.jsonl lines and eval/<ckpt>-<split>.json per checkpoint."""
    (run / "eval").mkdir(parents=True)
    lines = []
    for step, sr in enumerate(curve_sr, 1):
        for split in ("seen_pairs", "unseen_pairs", "unseen_scenes"):
            f = run / "eval" / f"ckpt-{step:06d}-{split}.json"
            eps = [{"index": i, "success": float(i < round(sr * len(keys))), "spl": 0.5 * float(i < round(sr * len(keys)))}
                   for i in range(len(keys))]
            f.write_text(json.dumps({"episodes": eps, "aggregate": {}}))
            lines.append(json.dumps({"step": step, "env_steps": 100 * step, "split": split, "success": sr, "spl": sr / 2,
                                     "greedy": False, "result": str(f)}))
    lines.append(json.dumps({"step": 1, "split": "seen_pairs", "success": 1.0, "spl": 1.0, "greedy": True,
                             "result": "x"}))  # a greedy line: not part of the protocol's curve
    (run / "eval.jsonl").write_text("\n".join(lines) + "\n")


def test_convergence_reads_the_curve_and_averages_the_last_k(tmp_path):
    from nav_learner.study import convergence

    splits = ("seen_pairs", "unseen_pairs", "unseen_scenes")
    _fake_run(tmp_path / "r", [0.0, 0.5, 1.0, 0.5, 1.0, 1.0, 1.0])
    c = convergence.curve(tmp_path / "r", splits)
    assert [p["step"] for p in c] == [1, 2, 3, 4, 5, 6, 7] and c[0]["success"]["seen_pairs"] == 0.0
    ok = convergence.check(tmp_path / "r", splits, "ppo", k=3, delta=0.03)
    assert ok["converged"] and ok["last_steps"] == [5, 6, 7] and ok["curve"][0] == [100.0, 0.0]
    rows, steps = convergence.last_k_rows(tmp_path / "r", splits, 4, lambda s: ["a|0", "a|1"])
    assert steps == [4, 5, 6, 7]
    assert rows["unseen_pairs"]["a|0"]["success"] == 1.0 and rows["unseen_pairs"]["a|1"]["success"] == 0.75
    assert rows["unseen_pairs"]["a|1"]["spl"] == pytest.approx(0.375) and rows["seen_pairs"]["a|1"]["evals"] == 4
    assert rows["unseen_pairs"]["a|1"]["last_success"] == 1.0  # the final checkpoint's 0/1 (McNemar)
    dropped = convergence.check(_mk(tmp_path / "d", [0.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]), splits, "ppo", 3, 0.03)
    assert not dropped["converged"] and "below the best" in dropped["reason"]
    rising = convergence.check(_mk(tmp_path / "s", [0.1, 0.2, 0.3, 0.4, 0.5]), splits, "bc", k=3, delta=0.03)
    assert not rising["converged"]


def _mk(run, curve):
    _fake_run(run, curve)
    return run


def test_mechanism_contingency_and_distance_strata(tmp_path):
    from nav_common.data.dataset import write_split
    from nav_common.sim.episode import Episode
    from nav_learner.study import mechanism

    r = lambda s: {"success": float(s), "spl": float(s)}  # noqa: E731
    ppo = {f"x|{i}": r(s) for i, s in enumerate([1, 1, 1, 1, 0, 0])}
    bc = {f"x|{i}": r(s) for i, s in enumerate([1, 0, 0, 0, 1, 0])}
    rows = {"ppo": {0: {"unseen_pairs": ppo}, 1: {"unseen_pairs": ppo}}, "bc": {0: {"unseen_pairs": bc}}}
    c = mechanism.contingency(rows, "ppo", "bc", "unseen_pairs")
    assert c["total"] == {"both": 1, "only_ppo": 3, "only_bc": 1, "neither": 1}  # seed 1 has no bc: left out
    assert c["mcnemar_p_summed"] == pytest.approx(0.625)  # exact binomial, 3 vs 1
    ep = lambda i, s, g: Episode(str(i), "x", [s, 0.0, 0.0], [0, 0, 0, 1], [g, 0.0, 0.0])  # noqa: E731
    write_split(tmp_path, "train", [ep(100, 0.0, 1.0)])
    write_split(tmp_path, "unseen_pairs", [ep(i, 0.1 * i, 1.0) for i in range(6)])
    d = mechanism.nearest_train_distance(tmp_path)
    assert d["x|0"] == pytest.approx(0.0) and d["x|5"] == pytest.approx(0.5)
    strata = mechanism.by_distance(rows, {"ppo": {0: tmp_path, 1: tmp_path}, "bc": {0: tmp_path}}, arms=("ppo", "bc"))
    assert [b["sr"] for b in strata["arms"]["ppo"]] == [1.0, 1.0, 0.0]  # near pairs solved, far ones not
    assert sum(b["n"] for b in strata["arms"]["ppo"]) == 12 and sum(b["n"] for b in strata["arms"]["bc"]) == 6


def test_report_only_reads_the_studys_saved_config(tmp_path):
    from nav_common.config import from_dict, to_dict
    from nav_learner.study.cli import CONFIG_FILE, parse

    out = tmp_path / "study"
    out.mkdir()
    saved = from_dict(StudyConfig, {"preset": "tiny", "out": str(out), "seeds": [3, 4], "margin": 0.07})
    (out / CONFIG_FILE).write_text(json.dumps(to_dict(saved)))
    cfg, _ = parse(["--out", str(out), "--report-only"])  # no preset, no --config: the runs' own settings
    assert (cfg.seeds, cfg.margin, cfg.bootstrap, cfg.hidden) == ([3, 4], 0.07, 200, 16)
    cfg, _ = parse(["--out", str(out), "--report-only", "--margin", "0.1"])  # a flag still wins
    assert cfg.margin == 0.1 and cfg.seeds == [3, 4]
    cfg, _ = parse(["--out", str(out)])  # a training run starts from the preset (small) as before
    assert cfg.seeds == [0, 1, 2] and cfg.bootstrap == 2000


def test_the_config_knows_every_arm_the_study_defines():
    from nav_learner.study.arms import ARMS
    from nav_learner.study.config import ALL_ARMS

    assert list(ARMS) == list(ALL_ARMS)


def test_the_hindsight_arm_flags_round_trip_through_the_run_config(tmp_path):
    from nav_common.config import from_dict, to_dict
    from nav_common.run_config import load_run_config, save_config
    from nav_learner.service_config import parse_args
    from nav_learner.study.arms import ARMS, learner_flags

    cfg = from_dict(StudyConfig, {"preset": "tiny", "hindsight_noise": 0.3}).check()
    flags = learner_flags(ARMS["bc_hindsight"], cfg)
    assert "--bc.hindsight" in flags and flags[flags.index("--bc.demo_noise") + 1] == "0.3"
    for name, arm in ARMS.items():  # no other arm relabels, and only the noisy ones get noise
        if name != "bc_hindsight":
            other = learner_flags(arm, cfg)
            assert "--bc.hindsight" not in other and (name == "bc_noisy") == (
                other[other.index("--bc.demo_noise") + 1] != "0.0")
    train, svc = parse_args(flags + ["--service.out", str(tmp_path / "run")])
    saved = save_config(tmp_path / "config.json", train, svc)
    assert json.loads(saved.read_text())["train"]["bc"]["hindsight"] is True
    back = load_run_config(saved)
    assert back.train.bc.hindsight and back.train.bc.demo_noise == 0.3 and to_dict(back.train) == to_dict(train)
    assert parse_args(["--config", str(saved), "--no-bc.hindsight"])[0].bc.hindsight is False  # a flag still wins


@pytest.mark.parametrize("noise", [1.0, -0.1])
def test_an_out_of_range_hindsight_noise_is_one_line(noise):
    from nav_common.config import from_dict

    with pytest.raises(ValueError) as e:
        from_dict(StudyConfig, {"preset": "tiny", "hindsight_noise": noise}).check()
    assert_one_line(e, "--hindsight_noise", "[0, 1)")


def test_the_reports_deviations_name_the_scene_families_or_the_dataset():
    from nav_common.config import from_dict
    from nav_learner.study.config import StudyConfig
    from nav_learner.study.results import deviations

    small = deviations(from_dict(StudyConfig, {"preset": "small"}))
    assert any("training scenes of the apartment family, unseen scenes of the warren family" in d for d in small)
    tiny = deviations(from_dict(StudyConfig, {"preset": "tiny"}))
    assert any("all of the apartment family" in d for d in tiny) and "num_val_scenes = 1 (the paper: 14)" in tiny
    mesh = deviations(from_dict(StudyConfig, {"preset": "tiny", "dataset": "data/gibson"}))
    assert any("the dataset data/gibson instead of Gibson's" in d for d in mesh)
    assert not any("procedural" in d for d in mesh)


def test_scene_ablation_arms_are_read_where_their_experience_matches_the_reference(tmp_path):
    """The plateau test extends each arm on its own, so the 1-scene arms are read where their experience equals
    what their reference arm reached (x their budget factor), and an arm whose curve reaches that point needs no
    plateau of its own (ppo_1scene_ps stops at 1/N of the steps by design)."""
    from nav_learner.study import convergence
    from nav_learner.study.config import StudyConfig
    from nav_learner.study.results import matched_reading

    splits = ("seen_pairs", "unseen_pairs", "unseen_scenes")
    run = _mk(tmp_path / "ps", [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])  # env steps 100 .. 700
    keys = lambda s: ["a|0", "a|1"]  # noqa: E731
    assert convergence.last_k_rows(run, splits, 4, keys, upto=440)[1] == [1, 2, 3, 4]  # the nearest checkpoint
    assert convergence.last_k_rows(run, splits, 4, keys, upto=460)[1] == [2, 3, 4, 5]
    assert convergence.last_k_rows(run, splits, 4, keys, upto=3, algo="bc")[1] == [1, 2, 3]  # BC: epochs
    assert convergence.last_k_rows(run, splits, 4, keys, upto=10 ** 9)[1] == [4, 5, 6, 7]
    cfg = StudyConfig(num_train_scenes=4)
    ps = {0: {"checkpoint": str(run / "checkpoints" / "ckpt-000007.pt")}}
    m = matched_reading("ppo_1scene_ps", 0, {"ppo": {0: {"reached": {"env_steps": 2400}}}, "ppo_1scene_ps": ps}, cfg)
    assert m == {"ref": "ppo", "point": 600.0, "factor": 0.25, "curve_end": 700.0, "within": True}
    # the reference went 4x further: its per-scene experience (1,000) is past this curve's end
    far = matched_reading("ppo_1scene_ps", 0, {"ppo": {0: {"reached": {"env_steps": 4000}}}, "ppo_1scene_ps": ps}, cfg)
    assert far["point"] == 1000.0 and not far["within"]
    near = matched_reading("ppo_1scene_ps", 0, {"ppo": {0: {"reached": {"env_steps": 2990}}}, "ppo_1scene_ps": ps},
                           cfg)
    assert near["within"]  # 747.5: within half a checkpoint interval of the end (700)
    assert matched_reading("ppo_1scene_ps", 0, {"ppo_1scene_ps": ps}, cfg) is None  # its reference has not run
    assert matched_reading("bc_aug", 0, {"bc": {0: {"reached": {"epochs": 30}}}, "bc_aug": ps}, cfg) is None
