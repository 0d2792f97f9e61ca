"""One error convention for every navfleet command: one line on stderr, a meaningful exit code, no traceback.

    def main(argv: list[str] | None = None) -> int:
        return run_cli(_main, argv, prog="nav-thing")      # _main(argv) parses with argparse and does the work

    if __name__ == "__main__":
        sys.exit(main())

Exit codes (what the console scripts return):

    0    success (`_main` returned None, 0 or any non-int value such as a result dict)
    1    an internal error: an exception the command did not expect, i.e. a bug; the line says so
    2    bad input: unknown flag, bad value, refused config combination, missing / unreadable / corrupt file, bad
         scene or episode (UsageError, argparse errors, SceneError, EpisodeError, DatasetError, CheckpointError, EvalError, OSError)
    130  interrupted (Ctrl-C)

`--version` anywhere on the command line prints the version and exits 0 (nav_common/cli/version.py).
An int returned by `_main` is passed through (nav-dataset check returns 1 when it finds problems). `--debug`
anywhere on the command line (removed before `_main` sees argv) or NAVFLEET_DEBUG=1 re-raises instead, so
the full traceback shows. argparse's own usage errors (normally a usage block plus a line) become one line:
for the duration of the call ArgumentParser.error raises UsageError, so no parser needs changing.
"""
from __future__ import annotations

import argparse
import os
import sys
from contextlib import contextmanager
from typing import Any, Callable, Iterator
import threading

from nav_common.errors import CheckpointError, DatasetError, EpisodeError, EvalError, SceneError
from nav_common.cli.version import VERSION_FLAG, version_line

DEBUG_FLAG = "--debug"
DEBUG_ENV = "NAVFLEET_DEBUG"
EXIT_OK, EXIT_INTERNAL, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """The command line or a config value is wrong; the message says which flag and how to fix it."""


# What the user can fix: reported as plain errors with exit 2. Everything else is a bug (exit 1).
INPUT_ERRORS: tuple[type[BaseException], ...] = (UsageError, argparse.ArgumentError, SceneError, EpisodeError,
                                                 DatasetError, CheckpointError, EvalError, OSError)


def one_line(e: BaseException) -> str:
    """The exception's message on one line (an OSError as 'reason: path'); the type name if it has none."""
    if isinstance(e, OSError) and e.strerror:
        msg = f"{e.strerror}: {e.filename}" if e.filename else e.strerror
    else:
        msg = str(e)
    lines = [line.strip() for line in msg.splitlines() if line.strip()]
    return "; ".join(lines) or type(e).__name__


@contextmanager
def _one_line_argparse() -> Iterator[None]:
    original = argparse.ArgumentParser.error

    def error(self: argparse.ArgumentParser, message: str):
        raise UsageError(f"{message} (see {self.prog} --help)")

    argparse.ArgumentParser.error = error  # type: ignore[method-assign]
    try:
        yield
    finally:
        argparse.ArgumentParser.error = original  # type: ignore[method-assign]


def debug_requested(argv: list[str]) -> bool:
    return DEBUG_FLAG in argv or os.environ.get(DEBUG_ENV, "").lower() not in ("", "0", "false", "no")


def run_cli(main: Callable[[list[str]], Any], argv: list[str] | None = None, prog: str | None = None) -> int:
    """Run `main(argv)` under the convention above and return the exit code (never raises, except in debug)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(argv)
    argv = [a for a in argv if a != DEBUG_FLAG]
    prog = prog or os.path.basename(sys.argv[0]) or "navfleet"

    if VERSION_FLAG in argv:
        print(version_line(prog))  # every command, before its parser (required flags) and its imports
        return EXIT_OK
    if not debug:  # a library's background thread (TensorBoard's writer on a full disk) reports in one line too

        threading.excepthook = lambda a: print(f"{prog}: error in thread {a.thread.name if a.thread else '?'}: "
                                               f"{type(a.exc_value).__name__}: {one_line(a.exc_value)}",
                                               file=sys.stderr)
    try:
        with _one_line_argparse():
            result = main(argv)
    except SystemExit as e:  # --help / --version (0), or a command that chose its own code
        if e.code is None or isinstance(e.code, int):
            return int(e.code or 0)
        print(f"{prog}: error: {e.code}", file=sys.stderr)  # sys.exit("message")
        return EXIT_USAGE
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except INPUT_ERRORS as e:
        if debug:
            raise
        print(f"{prog}: error: {one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:
        if debug:
            raise
        print(f"{prog}: internal error: {type(e).__name__}: {one_line(e)} (a bug; rerun with {DEBUG_FLAG} or "
              f"{DEBUG_ENV}=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL
    return result if isinstance(result, int) and not isinstance(result, bool) else EXIT_OK
