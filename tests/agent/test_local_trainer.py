"""The single-process trainer on the paper's protocol: train on a built dataset, evaluate every held-out split;
its quick-start sampling keeps held-out pairs apart from training pairs."""
import json

import numpy as np
import pytest

from nav_common.cli.dataset import main as dataset_main
from nav_common.data.dataset import read_split, scene_name
from nav_common.data.splits import PAIR_TOL, PairIndex
from nav_common.sim.episode import EpisodeRules
from nav_common.sim.scenes import SceneLibrary
from nav_learner.local_trainer import cli, main, sample_episodes, spread_subset

TINY = ["--env.camera.width", "36", "--env.camera.height", "36", "--policy.depth", "36,36", "--policy.hidden", "16",
        "--policy.visual_features", "16", "--num_envs", "2", "--ppo.rollout_steps", "8", "--num_updates", "2",
        "--no-progress", "--eval.num_envs", "8", "--env.max_steps", "60"]
EVAL = {"seen_pairs", "unseen_pairs", "unseen_scenes"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "tiny"
    assert dataset_main(["build", "--out", str(out), "--preset", "small", "--train", "4", "--seen", "2", "--unseen",
                         "2", "--aug", "3", "--unseen-scenes", "3"]) == 0
    return out


def _near(a, b) -> bool:
    return (a.scene_id == b.scene_id and np.linalg.norm(np.subtract(a.start_position, b.start_position)) <= PAIR_TOL
            and np.linalg.norm(np.subtract(a.goal_position, b.goal_position)) <= PAIR_TOL)


def test_ppo_trains_on_train_and_evaluates_every_split(dataset, tmp_path, capsys):
    result = main(["--dataset", str(dataset), "--log_dir", str(tmp_path), *TINY])
    assert set(result) == EVAL
    for split in EVAL:  # every episode of each held-out split exactly once
        assert result[split]["episodes"] == len(read_split(dataset, split)) > 0
    assert json.loads((tmp_path / "eval.json").read_text()) == result
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["dataset"] == str(dataset) and saved["train_splits"] == ["train"]
    out = capsys.readouterr().out
    assert all(f"{s}: success" in out for s in EVAL)
    # its weights are a checkpoint nav-eval reads (the one format; the learner writes the same)
    from nav_common.agent.checkpoint import checkpoint_path
    from nav_common.evaluation.cli import run as nav_eval

    ckpt = checkpoint_path(tmp_path, 2)
    assert nav_eval(["--dataset", str(dataset), "--split", "seen_pairs", "--checkpoint", str(ckpt), "--episodes", "2",
                     "--no-progress", "--bootstrap", "10"]) == 0
    line = json.loads((tmp_path / "eval.jsonl").read_text().splitlines()[-1])
    assert line["step"] == 2 and line["split"] == "seen_pairs" and line["episodes"] == 2


def test_augmented_bc_caches_each_split_and_evaluates(dataset, tmp_path):
    cache = tmp_path / "demos"
    args = ["--dataset", str(dataset), "--algo", "bc", "--bc.epochs", "1", "--bc.batch_size", "4",
            "--train_splits", "train,train_aug", "--demo_cache", str(cache), "--eval.max_episodes", "2", *TINY]
    result = main(args)
    assert set(result) == EVAL and all(r["episodes"] == 2 for r in result.values())
    train_scenes = {e.scene_id for e in read_split(dataset, "train")}
    for split in ("train", "train_aug"):  # trajectories (poses), one file per scene, per split
        assert {p.name for p in (cache / split).iterdir()} == {f"{scene_name(s)}.npz" for s in train_scenes}


def test_missing_dataset_or_split_is_one_line(dataset, tmp_path, capsys):
    for argv, words in ((["--dataset", str(tmp_path / "nope")], ("no such folder", "nav-dataset build")),
                        (["--dataset", str(tmp_path)], ("split 'train' is missing",)),
                        (["--dataset", str(dataset), "--eval_splits", "unseen"], ("unknown split 'unseen'",))):
        code = cli(argv + TINY)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and all(w in err[-1] for w in words), err
        assert not any("Traceback" in line for line in err)


def test_quick_start_held_out_pairs_are_not_training_pairs():
    """A 1.6 x 1.6 m room with short episodes makes near-duplicate pairs likely: plain sampling from two seed
    streams draws some, the de-duplicated sampling none (checked pair by pair, independently of PairIndex)."""
    scenes, sid, n = SceneLibrary(), "proc://room/0?w=1.6&d=1.6", 60
    rules = EpisodeRules(min_geodesic=0.3, max_geodesic=1.5, min_island_radius=0.3, easy_ratio=0.0)
    train = sample_episodes(scenes, [sid], n, 0, rules, "train")
    plain = sample_episodes(scenes, [sid], n, 1, rules, "held")
    assert sum(_near(h, t) for h in plain for t in train) > 0  # the problem is real in this room
    index = PairIndex()
    train = sample_episodes(scenes, [sid], n, 0, rules, "train", index)
    held = sample_episodes(scenes, [sid], n, 1, rules, "held", index)
    assert len(held) == n and not any(_near(h, t) for h in held for t in train)
    assert not any(_near(a, b) for i, a in enumerate(held) for b in held[:i])


def test_spread_subset_keeps_every_part():
    eps = list(range(10))
    assert spread_subset(eps, 0) == eps and spread_subset(eps, 20) == eps
    assert spread_subset(eps, 3) == [0, 4, 9] and spread_subset(eps, 1) == [0]
