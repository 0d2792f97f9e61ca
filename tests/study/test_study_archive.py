"""nav_learner.study.archive's pieces on their own (the whole pack -> unpack -> report round trip runs on a real tiny
study in test_study_e2e): what a pack may contain, which paths it rewrites, which settings must agree, and what the
dataset fingerprint sees."""
from __future__ import annotations

import dataclasses
import io
import json
import tarfile

import pytest

from nav_common.config import to_dict
from nav_learner.study import archive
from nav_learner.study.config import StudyConfig
from nav_common.data.dataset import write_split
from nav_learner.local_trainer import sample_episodes
from nav_common.sim.scenes import SceneLibrary


def _tar(path, members):
    with tarfile.open(path, "w:xz") as tar:
        for info, body in members:
            tar.addfile(info, io.BytesIO(body) if body is not None else None)


def test_extract_takes_plain_files_inside_the_run_folder_only(tmp_path):
    ok = tarfile.TarInfo("eval/a.json")
    ok.size = 2
    _tar(tmp_path / "ok.tar.xz", [(ok, b"{}")])
    archive._extract(tmp_path / "ok.tar.xz", tmp_path / "run")
    assert (tmp_path / "run" / "eval" / "a.json").read_text() == "{}"
    up = tarfile.TarInfo("../escaped.json")
    up.size = 2
    link = tarfile.TarInfo("link")
    link.type, link.linkname = tarfile.SYMTYPE, "/etc/passwd"
    for name, member in (("up", (up, b"{}")), ("link", (link, None))):
        _tar(tmp_path / f"{name}.tar.xz", [member])
        with pytest.raises(archive.PackError, match="not a plain file inside the run folder"):
            archive._extract(tmp_path / f"{name}.tar.xz", tmp_path / "run2")
    assert not (tmp_path / "escaped.json").exists() and not (tmp_path / "run2").exists()  # nothing written
    (tmp_path / "cut.tar.xz").write_bytes((tmp_path / "ok.tar.xz").read_bytes()[:40])
    with pytest.raises(archive.PackError, match="unreadable pack"):
        archive._extract(tmp_path / "cut.tar.xz", tmp_path / "run3")


def test_rewrite_moves_paths_under_the_old_folder_and_nothing_else():
    rec = {"checkpoint": "/old/abs/runs/ppo/seed0/checkpoints/ckpt-1.pt", "eval": {"s": "small/runs/ppo/x.json"},
           "other": ["smallish/runs/y.json", "/old/absent", 3, None], "view": "small"}
    got = archive._rewrite(rec, ["small", "/old/abs"], "/new")
    assert got == {"checkpoint": "/new/runs/ppo/seed0/checkpoints/ckpt-1.pt", "eval": {"s": "/new/runs/ppo/x.json"},
                   "other": ["smallish/runs/y.json", "/old/absent", 3, None], "view": "small"}


def test_config_mismatch_names_training_settings_only():
    cfg = StudyConfig()
    packed = to_dict(dataclasses.replace(cfg, out="elsewhere", seeds=[5], margin=0.1, bootstrap=10))
    assert archive.config_mismatch(packed, cfg) == []
    packed["ppo_lr"], packed["val_family"] = 0.003, "warren"
    assert archive.config_mismatch(packed, cfg) == [f"ppo_lr=0.003 (this study: {cfg.ppo_lr!r})",
                                                    "val_family='warren' (this study: 'apartment')"]


def test_fingerprint_follows_the_episodes_and_the_build_settings(tmp_path):
    from nav_learner.study.data import MANIFEST

    eps = sample_episodes(SceneLibrary(), ["proc://train/0?seed=0&size=0.6"], 3, seed=0)
    for name in ("a", "b", "c"):
        write_split(tmp_path / name, "train", eps)
        (tmp_path / name / MANIFEST).write_text(json.dumps({"train_family": "apartment"}))
    fp = {n: archive.fingerprint(tmp_path / n, tmp_path / n) for n in "abc"}
    assert fp["a"] == fp["b"]  # two builds of the same episodes (gzip headers carry their own times)
    moved = [dataclasses.replace(eps[0], goal_position=[eps[0].goal_position[0] + 0.25, *eps[0].goal_position[1:]]),
             *eps[1:]]
    write_split(tmp_path / "c", "train", moved)
    assert archive.fingerprint(tmp_path / "c", tmp_path / "c") != fp["a"]
    (tmp_path / "b" / MANIFEST).write_text(json.dumps({"train_family": "warren"}))
    assert archive.fingerprint(tmp_path / "b", tmp_path / "b") != fp["a"]
