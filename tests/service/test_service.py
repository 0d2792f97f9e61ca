"""The distributed service end to end: a real learner (router) and real spawned actor workers on loopback.

The learner runs in a thread of the test process (it is the router; nothing forks after it opens), workers are
spawned processes; every process is killed in a finally block.
"""
import multiprocessing as mp
import os
import signal
import threading
import time

import numpy as np
import pytest
from tests.conftest import RATIO_TOL

from nav_actors.worker import WorkerArgs, worker_main
from nav_common.agent.policy import PolicyConfig
from nav_common.agent.rollout import RolloutStorage
from nav_common.sim.env import EnvConfig
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_common.transport import keys
from nav_common.transport.bus import Bus, free_port, zenoh_config
from nav_common.transport.messages import storage_arrays
from nav_common.transport.wire import Expect, decode, encode
from nav_common.agent.checkpoint import checkpoint_path, list_checkpoints, load_checkpoint
from nav_learner.bc import BCConfig
from nav_learner.learner import Learner, ServiceConfig
from nav_learner.local_trainer import sample_episodes
from nav_learner.ppo import PPOConfig
from nav_learner.train_config import TrainConfig

ROOM = "proc://room/0?w=4&d=4"
HW, T, B = 40, 16, 2
CTX = mp.get_context("spawn")


def newest(run_dir):
    return load_checkpoint(list_checkpoints(run_dir / "checkpoints")[-1][1])


def train_cfg(**kw) -> TrainConfig:
    base = dict(num_envs=B, num_updates=3, scenes=[ROOM], progress=False, log_every=100,
                env=EnvConfig(camera=CameraSpec(HW, HW), max_steps=30), policy=PolicyConfig(depth=(HW, HW), hidden=32),
                ppo=PPOConfig(rollout_steps=T, epochs=1), bc=BCConfig(epochs=2, batch_size=2))
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def episodes():
    return sample_episodes(SceneLibrary(), [ROOM], 6, seed=0)


class Cluster:
    """A learner thread + spawned workers; stop() kills whatever is left."""

    def __init__(self, tmp_path, cfg: TrainConfig, episodes, **svc):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.run_id = f"t{os.getpid()}x{free_port()}"
        self.svc = ServiceConfig(run=self.run_id, endpoint=self.endpoint, out=str(tmp_path / "run"), **svc)
        self.learner = Learner(cfg, self.svc, episodes)
        self.procs: dict[str, mp.Process] = {}
        self.thread = threading.Thread(target=self.learner.run, daemon=True)

    def start_worker(self, ident: str, index: int, **kw) -> None:
        args = WorkerArgs(self.run_id, ident, index, self.endpoint, connect_timeout=60, **kw)
        p = CTX.Process(target=worker_main, args=(args,), daemon=True)
        p.start()
        self.procs[ident] = p

    def wait(self, pred, timeout=120.0, what="condition"):
        deadline = time.monotonic() + timeout
        while not pred():
            assert time.monotonic() < deadline, (f"timed out waiting for {what}: update {self.learner.update}, live "
                                                 f"{sorted(self.learner.live.members)}, dropped "
                                                 f"{dict(self.learner.dropped)}, ahead {sorted(self.learner.ahead)}")
            assert self.thread.is_alive() or pred(), "learner thread died"
            time.sleep(0.05)

    def stop(self) -> None:
        self.learner.stopping = True
        if self.thread.ident is not None:
            self.thread.join(30)
        else:  # built, never run: close its session (run() would have)
            self.learner.bus.close()
        for p in self.procs.values():
            if p.is_alive():
                p.kill()
            p.join(10)


@pytest.fixture
def cluster_factory(tmp_path, episodes):
    made = []

    def make(cfg, **svc):
        c = Cluster(tmp_path, cfg, episodes, **svc)
        made.append(c)
        return c
    yield make
    for c in made:
        c.stop()


def zero_chunk(version: int, run: str, reward: float = 0.0) -> bytes:
    spec = {"depth": ((HW, HW, 1), np.dtype(np.float32)), "pointgoal_with_gps_compass": ((2,), np.dtype(np.float32))}
    st = RolloutStorage(T, B, spec, (1, 32))
    st.step = T
    st.rewards[:] = reward
    return encode("chunk", run, "evil", version, 0, storage_arrays(st, np.zeros(B, np.float32)))


