"""One process supervisor for every launcher and harness (nav-train, nav-study, the bench/ fault harnesses): start
a child with its output in a log file, signal it, stop it (wait, SIGTERM, wait, SIGKILL, reap), stop them all in
reverse order.

    sup = Supervisor(env=checkout_env(OMP_WAIT_POLICY="PASSIVE"))
    p = sup.start("learner", [sys.executable, "-m", "nav_learner.learner_cli", ...], log=out / "learner.log")
    sup.signal(p, signal.SIGTERM)                # its whole process group
    code = sup.stop("learner", wait_s=120)       # a clean exit first, then SIGTERM, then SIGKILL
    sup.close()                                  # SIGKILL what is left, newest first

A child leads its own session and process group unless `new_session=False` (a child that Ctrl-C in the terminal
must reach along with us, as nav-study's nav-train): group signals then reach the grandchildren it spawned (actor
workers, a resource tracker) and never this process; a child in our group gets its signals alone. `prefix` runs
every argv under a wrapper (`ip netns exec NS`). Only this module's own children are ever signalled: by their
pid or the group they lead, never by name.
"""
from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the checkout these modules come from


def checkout_env(base: dict | None = None, **extra: str) -> dict:
    """`base` (default os.environ) plus `extra`, with this checkout first on PYTHONPATH: the children import the
    same code as the parent (a worktree, a checkout that is not the installed one)."""
    env = {**(os.environ if base is None else base), **extra}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


class Supervisor:
    """Child processes by name, in start order (see the module docstring)."""

    def __init__(self, env: dict | None = None, prefix: list[str] | tuple[str, ...] = (), new_session: bool = True):
        self.env, self.prefix, self.new_session = env, list(prefix), new_session
        self.procs: dict[str, subprocess.Popen] = {}
        self._own_group: dict[int, bool] = {}  # pid -> leads its own process group

    def start(self, name: str, argv: list[str], log: str | Path | None = None, mode: str = "ab",
              env: dict | None = None, new_session: bool | None = None, prefix: list[str] | None = None,
              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT) -> subprocess.Popen:
        """Start `argv` (under the prefix) as `name`: stdout and stderr to `log` (opened with `mode`; the child
        keeps the only handle), else to `stdout` / `stderr` (DEVNULL and with it by default); stdin DEVNULL."""
        own = self.new_session if new_session is None else new_session
        argv = [*(self.prefix if prefix is None else prefix), *argv]
        env = self.env if env is None else env
        if log is not None:
            with open(log, mode) as f:
                p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                     start_new_session=own)
        else:
            p = subprocess.Popen(argv, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, env=env,
                                 start_new_session=own)
        self.procs[name] = p
        self._own_group[p.pid] = own
        return p

    def _proc(self, which: str | subprocess.Popen) -> subprocess.Popen | None:
        return self.procs.get(which) if isinstance(which, str) else which

    def signal(self, which: str | subprocess.Popen, sig: int, group: bool = True) -> None:
        """`sig` to the child's process group (group=False, or a child in our own group: the child alone, while it
        runs). A process that is gone is not an error."""
        p = self._proc(which)
        if p is None:
            return
        try:
            if group and self._own_group.get(p.pid, False):
                os.killpg(p.pid, sig)  # the group it leads outlives it while grandchildren hold it
            elif p.poll() is None:
                os.kill(p.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, which: str | subprocess.Popen, wait_s: float = 0.0, term_s: float = 10.0, kill_s: float = 5.0,
             group: bool = True) -> int | None:
        """Wait up to wait_s for the child to exit by itself, then SIGTERM it (its group) and wait up to term_s,
        then SIGKILL and wait up to kill_s; the group is SIGKILLed at the end either way (grandchildren left in
        it). Returns the exit code, or None when it had to be killed."""
        p = self._proc(which)
        if p is None:
            return None
        killed = False
        for sig, secs in ((None, wait_s), (signal.SIGTERM, term_s), (signal.SIGKILL, kill_s)):
            if p.poll() is not None:
                break
            if sig is not None:
                self.signal(p, sig, group)
                killed = sig == signal.SIGKILL
            try:
                p.wait(secs)
            except subprocess.TimeoutExpired:
                pass
        if group:
            self.signal(p, signal.SIGKILL)  # no-op for a child in our group that has exited
        return None if killed else p.returncode

    def kill(self, which: str | subprocess.Popen, wait_s: float = 5.0) -> None:
        """SIGKILL the child (its group) and reap it."""
        p = self._proc(which)
        if p is None:
            return
        if p.poll() is None:
            self.signal(p, signal.SIGKILL)
            try:
                p.wait(wait_s)
            except subprocess.TimeoutExpired:
                pass
        self.signal(p, signal.SIGKILL)

    def stop_all(self, term_s: float = 10.0, kill_s: float = 5.0) -> None:
        """stop() every child, newest first (actors before the learner whose router they use)."""
        for name in reversed(list(self.procs)):
            self.stop(name, term_s=term_s, kill_s=kill_s)

    def close(self) -> None:
        """SIGKILL and reap every child left (and its group), newest first."""
        for name in reversed(list(self.procs)):
            self.kill(name)

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
