"""Injected faults, short (bench/faults.py runs them longer): real processes, real signals, a real tmpfs."""
import pytest

from bench import faults  # the installed harness package (pyproject: bench)


def test_worker_kill9_repeated_and_sigstop_hang_then_rejoin(tmp_path):
    r = faults.workers(tmp_path, kills=2, lease_ms=1500)
    k, h = r["kill9"], r["sigstop"]
    # The lease + 2 s bound is wall-clock: bench/faults.py reports it ("ok"); a test on a noisy machine only
    # asserts what load cannot break: training went on after each kill and while the worker hung.
    assert len(k["next_update_after_kill_s"]) == 2, k
    assert h["updates_while_hung"] >= 5 and h["rejoined"] and h["hung_alive"], h
    assert h["stale_dropped"] >= 1  # the chunk it finished after SIGCONT was of an old version: counted, unused


def test_kill9_mid_checkpoint_write_never_leaves_a_torn_newest(tmp_path):
    r = faults.ckpt_kill9(tmp_path, kills=3, floats=2_000_000)
    assert len(r["newest_after_each_kill"]) == 3  # load_checkpoint (checksum) passed on the newest every time
    assert r["newest_after_each_kill"] == sorted(set(r["newest_after_each_kill"]))
    assert r["torn_temp_files_left"] <= 1  # the next writer removes a dead writer's temp file; the last kill's stays


def test_evaluator_killed_and_restarted_evaluates_every_checkpoint_once(tmp_path):
    r = faults.eval_restart(tmp_path, checkpoints=5, kill_after=2)
    assert r["exactly_once_in_order"], r


def test_evaluator_reconnects_after_learner_kill9_and_resume(tmp_path):
    r = faults.eval_reconnect(tmp_path, after=2, evaluated_before=1)
    assert r["learner_exit"] == 0 and r["eval_alive"] and r["eval_reconnected"], r  # nav-eval rode it out
    assert r["new_checkpoints"] and r["new_evaluated_once"], r  # each new incarnation's checkpoint, once
    assert r["none_twice"] and r["in_order"], r


def test_disk_full_one_line_error_previous_checkpoint_intact(tmp_path):
    r = faults.disk_full(tmp_path)
    if "skipped" in r:
        pytest.skip(r["skipped"])
    assert r["exit_code"] == 2 and not r["traceback"], r
    assert "No space left on device" in r["last_line"] and "previous checkpoint is intact" in r["last_line"]
    assert r["newest_intact"] and r["newest_checkpoint"] >= 2 and r["temp_files_left"] == 0
    assert r["actor_exit_code"] == 0  # told to stop although the last checkpoint failed