def test_ppo_end_to_end_ratio_one_stale_and_malformed_counted(cluster_factory):
    c = cluster_factory(train_cfg(num_updates=3), checkpoint_every=1, min_workers=2, policy_lag=0)
    run = c.run_id
    good = zero_chunk(0, run)
    bad = [b"garbage bytes", good[:100], zero_chunk(0, "otherrun"), zero_chunk(0, run, float("nan")),
           zero_chunk(99, run)]
    with Bus.open(zenoh_config("client", c.endpoint)) as evil:
        pub = evil.publisher(keys.chunk(run, "evil"))
        for payload in bad:
            pub.put(payload)
        time.sleep(0.3)
    watcher = Bus.open(zenoh_config("client", c.endpoint))  # a dashboard elsewhere: nav/<run>/metrics/*
    try:
        metrics = watcher.fifo(keys.all_metrics(run), capacity=256)
        c.thread.start()
        for i in range(2):
            c.start_worker(f"w{i}", i)
        c.wait(lambda: not c.thread.is_alive(), what="3 updates")
        time.sleep(0.3)
        seen = []
        while (s := metrics.try_recv()) is not None:
            seen.append((str(s.key_expr).rsplit("/", 1)[1], decode(s.payload.to_bytes(), Expect(run, {"metrics": None}))))
    finally:
        watcher.close()
    train_rows = [m.meta for src, m in seen if src == "learner" and m.meta["row"] == "train"]
    assert [r["update"] for r in train_rows] == [1, 2, 3] and all("policy_loss" in r for r in train_rows)
    actor_rows = [m.meta for src, m in seen if m.meta["row"] == "actor"]
    assert {r["worker"] for r in actor_rows} == {"w0", "w1"} and all(r["steps"] == T * B for r in actor_rows)
    h = c.learner.history
    assert [r["update"] for r in h] == [1, 2, 3]
    assert all(r["workers"] == 2 and r["num_valid"] == 2 * T * B for r in h), [(r["workers"], r["num_valid"], r.get("worker_ids"), r.get("preempted"), r.get("timed_out")) for r in h]
    assert h[0]["first_ratio_max_abs_dev"] <= RATIO_TOL  # actors and learner agree through the wire
    last = h[-1]
    assert last["rejected_garbage"] == 1 and last["rejected_truncated"] == 1 and last["rejected_run"] == 1
    assert last["rejected_nonfinite"] == 1
    assert last["dropped_stale"] == 1  # version 99 was dropped, and counted
    assert last["env_steps"] == 3 * 2 * T * B
    st = newest(c.learner.out)
    assert st.update == 3 and st.env_steps == last["env_steps"] and st.algo == "ppo"
    assert set(st.extra) >= {"optimizer", "rng", "config"}
    for p in c.procs.values():  # the learner said stop at the end
        p.join(30)
        assert p.exitcode == 0


def test_preemption_partial_chunks_worker_killed_and_joiner(cluster_factory):
    c = cluster_factory(train_cfg(num_updates=200), checkpoint_every=0, min_workers=2, preempt_frac=0.5,
                        min_steps_frac=0.25, policy_lag=0)
    c.thread.start()
    c.start_worker("w0", 0)
    c.start_worker("w1", 1, step_delay_s=0.05)  # a straggler: 16 steps take >= 0.8 s
    h = c.learner.history
    c.wait(lambda: len(h) >= 2, what="2 updates")
    pre = h[:2]
    assert all(r["preempted"] == 1 and r["partial_chunks"] == 1 and r["workers"] == 2 for r in pre), \
        [(r["preempted"], r["partial_chunks"], r["worker_ids"], r["collect_s"]) for r in pre]
    # The straggler stopped after >= 25 % of T: between ceil(0.25 T) and T - 1 of its steps are valid.
    assert all(T * B + 4 * B <= r["num_valid"] < 2 * T * B for r in pre)
    assert all(r["first_ratio_max_abs_dev"] <= RATIO_TOL for r in pre)  # padding does not touch valid steps
    os.kill(c.procs["w1"].pid, signal.SIGKILL)  # dies mid-rollout (it is always mid-rollout)
    n_before = len(h)
    c.start_worker("w2", 2)
    c.wait(lambda: any(r["worker_ids"] == "w0,w2" for r in h[n_before:]), what="the joiner's chunk")
    after = h[n_before:]
    solo = [r for r in after if r["worker_ids"] == "w0"]
    assert solo, "the learner kept updating with the survivor while the joiner started"
    assert all("w1" not in r["worker_ids"] for r in after[1:])


