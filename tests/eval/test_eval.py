"""nav-eval end to end on a tiny real dataset: the expert through the evaluation path, sampling vs greedy,
determinism across worker counts, bootstrap CIs, outputs, and one-line errors (exit 2) for bad input."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from nav_common.agent.checkpoint import checkpoint_path, save_checkpoint
from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.config import to_dict
from nav_common.data.dataset import write_split
from nav_common.evaluation.cli import load_splits, run
from nav_common.evaluation.runner import ActorSpec, evaluate_episodes
from nav_common.evaluation.stats import aggregate, bootstrap_ci
from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import Episode, EpisodeRules, sample_episode
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary

ROOM, OTHER = "proc://room/0?w=4&d=4", "proc://room/1?w=5&d=3"
CAM = CameraSpec(40, 40)
ENV = EnvConfig(camera=CAM, max_steps=30)
PCFG = PolicyConfig(depth=(40, 40), hidden=32)
ROOT = Path(__file__).resolve().parents[2]


def _episodes(scene, n, seed, prefix):
    grid, rng = SceneLibrary().get(scene).grid, np.random.default_rng(seed)
    return [sample_episode(grid, scene, rng, f"{prefix}-{i}", EpisodeRules(max_geodesic=4.0)) for i in range(n)]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    write_split(root, "seen_pairs", _episodes(ROOM, 10, 0, "seen"))
    write_split(root, "unseen_pairs", _episodes(ROOM, 6, 1, "unseen"))
    write_split(root, "unseen_scenes", _episodes(OTHER, 6, 2, "val"))
    return root


def make_checkpoint(run_dir, update=0, cfg=PCFG, cam=CAM):
    torch.manual_seed(update)
    return save_checkpoint(checkpoint_path(run_dir, update), policy_state=Policy(cfg).state_dict(),
                           policy_config=to_dict(cfg), env_config=to_dict(EnvConfig(camera=cam, max_steps=30)),
                           algo="ppo", update=update, env_steps=100 * update)


# ---- statistics --------------------------------------------------------------------------------------------------
def test_bootstrap_ci_contains_the_mean_shrinks_with_more_episodes_and_is_seeded():
    rng = np.random.default_rng(0)
    small, large = rng.random(40) < 0.3, rng.random(1000) < 0.3
    lo_s, hi_s = bootstrap_ci(small)
    lo_l, hi_l = bootstrap_ci(large)
    assert lo_s <= small.mean() <= hi_s and lo_l <= large.mean() <= hi_l
    assert hi_l - lo_l < 0.5 * (hi_s - lo_s)  # width ~ 1/sqrt(n): 5x narrower expected
    x = rng.random(40)  # continuous values: another seed moves the bounds
    assert bootstrap_ci(x, seed=3) == bootstrap_ci(x, seed=3) != bootstrap_ci(x, seed=4)
    assert bootstrap_ci([1.0] * 5) == (1.0, 1.0)
    agg = aggregate([{"success": 1.0, "spl": 0.5, "soft_spl": 0.5, "distance_to_goal": 0.1, "path_length": 2.0,
                      "collisions": 0, "steps": 10}] * 3)
    assert agg["episodes"] == 3 and agg["spl"] == 0.5 and agg["spl_ci"] == [0.5, 0.5]


# ---- the evaluation path -------------------------------------------------------------------------------------------
def test_expert_through_the_cli_path_succeeds_with_spl_and_writes_outputs(dataset, tmp_path):
    lines = []
    assert run(["--dataset", str(dataset), "--split", "seen_pairs,unseen_scenes", "--expert", "--out",
                str(tmp_path), "--viz", "1", "--no-progress", "--env.camera.width", "40", "--env.camera.height",
                "40"], on_line=lines.append) == 0
    for split, line in zip(("seen_pairs", "unseen_scenes"), lines):
        assert line["split"] == split and line["success"] == 1.0 and line["spl"] >= 0.98
        assert line["spl_ci"][0] <= line["spl"] <= line["spl_ci"][1]
        body = json.loads(Path(line["result"]).read_text())
        assert [r["index"] for r in body["episodes"]] == list(range(line["episodes"]))
        assert body["aggregate"]["success"] == 1.0
        assert (tmp_path / "eval" / "viz" / "expert" / f"{split}-0000.png").stat().st_size > 1000
    assert [json.loads(t)["split"] for t in (tmp_path / "eval.jsonl").read_text().splitlines()] == \
        ["seen_pairs", "unseen_scenes"]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    curves = EventAccumulator(str(tmp_path / "tb" / "eval"))
    curves.Reload()
    for split in ("seen_pairs", "unseen_scenes"):  # eval curves per split, beside the learner's tb/
        assert [e.value for e in curves.Scalars(f"eval/{split}/success")] == [1.0]


def test_sampled_and_greedy_differ_and_seeds_reproduce(dataset, tmp_path):
    ckpt = make_checkpoint(tmp_path)
    eps = load_splits(dataset, ["seen_pairs"])["seen_pairs"]
    rows = lambda **kw: evaluate_episodes(ActorSpec("checkpoint", str(ckpt), **kw), eps, ENV, num_envs=3,  # noqa
                                          chunk=5)
    sampled = rows(seed=0)
    assert rows(seed=0) == sampled
    assert rows(seed=1) != sampled
    greedy = rows(greedy=True)
    assert greedy != sampled and rows(greedy=True, seed=1) == greedy  # argmax ignores the seed


def test_same_rows_whatever_the_worker_count(dataset, tmp_path):
    ckpt = make_checkpoint(tmp_path)
    eps = load_splits(dataset, ["seen_pairs"])["seen_pairs"]
    spec, kw = ActorSpec("checkpoint", str(ckpt), seed=5), dict(num_envs=2, chunk=3, record={0, 4})
    one = evaluate_episodes(spec, eps, ENV, workers=1, **kw)
    two = evaluate_episodes(spec, eps, ENV, workers=2, **kw)
    assert one == two
    assert [r["index"] for r in one] == list(range(len(eps))) and [r["episode_id"] for r in one] == \
        [e.episode_id for e in eps]
    assert [i for i, r in enumerate(one) if "path" in r] == [0, 4]
    assert len({r["steps"] for r in one}) > 1  # episodes ended at different times: rows really refilled


# ---- bad input: one line on stderr, exit 2 --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bad_inputs(dataset, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    good = make_checkpoint(d / "run")
    (d / "corrupt.pt").write_bytes(good.read_bytes()[:5000])
    write_split(d / "noscene", "seen_pairs", [Episode("x-0", "scenes/absent.glb", [0.0, 0.0, 0.0],
                                                      [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 1.0])])
    return d, good


@pytest.mark.parametrize("case, words", [
    ("missing", ["absent.pt", "no such file"]),
    ("corrupt", ["corrupt.pt", "unreadable"]),
    ("architecture", ["policy.rnn", "'lstm'"]),
    ("camera", ["env.camera.width", "64"]),
    ("split", ["unknown split", "'val'"]),
    ("nosplit", ["has no split", "'unseen_pairs'"]),
    ("scene", ["absent.glb", "not found"]),
])
def test_bad_input_is_one_line_and_exit_2(dataset, bad_inputs, case, words):
    d, good = bad_inputs
    args = {"missing": ["--checkpoint", str(d / "absent.pt")],
            "corrupt": ["--checkpoint", str(d / "corrupt.pt")],
            "architecture": ["--checkpoint", str(good), "--policy.rnn", "lstm"],
            "camera": ["--checkpoint", str(good), "--env.camera.width", "64"],
            "split": ["--checkpoint", str(good), "--split", "val"],
            "nosplit": ["--checkpoint", str(good), "--dataset", str(d / "noscene"), "--split", "unseen_pairs"],
            "scene": ["--checkpoint", str(good), "--dataset", str(d / "noscene")]}[case]
    base = ["--dataset", str(dataset), "--split", "seen_pairs", "--no-progress", "--out", str(d / "out")]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, "-m", "nav_common.evaluation.cli", *base, *args], capture_output=True,
                       text=True, env=env, timeout=120)
    assert p.returncode == 2, p.stderr
    err = p.stderr.strip()
    assert err.startswith("nav-eval: error:") and "\n" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def test_success_rate_interval_is_wilson_and_never_collapses():
    """0/4 successes: the percentile bootstrap said [0, 0]; Wilson says [0, 0.49] (and 4/4: [0.51, 1])."""
    from nav_common.evaluation.stats import wilson

    rows = [{m: 0.0 for m in ("success", "spl", "soft_spl", "distance_to_goal", "path_length", "collisions",
                              "steps")} for _ in range(4)]
    agg = aggregate(rows)
    lo, hi = agg["success_ci"]
    assert lo == 0.0 and hi == pytest.approx(0.4899, abs=1e-4)  # z^2 / (n + z^2) at k = 0, n = 4
    for r in rows:
        r["success"] = 1.0
    lo, hi = aggregate(rows)["success_ci"]
    assert hi == 1.0 and lo == pytest.approx(1 - 0.4899, abs=1e-4)
    lo, hi = wilson(80, 100)
    assert lo == pytest.approx(0.7112, abs=1e-4) and hi == pytest.approx(0.8666, abs=1e-4)  # textbook values


def test_video_is_an_mp4_of_the_evaluated_episode(dataset, tmp_path):
    """--video 1 (default format mp4): an MP4 per split that OpenCV reads back frame by frame: one frame per step
    of the evaluated episode plus the outcome frame, at the frames' size rounded up to even (MPEG-4 needs it)."""
    import cv2

    ckpt = make_checkpoint(tmp_path / "run")
    lines = []
    assert run(["--dataset", str(dataset), "--split", "unseen_pairs", "--checkpoint", str(ckpt), "--video", "1",
                "--no-progress", "--episodes", "2"], on_line=lines.append) == 0
    mp4 = tmp_path / "run" / "eval" / "video" / ckpt.stem / "unseen_pairs-0000.mp4"
    steps = json.loads(Path(lines[0]["result"]).read_text())["episodes"][0]["steps"]
    cap = cv2.VideoCapture(str(mp4))
    try:
        assert cap.isOpened() and cap.get(cv2.CAP_PROP_FPS) == pytest.approx(6.0)
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f)
    finally:
        cap.release()
    assert len(frames) == steps + 1  # every frame written comes back: one per action taken, then the outcome
    h, w = frames[0].shape[:2]
    assert w > 300 and h > 150 and w % 2 == 0 and h % 2 == 0 and {f.shape for f in frames} == {(h, w, 3)}
    assert not (mp4.parent / "unseen_pairs-0001.mp4").exists() and not list(mp4.parent.glob("*.gif"))


