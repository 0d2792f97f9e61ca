"""--wandb PROJECT: the trainer's rows and nav-eval's curves reach a real offline W&B run (files only, no network),
read back from the run's .wandb transaction log; no wandb process outlives its command; a missing project name
or package is one line."""
import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("wandb")  # in the test extra; the flag is opt-in, the rest of the suite never needs it

from wandb.proto import wandb_internal_pb2  # noqa: E402

from nav_common.data.dataset import write_split  # noqa: E402
from nav_common.sim.episode import EpisodeRules, sample_episode  # noqa: E402
from nav_common.sim.scenes import SceneLibrary  # noqa: E402

ROOM = "proc://room/0?w=4&d=4"
TINY = ["--env.camera.width", "36", "--env.camera.height", "36", "--policy.depth", "36,36", "--policy.hidden", "16",
        "--policy.visual_features", "16", "--num_envs", "2", "--ppo.rollout_steps", "8", "--num_updates", "2",
        "--no-progress", "--eval.num_envs", "4", "--eval.pairs", "2", "--env.max_steps", "30", "--scenes", ROOM,
        "--episodes_per_scene", "8"]


def wandb_records(path: Path) -> list:
    """The records of a .wandb file: a ':W&B' header (7 bytes), then LevelDB's log format (32 KiB blocks; each
    chunk crc32 4, length 2, type 1 = full / 2 first / 3 middle / 4 last). wandb >= 0.30 reads it in Go only."""
    data, out, pos, part = path.read_bytes(), [], 7, b""
    assert data[:4] == b":W&B"
    while pos + 7 <= len(data):
        if 32768 - pos % 32768 < 7:  # a block's tail too short for a header is zero padding
            pos += 32768 - pos % 32768
            continue
        length, kind = struct.unpack_from("<HB", data, pos + 4)
        part, pos = part + data[pos + 7:pos + 7 + length], pos + 7 + length
        if kind in (1, 4):
            rec = wandb_internal_pb2.Record()
            rec.ParseFromString(part)
            out.append(rec)
            part = b""
        elif kind == 0:
            break
    return out


def history(run_dir: Path) -> list[dict]:
    (f,) = run_dir.glob("run-*.wandb")
    return [{it.key or "/".join(it.nested_key): json.loads(it.value_json) for it in r.history.item}
            for r in wandb_records(f) if r.WhichOneof("record_type") == "history"]


def processes_with(dir_: Path) -> list[int]:
    """Live processes whose environment names this test's WANDB_DIR (a leftover wandb-core would)."""
    mark, found = f"WANDB_DIR={dir_}".encode(), []
    for p in Path("/proc").iterdir():
        try:
            if p.name.isdigit() and mark in (p / "environ").read_bytes().split(b"\0"):
                found.append(int(p.name))
        except OSError:
            pass
    return found


def test_trainer_rows_and_eval_curves_reach_an_offline_run(tmp_path, monkeypatch):
    import wandb

    from nav_common.evaluation.cli import run as nav_eval
    from nav_learner.local_trainer import main as train

    wb, run = tmp_path / "wb", tmp_path / "run"
    monkeypatch.setenv("WANDB_DIR", str(wb))  # wandb-core inherits it: processes_with() finds a leftover one
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.delenv("WANDB_MODE", raising=False)  # the flags set the mode
    try:
        train(["--log_dir", str(run), "--wandb", "navfleet-test", "--wandb_mode", "offline", *TINY])
        (trained,) = wb.glob("wandb/offline-run-*")
        grid, rng = SceneLibrary().get(ROOM).grid, np.random.default_rng(0)
        write_split(tmp_path / "data", "unseen_pairs",
                    [sample_episode(grid, ROOM, rng, f"u-{i}", EpisodeRules(max_geodesic=4.0)) for i in range(2)])
        ckpt = sorted((run / "checkpoints").glob("*.pt"))[-1]
        assert nav_eval(["--dataset", str(tmp_path / "data"), "--split", "unseen_pairs", "--checkpoint", str(ckpt),
                         "--no-progress", "--bootstrap", "10", "--wandb", "navfleet-test", "--wandb-mode",
                         "offline"]) == 0
    finally:
        wandb.teardown()  # ends this process's wandb-core, as interpreter exit does for a command
    rows = history(trained)
    steps = [x["train/env_steps"] for x in rows if "train/policy_loss" in x]
    assert steps == [16, 32]  # both updates, x = env steps, as in TensorBoard
    assert all(x["env_steps"] == x["train/env_steps"] for x in rows if "train/policy_loss" in x)
    assert {"train/entropy", "train/value_loss", "train/sps", "train/success"} <= set(rows[0])
    (evaluated,) = set(wb.glob("wandb/offline-run-*")) - {trained}
    (row,) = history(evaluated)
    line = json.loads((run / "eval.jsonl").read_text().splitlines()[-1])
    assert row["env_steps"] == line["env_steps"] == 32
    assert row["eval/unseen_pairs/success"] == line["success"] and row["eval/unseen_pairs/spl"] == line["spl"]
    assert processes_with(wb) == []


