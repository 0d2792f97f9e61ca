"""Typed configs: flags from nested dataclasses, precedence defaults < file < flags, strict round trips."""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from typing import Literal

import pytest

from nav_common.config import add_dataclass_args, coerce, config_from_args, from_dict, to_dict
from nav_common.sim.env import EnvConfig
from nav_common.agent.policy import PolicyConfig
from nav_common.sim.render import CameraSpec
from nav_learner.bc import BCConfig
from nav_learner.ppo import PPOConfig
from nav_learner.train_config import TrainConfig


@dataclass
class Inner:
    width: int = 64  # image width in pixels
    shape: tuple[int, int] = (64, 64)
    rgb: bool = False


@dataclass
class Outer:
    name: str = "run"
    lr: float = 2.5e-4
    """Adam learning rate."""
    algo: Literal["ppo", "bc"] = "ppo"
    scenes: list[str] = field(default_factory=lambda: ["a", "b"])
    limit: int | None = None
    inner: Inner = field(default_factory=lambda: Inner(width=32))  # a parent default that differs from Inner()
    note: str = field(default="", metadata={"help": "free text"})


def parse(argv, cls=Outer, file=None):
    p = argparse.ArgumentParser(exit_on_error=False)
    p.add_argument("--config")
    p.add_argument("--verbose", action="store_true")  # a foreign option must be left alone
    add_dataclass_args(p, cls)
    return config_from_args(cls, p.parse_args(argv), file=file)


def test_defaults_and_flags():
    assert parse([]) == Outer()
    cfg = parse(["--lr", "1e-3", "--algo", "bc", "--scenes", "x", "y", "z", "--limit", "5", "--inner.width", "48",
                 "--inner.shape", "40,40", "--inner.rgb", "--verbose"])
    assert cfg.lr == 1e-3 and cfg.algo == "bc" and cfg.scenes == ["x", "y", "z"] and cfg.limit == 5
    assert cfg.inner == Inner(width=48, shape=(40, 40), rgb=True)
    assert parse(["--inner.shape", "36", "48"]).inner.shape == (36, 48)
    assert parse(["--no-inner.rgb"]).inner.rgb is False
    assert parse(["--limit", "none"]).limit is None


def test_nested_default_comes_from_the_parent():
    assert parse([]).inner.width == 32  # Outer's default_factory, not Inner's own 64
    assert parse(["--inner.rgb"]).inner.width == 32
    assert from_dict(Outer, {"inner": {"rgb": True}}).inner == Inner(width=32, rgb=True)


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_precedence_defaults_file_flags(tmp_path, suffix):
    path = tmp_path / f"cfg{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps({"lr": 0.01, "name": "file", "inner": {"shape": [36, 36]}}))
    else:
        path.write_text('lr = 0.01\nname = "file"\n[inner]\nshape = [36, 36]\n')
    cfg = parse(["--config", str(path), "--lr", "0.5"])
    assert cfg.lr == 0.5  # flag beats file
    assert cfg.name == "file" and cfg.inner.shape == (36, 36)  # file beats defaults
    assert cfg.inner.width == 32 and cfg.algo == "ppo"  # untouched defaults stay
    assert parse([], file=path).lr == 0.01  # the file argument works without --config too


def test_round_trip_of_the_project_configs():
    for cfg in (EnvConfig(max_steps=100), PolicyConfig(depth=(40, 40), rnn="lstm"), PPOConfig(lr=1e-3),
                TrainConfig(algo="bc", scenes=["proc://train/1?seed=0"], policy=PolicyConfig(hidden=64))):
        d = to_dict(cfg)
        json.dumps(d)  # plain JSON types only
        assert from_dict(type(cfg), json.loads(json.dumps(d))) == cfg
    p = argparse.ArgumentParser()
    add_dataclass_args(p, EnvConfig)
    cfg = config_from_args(EnvConfig, p.parse_args(["--camera.width", "40", "--no-sliding"]))
    assert cfg.camera.width == 40 and cfg.sliding is False and cfg.max_steps == 500


def test_strict_and_one_line_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown config key 'lrr'"):
        from_dict(Outer, {"lrr": 1})
    with pytest.raises(ValueError, match=r"unknown config key inner\.'depth'"):
        from_dict(Outer, {"inner": {"depth": 1}})
    with pytest.raises(ValueError, match=r"inner\.shape: expected 2 values"):
        from_dict(Outer, {"inner": {"shape": [1, 2, 3]}})
    with pytest.raises(ValueError, match=r"inner\.width: expected an integer, got 'wide'"):
        from_dict(Outer, {"inner": {"width": "wide"}})
    with pytest.raises(ValueError, match="lr: expected a number"):
        from_dict(Outer, {"lr": True})  # a bool is not a number
    with pytest.raises(ValueError, match="not one of 'ppo', 'bc'"):
        from_dict(Outer, {"algo": "sac"})
    with pytest.raises(argparse.ArgumentError, match="expected a number, got 'fast'"):
        parse(["--lr", "fast"])
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="invalid JSON"):
        parse([], file=bad)
    for bad, msg in (({"lrr": 1}, "unknown config key 'lrr'"), ({"lr": "x"}, "lr: expected a number, got 'x'")):
        with pytest.raises(ValueError, match=msg) as e:
            from_dict(Outer, bad)
        assert "\n" not in str(e.value)


def test_help_text_from_comments_docstrings_and_metadata():
    p = argparse.ArgumentParser()
    add_dataclass_args(p, Outer)
    text = " ".join(p.format_help().split())
    assert "image width in pixels (default: 32)" in text
    assert "Adam learning rate." in text and "free text" in text
    assert "--inner.rgb, --no-inner.rgb" in text


