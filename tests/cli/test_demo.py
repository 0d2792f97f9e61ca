"""The README's main job and its promises: nav-demo writes real images; CI runs the README's test line."""
from pathlib import Path

import cv2

from nav_common.cli.demo import main

ROOT = Path(__file__).resolve().parents[2]


def test_demo_writes_pngs(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--episodes", "1", "--res", "40"]) == 0
    top = cv2.imread(str(tmp_path / "topdown.png"))
    frames = cv2.imread(str(tmp_path / "episode0_frames.png"))
    assert top is not None and top.std() > 10
    assert frames is not None and frames.std() > 10
    assert (tmp_path / "summary.json").is_file()


def test_demo_bad_scene_is_one_line(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--scene", "proc://kitchen/0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("nav-demo:") and "unknown family" in err and "\n" not in err


def _fenced_commands(text: str) -> list[str]:
    blocks = text.split("```bash\n")[1:]
    return [b.split("```")[0].strip() for b in blocks]


def test_readme_has_two_setup_commands_and_ci_runs_the_test_one():
    cmds = _fenced_commands((ROOT / "README.md").read_text())
    main_job, tests = cmds[0], cmds[1]
    assert "pytest" in tests and "pytest" not in main_job
    assert tests in (ROOT / ".ci" / "run").read_text().splitlines()
