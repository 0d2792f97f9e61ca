"""nav-learner's BC: the fixed set of expert trajectories gathered from the workers, then epochs over exactly it.

Workers replay the shortest-path expert on the episodes the learner assigns and send each trajectory as what
determines it (actions, and the env's pose before each action and after the last: ~40 bytes per step); the
learner keeps them as nav_common.data.demos.Trajectories and renders each minibatch's observations on demand
(DemoObservations: batched Embree calls, the same bytes the env gave the expert), as the single-process
trainer does. So the learner's memory does not grow with the rendered set (float32 64x64 depth would be
~16 KB per step, ~10 GB at the paper's 8,000 trajectories), at the cost of rendering every epoch. With
bc.hindsight the collected set is relabelled once (demos.hindsight_relabel) before the epochs.
"""
from __future__ import annotations

import time

import numpy as np

from nav_common.data.dataset import episode_from_json, episode_to_json
from nav_common.data.field_service import chunk_field_counts
from nav_common.data.demos import DemoObservations, Trajectories, hindsight_relabel, hindsight_stats
from nav_common.sim.scenes import SceneLibrary
from nav_learner.assignments import Assignments


def trajectory_part(msg) -> tuple | None:
    """(actions, positions, yaws, metrics) of a trajectory message, None when its poses do not fit its
    actions (P must be L + 1: the wire checks each array, this checks them together)."""
    actions, positions, yaws = (np.array(msg.arrays[k]) for k in ("actions", "positions", "yaws"))
    if len(positions) != len(actions) + 1:
        return None
    metrics = {k: v for k, v in (msg.meta.get("metrics") or {}).items() if isinstance(v, (int, float))}
    return actions, positions, yaws, metrics


def collect_bc(learner, t_start: float | None = None) -> Trajectories:
    """Each training episode's expert trajectory, once, from the live workers, in the order of learner.episodes
    (the episodes nobody delivered before a stop or the --service.minutes budget are left out). Assignments
    have deadlines (nav_learner.assignments): a worker that leaves, hangs or loses a trajectory has its
    episodes given to the others."""
    t_start = time.monotonic() if t_start is None else t_start
    learner.await_workers()
    # The episodes as the workers run them: the run spec carries them as habitat json, whose positions are
    # rounded to 1e-6 m (a no-op for dataset files, which are written that way).
    todo = {e.episode_id: e for e in (episode_from_json(episode_to_json(e), "episode") for e in learner.episodes)}
    t = learner.svc.barrier_timeout_s
    plan = Assignments(list(todo), timeout_s=None if t == 0 else (t if t > 0 else float("inf")))
    got: dict[str, tuple] = {}
    latest: dict[str, object] = {}  # each worker's last trajectory: its fields counters are running totals
    next_check = 0.0
    while not plan.complete() and not learner.out_of_budget(t_start):
        now = time.monotonic()
        for w in learner.inbox.poll_left():
            plan.release(w)
        if now >= next_check:  # O(workers): twice a second is plenty
            next_check = now + 0.5
            plan.overdue(now)
            for w in sorted(learner.live.members):
                _send(learner, w, plan.top_up(w, now))
        r = learner.inbox.recv({0})  # BC's messages are version 0
        if r:
            w, msg = r
            eid = msg.meta.get("episode_id")
            if msg.kind != "trajectory" or not isinstance(eid, str):
                learner.dropped["kind"] += 1
                continue
            part = trajectory_part(msg)
            if part is None:
                learner.rejected["shape"] += 1  # its episode stays owed: the deadline gives it to someone else
                continue
            latest[w] = msg
            if plan.deliver(w, eid, now):
                got[eid] = part
            else:
                learner.dropped["duplicate" if eid in todo else "unknown_episode"] += 1
            if w in learner.live.members:
                _send(learner, w, plan.top_up(w, now))  # O(window): keep it busy
        elif r is None:
            time.sleep(0.001)
    learner.bc_reassigned = plan.reassigned
    learner.bc_field_counts = chunk_field_counts(list(latest.values()))
    done = [e for e in todo if e in got]
    return Trajectories.from_parts([todo[e] for e in done], [got[e] for e in done])


def _send(learner, worker: str, episodes: list[str]) -> None:
    if episodes:
        learner.control(0, cmd="assign", worker=worker, episodes=episodes, noise=learner.cfg.bc.demo_noise)


def bc_source(learner, trajectories: Trajectories) -> DemoObservations:
    """What the epochs iterate over: the trajectories' observations rendered per minibatch with the run's camera
    (nav_learner.local_trainer.collect_demos builds the same from the same episodes)."""
    return DemoObservations(trajectories, SceneLibrary(learner.cfg.scene_dir), learner.cfg.env)


def train_bc(learner, log, t_start: float) -> list[dict]:
    from nav_learner.bc import bc_update, iterate_minibatches

    t0 = time.perf_counter()
    tr = collect_bc(learner, t_start)
    relabel = {}
    if learner.cfg.bc.hindsight:  # once, after collecting: the epochs see the same relabelled set every time
        relabelled = hindsight_relabel(tr, learner.cfg.seed)
        relabel, tr = hindsight_stats(tr, relabelled), relabelled
    learner.bc_demos = len(tr)
    learner.bc_trajectories = tr  # what the epochs train on (relabelled when bc.hindsight)
    demos = bc_source(learner, tr)
    history, rng = [], np.random.default_rng(learner.cfg.seed)
    log.log(0, {"demos": len(tr), "collect_s": time.perf_counter() - t0, "demo_steps": int(tr.lengths().sum()),
                "reassigned": learner.bc_reassigned, **learner.bc_field_counts,
                "demo_bytes": tr.nbytes(), **relabel}, prefix="bc_data")
    while not learner.out_of_budget(t_start) and len(tr):
        t1, sums, n = time.perf_counter(), {}, 0
        for batch in iterate_minibatches(demos, learner.cfg.bc.batch_size, rng):
            for k, v in bc_update(learner.policy, learner.optimizer, batch, learner.cfg.bc).items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
        learner.update += 1
        row = {"epoch": learner.update, **{k: v / max(n, 1) for k, v in sums.items()},
               "epoch_s": time.perf_counter() - t1}
        history.append(learner.log_row(log, row))
    return history
