"""The checkpoint watcher: exactly once and in step order while a real writer process and an announcement feed
race each other, across restarts and crashes, with corrupt and late files; then nav-eval --watch end to end."""
import json
import multiprocessing as mp
import queue
import threading
import time

import torch

from nav_common.agent.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.config import to_dict
from nav_common.evaluation.output import append_jsonl, read_jsonl
from nav_common.evaluation.watch import WatchState, watch
from nav_common.sim.env import EnvConfig
from nav_common.sim.render import CameraSpec
from tests.eval.test_eval import dataset  # noqa: F401 - the tiny dataset fixture

PCFG = PolicyConfig(depth=(40, 40), hidden=16)


def write(run_dir, update):
    torch.manual_seed(update)
    return save_checkpoint(checkpoint_path(run_dir, update), policy_state=Policy(PCFG).state_dict(),
                           policy_config=to_dict(PCFG), env_config=to_dict(EnvConfig(camera=CameraSpec(40, 40),
                                                                                      max_steps=30)),
                           algo="ppo", update=update, env_steps=update)


def writer_process(run_dir, n, announce):
    """A learner stand-in in its own process: checkpoints at irregular intervals, each announced after its write."""
    torch.set_num_threads(1)
    rng = __import__("random").Random(0)
    for k in range(n):
        path = write(run_dir, k)
        announce.put((k, str(path)))
        time.sleep(rng.choice([0.0, 0.0, 0.01, 0.05]))
    announce.put(None)


def test_exactly_once_in_order_while_a_writer_process_and_announcements_race(tmp_path):
    n = 12
    ctx = mp.get_context("spawn")
    from_writer, announcements = ctx.Queue(), queue.Queue()
    proc = ctx.Process(target=writer_process, args=(str(tmp_path), n, from_writer))
    proc.start()
    stop, seen = threading.Event(), []

    def forward():  # the subscriber stand-in: every announcement arrives, some twice
        while (item := from_writer.get(timeout=60)) is not None:
            announcements.put(item)
            if item[0] % 3 == 0:
                announcements.put(item)
        proc.join()
        stop.wait(3.0)  # let the watcher finish, then end it even if a step was lost (the asserts say so)
        stop.set()

    def process(step, path):
        assert load_checkpoint(path).update == step  # a complete, verified file, never a partial one
        seen.append(step)
        time.sleep(0.02 * (step % 2))  # busy while new checkpoints land
        if len(seen) == n:
            stop.set()

    t = threading.Thread(target=forward)
    t.start()
    handled = watch(tmp_path, process, state_path=tmp_path / "state.json", announcements=announcements, poll_s=0.05,
                    stop=stop, report=lambda m: None)
    t.join()
    assert seen == handled == list(range(n))
    assert WatchState(tmp_path / "state.json").last == n - 1


def test_restart_crash_corrupt_and_late_checkpoints(tmp_path):
    for k in (0, 1, 2, 4, 5):
        write(tmp_path, k)
    state, reports, done = tmp_path / "eval" / "state.json", [], []
    stop = threading.Event()

    def stop_after_1(step, path):
        done.append(step)
        if step == 1:
            stop.set()  # a clean shutdown right after step 1

    assert watch(tmp_path, stop_after_1, state_path=state, stop=stop, poll_s=0.01, report=reports.append) == [0, 1]

    def crash_at_4(step, path):
        if step == 4:
            raise KeyboardInterrupt  # killed in the middle of step 4: it must be redone, once
        done.append(step)

    try:
        watch(tmp_path, crash_at_4, state_path=state, poll_s=0.01, idle_exit_s=0.2, report=reports.append)
    except KeyboardInterrupt:
        pass
    assert done == [0, 1, 2] and WatchState(state).last == 2

    # While it was down: step 6 written whole, step 7 is garbage (a disk error, a bad copy), then step 8.
    write(tmp_path, 6)
    checkpoint_path(tmp_path, 7).write_bytes(b"\x00" * 300)
    write(tmp_path, 8)
    loaded = lambda step, path: (load_checkpoint(path), done.append(step))  # noqa: E731
    assert watch(tmp_path, loaded, state_path=state, poll_s=0.01, idle_exit_s=0.3, report=reports.append) == \
        [4, 5, 6, 8]
    assert done == [0, 1, 2, 4, 5, 6, 8]
    assert any("ckpt-000007.pt" in r and "skipped" in r for r in reports)
    st = WatchState(state)
    assert st.last == 8 and st.done[7].startswith("skipped") and st.done[8] == "ok"

    # A checkpoint older than what was evaluated turns up: reported, not evaluated (results stay in step order).
    write(tmp_path, 3)
    assert watch(tmp_path, loaded, state_path=state, poll_s=0.01, idle_exit_s=0.2, report=reports.append) == []
    assert any("ckpt-000003.pt" in r and "not evaluated" in r for r in reports)


