"""No traceback from any command: bad flags, bad values, missing and corrupt files and internal errors are one
line on stderr with exit code 2 (bad input) or 1 (internal error); --debug / NAVFLEET_DEBUG=1 show the traceback.

A few cases run as real processes (interpreter start, `python -m`); the rest call the same `main` in-process,
which is the console script's whole code path minus the interpreter start (~2 s of imports each)."""
from __future__ import annotations

import importlib
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from nav_common.cli import dataset, demo
from nav_common.cli.errors import DEBUG_ENV, UsageError, run_cli
from nav_learner import local_trainer

ROOT = Path(__file__).resolve().parents[2]
BUG = "import sys; from nav_common.cli.errors import run_cli; sys.exit(run_cli(lambda argv: 1 / 0, prog='nav-bug'))"


def one_error_line(err: str, prog: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"{prog}: "), err
    return lines[0]


@pytest.fixture
def files(tmp_path):
    (tmp_path / "corrupt.json").write_text('{"episodes": [')
    (tmp_path / "corrupt.json.gz").write_bytes(b"\x1f\x8bgarbage")
    (tmp_path / "corrupt.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    return tmp_path


def test_real_processes_one_line_and_exit_code(files):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    env.pop(DEBUG_ENV, None)
    py = sys.executable
    runs = {  # name: (argv, prog, exit code, text the line must hold)
        "dataset": ([py, "-m", "nav_common.cli.dataset", "check", str(files / "missing")], "nav-dataset", 2,
                    "no such file"),
        "demo": ([py, "-m", "nav_common.cli.demo", "--res", "big"], "nav-demo", 2, "invalid int value: 'big'"),
        "trainer": ([py, "-m", "nav_learner.local_trainer", "--config", str(files / "corrupt.json")],
                    "python -m nav_learner.local_trainer", 2, "invalid JSON"),
        "bug": ([py, "-c", BUG], "nav-bug", 1, "internal error: ZeroDivisionError: division by zero"),
    }
    # Started together: the interpreter starts overlap instead of adding up.
    procs = {k: subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for k, (argv, *_rest) in runs.items()}
    debug = subprocess.run([py, "-c", BUG, "--debug"], capture_output=True, text=True, env=env, timeout=60)
    for k, p in procs.items():
        out, err = p.communicate(timeout=120)
        _, prog, code, text = runs[k]
        assert p.returncode == code, (k, err)
        assert text in one_error_line(err, prog) and "Traceback" not in out
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "ZeroDivisionError" in debug.stderr


CASES = [  # (main, argv, prog, text the one line must hold)
    (dataset.main, ["--nope"], "nav-dataset", "arguments are required: cmd"),
    (dataset.main, ["build"], "nav-dataset", "required: --out"),
    (dataset.main, ["show", "--out", "{tmp}/o", "--episodes", "many"], "nav-dataset", "invalid int value: 'many'"),
    (dataset.main, ["check", "{tmp}/missing"], "nav-dataset", "no such file"),
    (dataset.main, ["check", "{tmp}/corrupt.json.gz"], "nav-dataset", "corrupt gzip"),
    (demo.main, ["--bogus"], "nav-demo", "unrecognized arguments: --bogus"),
    (demo.main, ["--episodes", "0"], "nav-demo", "--episodes and --camera must be positive"),
    (demo.main, ["--scene", "missing.glb", "--scene-dir", "{tmp}", "--out", "{tmp}/o"], "nav-demo", "not found"),
    (demo.main, ["--scene", "corrupt.glb", "--scene-dir", "{tmp}", "--out", "{tmp}/o"], "nav-demo", "corrupt.glb"),
    (local_trainer.cli, ["--no-such-flag", "1"], "python -m nav_learner.local_trainer", "unrecognized arguments"),
    (local_trainer.cli, ["--ppo.lr", "fast"], "python -m nav_learner.local_trainer", "expected a number, got 'fast'"),
    (local_trainer.cli, ["--config", "{tmp}/missing.toml"], "python -m nav_learner.local_trainer",
     "cannot read config file"),
    (local_trainer.cli, ["--episode_file", "{tmp}/corrupt.json"], "python -m nav_learner.local_trainer",
     "not valid JSON"),
    (local_trainer.cli, ["--env.camera.width", "32", "--env.camera.height", "32", "--policy.depth", "64", "64"],
     "python -m nav_learner.local_trainer", "--policy.depth 64 64 must equal the camera's"),
    (local_trainer.cli, ["--scenes", "proc://kitchen/0"], "python -m nav_learner.local_trainer", "unknown family"),
]


@pytest.mark.parametrize("main,argv,prog,text", CASES, ids=lambda v: None if callable(v) else str(v)[:40])
def test_bad_input_is_one_line_exit_2(main, argv, prog, text, files, capsys, monkeypatch):
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    assert main([a.replace("{tmp}", str(files)) for a in argv]) == 2
    assert text in one_error_line(capsys.readouterr().err, prog)


def test_every_console_script_follows_the_convention(capsys, monkeypatch):
    """Each [project.scripts] entry (nav-dataset, nav-demo and any added later) turns an unknown flag into one
    line and exit 2, and --help into exit 0."""
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert {"nav-dataset", "nav-demo"} <= set(scripts)
    for name, target in scripts.items():
        module, attr = target.split(":")
        main = getattr(importlib.import_module(module), attr)
        assert main(["--definitely-not-a-flag"]) == 2, name
        one_error_line(capsys.readouterr().err, name)
        assert main(["--help"]) == 0, name
        capsys.readouterr()


def test_wrapper_codes_debug_and_messages(capsys, monkeypatch):
    monkeypatch.delenv(DEBUG_ENV, raising=False)

    def bug(argv):
        return {}["missing key"]

    assert run_cli(bug, [], prog="t") == 1
    line = one_error_line(capsys.readouterr().err, "t")
    assert "internal error: KeyError" in line and "--debug" in line and DEBUG_ENV in line
    assert run_cli(lambda argv: open("/no/such/file"), [], prog="t") == 2  # an OSError is bad input
    assert one_error_line(capsys.readouterr().err, "t") == "t: error: No such file or directory: /no/such/file"

    def multi(argv):
        raise UsageError("first\nsecond")

    assert run_cli(multi, [], prog="t") == 2
    assert one_error_line(capsys.readouterr().err, "t") == "t: error: first; second"
    assert run_cli(lambda argv: 3, [], prog="t") == 3 and run_cli(lambda argv: {"a": 1}, [], prog="t") == 0
    seen = []
    assert run_cli(seen.append, ["--debug", "x"], prog="t") == 0 and seen == [["x"]]  # --debug is not passed on
    with pytest.raises(KeyError):
        run_cli(bug, ["--debug"], prog="t")
    monkeypatch.setenv(DEBUG_ENV, "1")
    with pytest.raises(KeyError):
        run_cli(bug, [], prog="t")


def test_version_on_every_console_script(capsys):
    """--version answers on every command, even those whose parser has required flags (nav-eval)."""
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    for name, entry in scripts.items():
        mod, fn = entry.split(":")
        assert getattr(importlib.import_module(mod), fn)(["--version"]) == 0, name
        out = capsys.readouterr().out.strip()
        assert out.startswith(f"{name} (navfleet) {version}"), (name, out)


HEAVY = ("torch", "zenoh", "numpy", "scipy", "trimesh", "embreex", "numba", "skfmm", "cv2", "matplotlib", "rich",
         "tensorboard", "wandb")
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
HELPS = [(name, []) for name in SCRIPTS] + [("nav-dataset", [sub]) for sub in ("build", "show", "check")]


@pytest.mark.parametrize("name,sub", HELPS, ids=[" ".join([n, *s]) for n, s in HELPS])
def test_help_imports_nothing_heavy(name, sub):
    """`--help` of every console script (and subcommand) answers from the parser alone, in a fresh interpreter:
    the modules it imports are counted (not timed), and none of the heavy libraries (torch, zenoh, trimesh,
    Embree, numba, matplotlib...: seconds each on a loaded box) is among them. (Whole help sentences from the
    config comments: tests/cli/test_config.py.)"""
    module, attr = SCRIPTS[name].split(":")
    code = (f"import contextlib, io, sys, json; from {module} import {attr} as main\n"
            f"with contextlib.redirect_stdout(io.StringIO()) as f: rc = main({[*sub, '--help']!r})\n"
            f"print(json.dumps([rc, len(sys.modules), [m for m in {HEAVY!r} if m in sys.modules], f.getvalue()]))")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "100"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    import json

    rc, count, heavy, text = json.loads(p.stdout.splitlines()[-1])
    assert rc == 0 and heavy == [] and count < 250, (count, heavy, p.stderr)
    assert "usage:" in text and "--version" not in text.split("usage:")[0]