def test_write_mp4_pads_odd_frames_and_keeps_every_one(tmp_path):
    """Frames of mixed, odd sizes: all of them come back, padded to the largest size rounded up to even, pixels
    (a flat grey, 10 levels brighter each frame) within the codec's loss and in order."""
    import cv2

    from nav_common.evaluation.video import write_mp4

    frames = [np.full((151 + i % 2, 201, 3), 40 + 10 * i, np.uint8) for i in range(9)]
    cap = cv2.VideoCapture(str(write_mp4(frames, tmp_path / "v.mp4")))
    back = []
    while (got := cap.read())[0]:
        back.append(got[1])
    cap.release()
    assert len(back) == 9 and {f.shape for f in back} == {(152, 202, 3)}
    grey = [float(np.median(f[:150, :200])) for f in back]
    assert all(abs(g - (40 + 10 * i)) <= 8 for i, g in enumerate(grey)) and grey == sorted(grey), grey


def test_video_format_gif_is_an_animated_gif_of_the_evaluated_episode(dataset, tmp_path):
    """--video 1 --video-format gif: one GIF per split whose frames are the episode's steps (+ an outcome frame),
    for a checkpoint's sampled policy; the re-run in the video is the evaluated episode (same per-episode seed:
    same steps)."""
    from PIL import Image

    ckpt = make_checkpoint(tmp_path / "run")
    lines = []
    assert run(["--dataset", str(dataset), "--split", "unseen_pairs", "--checkpoint", str(ckpt), "--video", "1",
                "--video-format", "gif", "--viz", "1", "--no-progress", "--episodes", "2"], on_line=lines.append) == 0
    gif = tmp_path / "run" / "eval" / "video" / ckpt.stem / "unseen_pairs-0000.gif"
    body = json.loads(Path(lines[0]["result"]).read_text())
    steps = body["episodes"][0]["steps"]
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == steps + 1  # one per action taken, then the outcome
        w, h = im.size
        assert w > 300 and h > 150
    assert not (gif.parent / "unseen_pairs-0001.gif").exists()
    png = tmp_path / "run" / "eval" / "viz" / ckpt.stem / "unseen_pairs-0000.png"
    import cv2

    img = cv2.imread(str(png))
    assert img.shape[1] >= 260  # the legend strip is at least that wide: it names every colour