def test_eval_jsonl_appends_are_idempotent_and_survive_a_torn_line(tmp_path):
    log = tmp_path / "eval.jsonl"
    line = {"checkpoint": "/r/ckpt-000001.pt", "split": "seen_pairs", "tag": "t", "step": 1}
    assert append_jsonl(log, line) and not append_jsonl(log, line)
    with open(log, "a") as f:
        f.write('{"checkpoint": "/r/ckpt-0000')  # a crash mid-append
    assert append_jsonl(log, {**line, "split": "unseen_scenes"})
    assert [(d["step"], d["split"]) for d in read_jsonl(log)] == [(1, "seen_pairs"), (1, "unseen_scenes")]


def test_nav_eval_watch_end_to_end(dataset, tmp_path, capsys):
    from nav_common.evaluation.cli import run

    run_dir = tmp_path / "run"
    write(run_dir, 0)
    write(run_dir, 1)
    checkpoint_path(run_dir, 2).write_bytes(write(tmp_path / "x", 2).read_bytes()[:-100])  # truncated
    argv = ["--dataset", str(dataset), "--split", "seen_pairs,unseen_scenes", "--episodes", "3", "--watch",
            str(run_dir), "--poll", "0.05", "--exit-when-idle", "0.3", "--no-progress"]
    assert run(argv) == 0
    assert "ckpt-000002.pt" in capsys.readouterr().err
    steps = lambda: [(d["step"], d["split"]) for d in read_jsonl(run_dir / "eval.jsonl")]  # noqa: E731
    assert steps() == [(0, "seen_pairs"), (0, "unseen_scenes"), (1, "seen_pairs"), (1, "unseen_scenes")]

    # Restart after a crash that came between writing step 1's results and recording it: step 1 is redone but
    # its lines are not repeated; a new step 3 arrives by announcement.
    state = next((run_dir / "eval").glob("state-*.json"))
    body = json.loads(state.read_text())
    body["last"], body["done"] = 0, {"0": "ok"}
    state.write_text(json.dumps(body))
    ann = queue.Queue()
    ann.put((3, str(write(run_dir, 3))))
    assert run(argv, announcements=ann) == 0
    assert steps()[4:] == [(3, "seen_pairs"), (3, "unseen_scenes")] and len(steps()) == 6
    assert json.loads(state.read_text())["done"]["1"] == "ok"
    one = json.loads((run_dir / "eval" / "ckpt-000003-seen_pairs.json").read_text())
    assert one["step"] == 3 and len(one["episodes"]) == 3


def test_the_learners_own_eval_rows_mean_by_step_what_nav_evals_do(tmp_path):
    """Two writers of eval.jsonl (nav-eval and the learner's --service.eval_every): `step` is the update in both,
    `env_steps` the env steps, so the dashboard and the study read either the same way."""
    from nav_common.agent.policy import Policy, PolicyConfig
    from nav_common.files import read_jsonl
    from nav_common.sim.env import EnvConfig
    from nav_common.sim.render import CameraSpec
    from nav_learner.local_trainer import sample_episodes
    from nav_learner.periodic_eval import PeriodicEval
    from nav_common.sim.scenes import SceneLibrary

    eps = sample_episodes(SceneLibrary(), ["proc://train/0?seed=0&size=0.5"], 2, 0)
    env = EnvConfig(camera=CameraSpec(16, 16), max_steps=5)
    rows = PeriodicEval({"unseen_pairs": eps}, env, None, tmp_path, num_envs=2).run(
        Policy(PolicyConfig(depth=(16, 16), hidden=8)), update=3, env_steps=1234)
    assert [(r["step"], r["env_steps"], r["update"], r["episodes"]) for r in rows] == [(3, 1234, 3, 2)]
    assert read_jsonl(tmp_path / "eval.jsonl") == rows