@dataclass
class Wrapped:
    resume: bool = False  # continue from the latest checkpoint ("auto": only if there is one;
    #   a fresh start needs --no-resume)
    # -- a section ---------------------------------------------------------------------------------------------
    # SPL's l: the simulator's distance at reset;
    # "episode": the episode's recorded one.
    spl: str = "sim"
    plain: int = 1


def test_help_keeps_whole_sentences_of_wrapped_and_leading_comments():
    """A trailing comment continues on the `#   ...` lines under it, a field without one takes the comment block
    right above it (not the section rule): neither help stops where the source line wrapped."""
    from nav_common.config import _field_docs

    docs = _field_docs(Wrapped)
    assert docs["resume"] == 'continue from the latest checkpoint ("auto": only if there is one; a fresh start needs --no-resume)'
    assert docs["spl"] == "SPL's l: the simulator's distance at reset; \"episode\": the episode's recorded one."
    assert "plain" not in docs
    from nav_learner.service_config import ServiceConfig

    svc = _field_docs(ServiceConfig)  # the real configs: every paragraph of a wrapped comment reaches --help
    assert svc["resume"].endswith("nav_learner/resume.py)") and svc["eval_every"].endswith("--eval.num_envs envs")
    assert _field_docs(EnvConfig)["goal_frame"].startswith('"agent": habitat')


def test_coerce_numbers_from_files():
    assert coerce(int, 1e6) == 1000000 and coerce(float, 3) == 3.0
    with pytest.raises(ValueError):
        coerce(int, 2.5)


def train_parse(argv, file=None):
    p = argparse.ArgumentParser(exit_on_error=False)
    p.add_argument("--config")
    add_dataclass_args(p, TrainConfig)
    return config_from_args(TrainConfig, p.parse_args(argv), file=file)


def test_policy_preset_flag_then_overrides(tmp_path):
    cfg = train_parse(["--policy.preset", "paper", "--policy.hidden", "128"])
    assert cfg.policy == PolicyConfig.preset("paper", hidden=128)  # preset first, the explicit flag on top
    assert train_parse([]).policy == PolicyConfig()
    path = tmp_path / "run.toml"
    path.write_text('[policy]\npreset = "paper"\nrnn = "gru"\n')
    assert train_parse([], file=path).policy == PolicyConfig.preset("paper", rnn="gru")
    assert train_parse(["--policy.preset", "cpu"], file=path).policy == PolicyConfig(rnn="gru")  # the flag's preset
    d = to_dict(train_parse(["--policy.preset", "paper"]))
    assert "preset" not in d["policy"] and from_dict(TrainConfig, d).policy == PolicyConfig.preset("paper")
    with pytest.raises(ValueError, match="policy.preset: 'huge' is not one of 'cpu', 'paper'"):
        from_dict(TrainConfig, {"policy": {"preset": "huge"}})
    with pytest.raises(argparse.ArgumentError, match="invalid choice: 'huge'"):
        train_parse(["--policy.preset", "huge"])


def cam(h, w=None, **kw):
    return EnvConfig(camera=CameraSpec(w or h, h, **kw))


@pytest.mark.parametrize("kw,flags", [
    (dict(env=cam(32), policy=PolicyConfig(depth=(40, 40))), "--policy.depth 40 40 must equal the camera's "
                                                             "--env.camera.height 32 --env.camera.width 32"),
    (dict(env=cam(64, rgb=True)), "--policy.rgb is False but --env.camera.rgb is True"),
    (dict(env=cam(8), policy=PolicyConfig(depth=(8, 8))), r"--policy.depth \(8, 8\): .* \[16, 256\]"),
    (dict(env=cam(300, 64), policy=PolicyConfig(depth=(300, 64))), r"--policy.depth \(300, 64\)"),
    (dict(env=cam(32), policy=PolicyConfig.preset("paper", depth=(32, 32))), "--policy.encoder=resnet50 .* 64x64"),
    (dict(policy=PolicyConfig(num_actions=6)), "--policy.num_actions 6: the env has 4 actions"),
    (dict(num_envs=1), r"--ppo.num_minibatches 2 > --num_envs 1"),
    (dict(num_envs=0), "--num_envs must be >= 1, got 0"),
    (dict(ppo=PPOConfig(rollout_steps=0)), "--ppo.rollout_steps must be >= 1"),
    (dict(ppo=PPOConfig(epochs=0)), "--ppo.epochs must be >= 1"),
    (dict(num_updates=0), "--num_updates must be >= 1"),
    (dict(ppo=PPOConfig(lr=float("nan"))), "--ppo.lr must be > 0, got nan"),
    (dict(ppo=PPOConfig(gamma=1.5)), r"--ppo.gamma 1.5 must be in \(0, 1\]"),
    (dict(algo="bc", bc=BCConfig(batch_size=0)), "--bc.batch_size must be >= 1"),
    (dict(env=cam(64, hfov=180.0)), r"--env.camera.hfov 180.0 must be in \(0, 180\)"),
    (dict(env=EnvConfig(max_steps=0)), "--env.max_steps must be >= 1"),
    (dict(scenes=[]), "--scenes: give at least one"),
])
def test_train_config_refuses_what_cannot_work(kw, flags):
    with pytest.raises(ValueError, match=flags) as e:
        TrainConfig(**kw).check()
    assert "\n" not in str(e.value)


def test_train_config_accepts_small_and_paper_cameras():
    for hw in ((16, 16), (32, 32), (40, 40), (24, 64), (256, 256)):
        TrainConfig(env=cam(*hw), policy=PolicyConfig(depth=hw)).check()
    TrainConfig(env=cam(256), policy=PolicyConfig.preset("paper", depth=(256, 256))).check()
    TrainConfig(algo="bc", num_envs=1).check()  # minibatches over envs are PPO's business only