def test_policy_lag_1_trains_on_the_previous_version_and_drops_nothing(cluster_factory):
    """Lag 1: update 1 trains on version 0 (ratio exactly 1), update 2 on version 0 again (collected while
    update 1 ran), every later update k on version k - 2 = its weights' version - 1; nothing is stale."""
    c = cluster_factory(train_cfg(num_updates=5), checkpoint_every=0, min_workers=2, policy_lag=1)
    c.thread.start()
    for i in range(2):
        c.start_worker(f"w{i}", i)
    c.wait(lambda: not c.thread.is_alive(), what="5 updates")
    h = c.learner.history
    assert [r["update"] for r in h] == [1, 2, 3, 4, 5] and all(r["workers"] == 2 for r in h)
    assert [(r["policy_lag"], r["policy_lag_max"]) for r in h] == [(0, 0)] + [(1, 1)] * 4
    assert h[0]["first_ratio_max_abs_dev"] <= RATIO_TOL and h[1]["first_ratio_max_abs_dev"] > 0.0  # behaviour = k - 1
    assert h[-1]["dropped"] == 0 and h[-1]["rejected"] == 0
    assert all(np.isfinite(r["policy_loss"]) for r in h)


def test_too_few_live_workers_is_said_in_one_line_on_log_and_metrics(cluster_factory, capfd):
    """--service.min_workers above the live count: after --service.worker_wait_s the learner says what is
    missing and what to change (stderr, and a note row on the metrics key the dashboard reads), once."""
    c = cluster_factory(train_cfg(num_updates=3), checkpoint_every=0, min_workers=2, worker_wait_s=0.5)
    watcher = Bus.open(zenoh_config("client", c.endpoint))
    try:
        notes = watcher.fifo(keys.all_metrics(c.run_id), capacity=64)
        time.sleep(0.3)
        c.thread.start()  # no worker at all: 0 of 2 live
        seen = []
        deadline = time.monotonic() + 30
        while not seen and time.monotonic() < deadline:
            if (smp := notes.try_recv()) is not None:
                m = decode(smp.payload.to_bytes(), Expect(c.run_id, {"metrics": None})).meta
                seen += [m] if m.get("row") == "note" else []
            time.sleep(0.02)
        time.sleep(1.0)  # long past worker_wait_s: still one warning, not one per poll
    finally:
        watcher.close()
    assert len(seen) == 1 and "0 of 2 actor workers live" in seen[0]["text"], seen
    assert "--service.min_workers" in seen[0]["text"] and "nav-actor" in seen[0]["text"]
    err = [x for x in capfd.readouterr().err.splitlines() if "warning" in x]
    assert len(err) == 1 and err[0].startswith("nav-learner: warning: 0 of 2 actor workers live"), err
    assert c.learner.update == 0 and c.thread.is_alive()  # still waiting: a worker may join


def test_bc_end_to_end(cluster_factory, episodes):
    c = cluster_factory(train_cfg(algo="bc"), checkpoint_every=0, min_workers=2)
    c.thread.start()
    for i in range(2):
        c.start_worker(f"w{i}", i)
    c.wait(lambda: not c.thread.is_alive(), what="BC epochs")
    assert c.learner.bc_demos == len(episodes)
    h = c.learner.history
    assert [r["epoch"] for r in h] == [1, 2] and all(np.isfinite(r["loss"]) for r in h)
    st = newest(c.learner.out)
    assert st.update == 2 and st.algo == "bc" and not any(k.startswith("critic") for k in st.policy_state)
    # The learner holds poses and actions (~40 bytes a step) and renders minibatches exactly as the
    # single-process trainer does for the same episodes (as the spec carries them: json rounds to 1e-6 m).
    from nav_learner.bc_service import bc_source
    from nav_learner.local_trainer import collect_demos

    tr = c.learner.bc_trajectories
    assert [e.episode_id for e in tr.episodes] == [e.episode_id for e in episodes]
    assert tr.nbytes() <= 48 * int(tr.lengths().sum()) + 64 * len(tr)
    assert all(np.allclose(a.start_position, b.start_position, atol=1e-6) for a, b in zip(tr.episodes, episodes))
    local, mine = collect_demos(tr.episodes, SceneLibrary(), c.learner.cfg.env), bc_source(c.learner, tr)
    idx = np.array([3, 0, 5, 1])
    (lo, la, ll), (mo, ma, ml) = local.padded(idx), mine.padded(idx)
    assert np.array_equal(la, ma) and np.array_equal(ll, ml) and set(lo) == set(mo)
    assert all(np.array_equal(lo[k], mo[k]) for k in lo)


