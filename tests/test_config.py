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
    for msg in ("unknown config key", "expected"):
        try:
            from_dict(Outer, {"lrr": 1} if msg.startswith("unknown") else {"lr": "x"})
        except ValueError as e:
            assert "\n" not in str(e)


def test_help_text_from_comments_docstrings_and_metadata():
    p = argparse.ArgumentParser()
    add_dataclass_args(p, Outer)
    text = " ".join(p.format_help().split())
    assert "image width in pixels (default: 32)" in text
    assert "Adam learning rate." in text and "free text" in text
    assert "--inner.rgb, --no-inner.rgb" in text


def test_coerce_numbers_from_files():
    assert coerce(int, 1e6) == 1000000 and coerce(float, 3) == 3.0
    with pytest.raises(ValueError):
        coerce(int, 2.5)
