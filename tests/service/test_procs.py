"""The one process supervisor (nav_common/procs.py) nav-train, nav-study and the bench harnesses start and stop
their children with: output to a log, the child's own process group, stop = wait, SIGTERM, wait, SIGKILL, reap."""
import os
import signal
import sys
import time

from nav_common.procs import ROOT, Supervisor, checkout_env

PY = sys.executable
# A child that prints, exits 7 on SIGTERM (as nav-train exits nonzero when stopped) and spawns a grandchild.
POLITE = ("import signal, subprocess, sys, time; print('up', flush=True); "
          "signal.signal(signal.SIGTERM, lambda *_: sys.exit(7)); "
          "g = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); "
          "print(g.pid, flush=True); time.sleep(60)")
ALONE = ("import signal, sys, time; print('up', flush=True); signal.signal(signal.SIGTERM, lambda *_: sys.exit(7)); "
         "time.sleep(60)")
DEAF = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('up', flush=True); time.sleep(60)"


def wait_for(path, text, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.is_file() and text in path.read_text():
            return path.read_text()
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in {path}")


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return open(f"/proc/{pid}/stat").read().split()[2] == "Z"  # a zombie: dead, its parent not reaped it yet


def test_stop_sends_sigterm_then_kills_the_group_grandchildren_included(tmp_path):
    with Supervisor(prefix=[PY]) as sup:
        p = sup.start("polite", ["-c", POLITE], log=tmp_path / "polite.log")
        deadline = time.monotonic() + 20
        while len(wait_for(tmp_path / "polite.log", "up").split()) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        grandchild = int((tmp_path / "polite.log").read_text().split()[1])
        assert os.getpgid(p.pid) == p.pid != os.getpgrp()  # its own group
        assert sup.stop("polite", wait_s=0.1, term_s=10) == 7  # SIGTERM was enough: its own exit code
        deadline = time.monotonic() + 5
        while not gone(grandchild) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert gone(grandchild)


def test_a_child_that_ignores_sigterm_is_killed_and_stop_says_so(tmp_path):
    with Supervisor(prefix=[PY]) as sup:  # closed (SIGKILL of what is left) even when an assertion fails
        p = sup.start("deaf", ["-c", DEAF], log=tmp_path / "deaf.log", mode="w")
        wait_for(tmp_path / "deaf.log", "up")
        # killed, not waited out: only SIGKILL ends a child that ignores SIGTERM before its 60 s sleep
        assert sup.stop(p, term_s=0.5, kill_s=5) is None and p.returncode == -signal.SIGKILL


def test_a_child_in_our_group_gets_signals_alone(tmp_path):
    # ALONE spawns no grandchild: one left in our own group would outlive the test (nothing may killpg it)
    with Supervisor(prefix=[PY], new_session=False) as sup:
        p = sup.start("same-group", ["-c", ALONE], log=tmp_path / "g.log")
        wait_for(tmp_path / "g.log", "up")
        assert os.getpgid(p.pid) == os.getpgrp()
        sup.signal(p, signal.SIGTERM)  # os.kill of the child, never killpg of our own group
        assert p.wait(10) == 7
        sup.signal(p, signal.SIGTERM)  # gone: not an error


def test_stop_all_is_newest_first_and_waits_for_a_clean_exit_first(tmp_path):
    order = tmp_path / "order"
    quick = "import time; time.sleep(0.3)"
    with Supervisor(prefix=[PY]) as sup:
        for name in ("first", "second"):
            sup.start(name, ["-c", "import signal, sys, time; signal.signal(signal.SIGTERM, lambda *_: "
                             f"(open({str(order)!r}, 'a').write('{name} '), sys.exit(0))); print('up', flush=True); "
                             "time.sleep(60)"], log=tmp_path / f"{name}.log")
        assert sup.stop(sup.start("quick", ["-c", quick]), wait_s=10) == 0  # exited by itself within wait_s
        for name in ("first", "second"):
            wait_for(tmp_path / f"{name}.log", "up")  # its SIGTERM handler is installed
        sup.stop_all()
        assert order.read_text().split() == ["second", "first"]
        assert all(p.poll() is not None for p in sup.procs.values())


def test_checkout_env_puts_this_checkout_first_on_the_path():
    env = checkout_env({"PYTHONPATH": "/elsewhere", "A": "1"}, B="2")
    assert env["PYTHONPATH"].split(os.pathsep) == [str(ROOT), "/elsewhere"] and (env["A"], env["B"]) == ("1", "2")
    assert checkout_env({})["PYTHONPATH"] == str(ROOT)
