"""`--version` for every navfleet command: run_cli (nav_common/cli/errors.py) answers it before the command's
own parser runs, so a command with required arguments still answers, and no command imports torch for it."""
from __future__ import annotations
from pathlib import Path
from importlib import metadata
import re
import sys

VERSION_FLAG = "--version"


def navfleet_version() -> str:
    """The installed distribution's version; the checkout's pyproject.toml when run from a source tree."""

    pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
    if pyproject.is_file():  # a checkout (PYTHONPATH or editable): its own version, not another install's

        m = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.M)
        if m:
            return m.group(1)

    try:
        return metadata.version("navfleet")
    except metadata.PackageNotFoundError:
        return "unknown"


def version_line(prog: str) -> str:
    return f"{prog} (navfleet) {navfleet_version()}, Python {sys.version.split()[0]}"