def test_paths_saves_every_episodes_path_beside_the_same_rows(dataset, tmp_path):
    from nav_common.agent.path_record import paths_path, read_paths

    ckpt = make_checkpoint(tmp_path / "run")
    base = ["--dataset", str(dataset), "--split", "unseen_pairs", "--checkpoint", str(ckpt), "--no-progress"]
    assert run([*base, "--out", str(tmp_path / "plain")]) == 0
    assert run([*base, "--out", str(tmp_path / "paths"), "--paths", "--viz", "1"]) == 0
    res = tmp_path / "paths" / "eval" / f"{ckpt.stem}-unseen_pairs.json"
    plain = json.loads((tmp_path / "plain" / "eval" / res.name).read_text())["episodes"]
    rows = json.loads(res.read_text())["episodes"]
    assert rows == plain and not any("path" in r for r in rows)  # --paths changes no row
    lines = read_paths(paths_path(res))
    assert paths_path(res).name == f"{ckpt.stem}-unseen_pairs.paths.jsonl.gz"
    assert [d["index"] for d in lines] == list(range(len(rows)))
    assert [(d["episode_id"], d["success"]) for d in lines] == [(r["episode_id"], int(r["success"] > 0)) for r in rows]
    for d, r in zip(lines, rows):
        step = np.hypot(*np.diff(np.asarray(d["xz_cm"], float), axis=0).T)
        assert np.all(step > 0) and np.all(step <= 26.5)  # repeats dropped; at most one forward step apart
        assert abs(step.sum() / 100 - r["path_length"]) <= 0.015 * len(step) + 1e-9
    assert [p.name for p in (tmp_path / "paths" / "eval" / "viz" / ckpt.stem).iterdir()] == ["unseen_pairs-0000.png"]