def learner_cmd(endpoint: str, run: str, out, updates: int, *extra) -> list[str]:
    import sys
    return [sys.executable, "-m", "nav_learner.learner_cli", "--num_envs", str(B), "--num_updates", str(updates),
            "--scenes", ROOM, "--episodes_per_scene", "6", "--env.camera.height", str(HW), "--env.camera.width",
            str(HW), "--env.max_steps", "30", "--policy.depth", f"{HW},{HW}", "--policy.hidden", "32",
            "--ppo.rollout_steps", str(T), "--ppo.epochs", "1", "--no-progress", "--log_every", "100",
            "--service.run", run, "--service.endpoint", endpoint, "--service.out", str(out),
            "--service.checkpoint_every", "1", *extra]


def test_learner_kill9_then_resume_continues_counters(tmp_path):
    import json
    import subprocess

    endpoint, run, out = f"tcp/127.0.0.1:{free_port()}", f"resume{os.getpid()}", tmp_path / "run"
    log = out / "log.jsonl"

    def rows():
        return [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []

    procs = []
    try:
        procs.append(subprocess.Popen(learner_cmd(endpoint, run, out, 1000), stdout=subprocess.DEVNULL))
        w = CTX.Process(target=worker_main, args=(WorkerArgs(run, "w0", 0, endpoint, connect_timeout=60),),
                        daemon=True)
        w.start()
        deadline = time.monotonic() + 120
        while len(rows()) < 3:
            assert time.monotonic() < deadline and procs[0].poll() is None
            time.sleep(0.05)
        procs[0].kill()  # kill -9 at an arbitrary point, maybe mid-checkpoint
        procs[0].wait(10)
        ckpt = newest(out)  # intact (checksum): written atomically
        k, steps = ckpt.update, ckpt.env_steps
        assert k >= 2 and steps == k * T * B  # the checkpoint follows its log row: at least rows - 1
        n_rows = len(rows())
        # resumed with 3 envs per worker: the worker must re-read the run spec (old: it kept its 2 envs)
        procs.append(subprocess.Popen(learner_cmd(endpoint, run, out, k + 2, "--service.resume", "--num_envs", "3"),
                                      stdout=subprocess.DEVNULL))
        assert procs[1].wait(120) == 0  # the surviving worker reconnected and fed the resumed learner
        resumed = rows()[n_rows:]
        assert [r["update"] for r in resumed] == [k + 1, k + 2]
        assert [r["env_steps"] for r in resumed] == [steps + T * 3, steps + 2 * T * 3]
        w.join(30)
        assert w.exitcode == 0  # told to stop by the resumed learner
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        if w.is_alive():
            w.kill()
            w.join(10)


def test_resume_skips_a_torn_newest_checkpoint(tmp_path, episodes, capfd):
    """The newest file cut off (a crash of the disk, a copy interrupted): --resume warns in one line and
    continues from the previous checkpoint's counters, optimizer and RNG states."""
    import torch

    cfg = train_cfg()
    svc = dict(run=f"r{os.getpid()}", out=str(tmp_path / "run"))
    first = Learner(cfg, ServiceConfig(endpoint=f"tcp/127.0.0.1:{free_port()}", **svc), episodes)
    try:
        first.update, first.env_steps = 1, 64
        first.save()
        rng1 = torch.get_rng_state().clone()
        torch.rand(3)  # the RNG moves on before the next checkpoint
        first.update, first.env_steps = 2, 128
        newest_path = first.save()
    finally:
        first.bus.close()
    newest_path.write_bytes(newest_path.read_bytes()[: newest_path.stat().st_size // 2])
    capfd.readouterr()
    again = Learner(cfg, ServiceConfig(endpoint=f"tcp/127.0.0.1:{free_port()}", resume=True, **svc), episodes)
    again.bus.close()
    err = [x for x in capfd.readouterr().err.splitlines() if "warning" in x]
    assert (again.update, again.env_steps) == (1, 64)
    assert torch.equal(torch.get_rng_state(), rng1)
    assert len(err) == 1 and "ckpt-000002.pt" in err[0] and "truncated" in err[0], err
    assert checkpoint_path(svc["out"], 1).exists()


def test_policy_lag_1_joiners_with_newer_weights_do_not_stall_the_barrier(cluster_factory):
    """Lag 1: a worker that joins mid-run takes the newest weights (k) while the gather in progress wants k - 1
    and may already count it as expected (it was live when the gather started). Its version-k chunk must end
    its part in that gather (held over for the next one), or the barrier waits for it and it for weights.
    Joiners are started one after another at different phases of the update cycle."""
    c = cluster_factory(train_cfg(num_updates=400), checkpoint_every=0, min_workers=1, policy_lag=1)
    c.thread.start()
    c.start_worker("w0", 0)
    h = c.learner.history
    c.wait(lambda: len(h) >= 3, what="3 updates")
    for i in (1, 2, 3):
        c.start_worker(f"w{i}", i)
        c.wait(lambda i=i: any(f"w{i}" in r["worker_ids"] for r in h), what=f"joiner w{i}'s first chunk")
        n = len(h)
        c.wait(lambda n=n: len(h) >= n + 3, what=f"3 updates after w{i} joined")
    both = [r for r in h if r["worker_ids"] == "w0,w1,w2,w3"]
    assert both and all(r["policy_lag_max"] <= 1 for r in h[1:])


@pytest.mark.parametrize("lag", [0, 1])
def test_a_lost_chunk_is_collected_again_when_nothing_else_came(cluster_factory, lag):
    """Fault injected: the only worker's rollout 3 is collected but never sent (lag 0: version 3, lag 1:
    version 2). The barrier has nothing to train on and the worker waits for newer weights: past the deadline
    the learner asks for that version again, the worker collects it, and training goes on."""
    c = cluster_factory(train_cfg(num_updates=6), checkpoint_every=0, min_workers=1, policy_lag=lag,
                        barrier_timeout_s=1.0)
    c.thread.start()
    c.start_worker("w0", 0, lose_chunks=(3,))
    c.wait(lambda: not c.thread.is_alive(), what="6 updates past a lost chunk")
    h = c.learner.history
    assert [r["update"] for r in h] == [1, 2, 3, 4, 5, 6]
    # (>= 1: a first rollout slower than the 1 s deadline, numba's compile under load, is also asked again)
    assert h[-1]["recollects"] >= 1 and all(r["timed_out"] == 0 for r in h)


def test_a_live_worker_that_never_sends_is_waited_for_once(cluster_factory):
    """A liveliness token with no worker behind it (a hung process whose session lives on, or a token-only
    intruder): preemption cannot end the barrier (1 of 2 < 60 %), the lease never ends it; the deadline does,
    once: the silent one is not waited for again until it sends something."""
    c = cluster_factory(train_cfg(num_updates=6), checkpoint_every=0, min_workers=2, policy_lag=0,
                        barrier_timeout_s=1.0)
    ghost = Bus.open(zenoh_config("client", c.endpoint))
    try:
        ghost.token(keys.alive(c.run_id, "actor", "ghost"))
        c.thread.start()
        c.start_worker("w0", 0)
        c.wait(lambda: not c.thread.is_alive(), what="6 updates beside a silent token")
    finally:
        ghost.close()
    h = c.learner.history
    assert [r["worker_ids"] for r in h] == ["w0"] * 6 and all(r["live_workers"] == 2 for r in h)
    assert [r["timed_out"] for r in h] == [1, 0, 0, 0, 0, 0]  # (a slow first rollout may also be asked again)