def test_online_without_a_login_is_one_line(tmp_path, monkeypatch, capsys):
    """The default mode with no API key (and no network here): exit 2 and the way out, not wandb's traceback."""
    import wandb

    from nav_learner.local_trainer import cli

    for var in ("WANDB_MODE", "WANDB_API_KEY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc login either
    try:
        assert cli(["--log_dir", str(tmp_path / "run"), "--wandb", "p", "--wandb_mode", "online", *TINY]) == 2
    finally:
        wandb.teardown()
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("python -m nav_learner.local_trainer: error: --wandb p:") and "offline" in err[-1]


@pytest.mark.parametrize("entry,argv,words", [
    ("trainer", ["--wandb", " "], "give a project name"),
    ("trainer", ["--wandb_mode", "sometimes"], "sometimes"),
    ("trainer", ["--wandb", "p"], "pip install wandb"),
    ("learner", ["--wandb", "p"], "pip install wandb"),
    ("eval", ["--wandb", "p", "--expert", "--dataset", ".", "--split", "all"], "pip install wandb"),
])
def test_bad_wandb_flags_are_one_line_exit_2(entry, argv, words, monkeypatch, capsys):
    from nav_common.evaluation.cli import main as nav_eval
    from nav_learner.learner_cli import main as learner
    from nav_learner.local_trainer import cli as trainer

    # sys.modules["wandb"] = None is how Python itself spells "not importable": a machine without the package
    monkeypatch.setitem(sys.modules, "wandb", None)
    f = {"trainer": trainer, "learner": learner, "eval": nav_eval}[entry]
    assert f(argv + (TINY if entry != "eval" else [])) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) <= 2  # at most argparse's usage line, then the one message


def test_nav_train_passes_the_project_to_nav_eval_in_flags_it_parses(tmp_path):
    """nav-train hands --wandb / --wandb_mode (learner flags, either spelling) to nav-eval too, through the run's
    config file nav-eval reads: its curves land in the learner's project, in the same mode."""
    import dataclasses

    from nav_common.cli.flags import typed
    from nav_common.evaluation.cli import from_config, parser
    from nav_learner.benchmark import DEFAULT
    from nav_learner.nav_train import eval_argv, learner_argv, parser as train_parser
    from nav_learner.service_config import parse_args, save_config

    def evaluator(extra):
        a, extra = train_parser().parse_known_args(["--out", str(tmp_path / "run"), *extra])
        cfg, svc = parse_args(learner_argv(a, extra, dataclasses.replace(DEFAULT, train=a.pairs), tmp_path / "data",
                                           "run1", "tcp/127.0.0.1:1"))
        argv = eval_argv(a, save_config(tmp_path / "run_config.json", cfg, svc))[2:]  # after "-m nav_common..."
        p = parser()
        ns = p.parse_args(argv)
        from_config(ns, typed(p, argv))
        return ns

    for extra in (["--ppo.lr", "1e-3", "--wandb", "proj", "--wandb_mode", "offline"],
                  ["--wandb=proj", "--wandb-mode=offline", "--seed", "1"]):
        ns = evaluator(extra)
        assert (ns.wandb, ns.wandb_mode) == ("proj", "offline")
    ns = evaluator(["--ppo.lr", "1"])
    assert ns.wandb is None and ns.wandb_mode == "auto"
