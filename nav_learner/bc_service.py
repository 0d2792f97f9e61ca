"""nav-learner's BC: the fixed set of expert trajectories gathered from the workers, then epochs over exactly it.

Workers replay the shortest-path expert on the episodes the learner assigns and send each trajectory as what
determines it (actions, and the env's pose before each action and after the last: ~40 bytes per step); the
learner keeps them as nav_common.data.demos.Trajectories and renders each minibatch's observations on demand
(DemoObservations: batched Embree calls, the same bytes the env gave the expert), as the single-process
trainer does. So the learner's memory does not grow with the rendered set (float32 64x64 depth would be
~16 KB per step, ~10 GB at the paper's 8,000 trajectories), at the cost of rendering every epoch.
"""
from __future__ import annotations

import time

import numpy as np

from nav_common.data.dataset import episode_from_json, episode_to_json
from nav_common.data.demos import DemoObservations, Trajectories
from nav_common.sim.scenes import SceneLibrary


def trajectory_part(msg) -> tuple | None:
    """(actions, positions, yaws, metrics) of a trajectory message, None when its poses do not fit its
    actions (P must be L + 1: the wire checks each array, this checks them together)."""
    actions, positions, yaws = (np.array(msg.arrays[k]) for k in ("actions", "positions", "yaws"))
    if len(positions) != len(actions) + 1:
        return None
    metrics = {k: v for k, v in (msg.meta.get("metrics") or {}).items() if isinstance(v, (int, float))}
    return actions, positions, yaws, metrics


def collect_bc(learner) -> Trajectories:
    """Each training episode's expert trajectory, once, from the live workers (re-assigned if one leaves),
    in the order of learner.episodes (the episodes nobody delivered before a stop are left out)."""
    learner.await_workers()
    # The episodes as the workers run them: the run spec carries them as habitat json, whose positions are
    # rounded to 1e-6 m (a no-op for dataset files, which are written that way).
    todo = {e.episode_id: e for e in (episode_from_json(episode_to_json(e), "episode") for e in learner.episodes)}
    got: dict[str, tuple] = {}
    owner: dict[str, list[str]] = {}
    while len(got) < len(todo) and not learner.stopping:
        left = learner.poll_left()
        for w in left:
            owner.pop(w, None)
        pending = [e for e in todo if e not in got and not any(e in v for v in owner.values())]
        workers = sorted(learner.live.members)
        if pending and workers:
            for i, w in enumerate(workers):
                mine = pending[i::len(workers)]
                if mine:
                    owner.setdefault(w, []).extend(mine)
                    learner.control(0, cmd="assign", worker=w, episodes=mine, noise=learner.cfg.bc.demo_noise)
        r = learner._recv()
        if r:
            w, msg = r
            eid = msg.meta.get("episode_id")
            if msg.kind == "trajectory" and eid in todo:
                part = trajectory_part(msg)
                if part is None:
                    learner.rejected["shape"] += 1
                    continue
                got[eid] = part
                if eid in owner.get(w, []):
                    owner[w].remove(eid)
        elif r is None:
            time.sleep(0.001)
    done = [e for e in todo if e in got]
    return Trajectories.from_parts([todo[e] for e in done], [got[e] for e in done])


def bc_source(learner, trajectories: Trajectories) -> DemoObservations:
    """What the epochs iterate over: the trajectories' observations rendered per minibatch with the run's camera
    (nav_learner.local_trainer.collect_demos builds the same from the same episodes)."""
    return DemoObservations(trajectories, SceneLibrary(learner.cfg.scene_dir), learner.cfg.env)


def train_bc(learner, log, t_start: float) -> list[dict]:
    from nav_learner.bc import bc_update, iterate_minibatches

    t0 = time.perf_counter()
    tr = collect_bc(learner)
    learner.bc_demos = len(tr)
    learner.bc_trajectories = tr
    demos = bc_source(learner, tr)
    history, rng = [], np.random.default_rng(learner.cfg.seed)
    log.log(0, {"demos": len(tr), "collect_s": time.perf_counter() - t0, "demo_steps": int(tr.lengths().sum()),
                "demo_bytes": tr.nbytes()}, prefix="bc_data")
    while not learner._out_of_budget(t_start) and len(tr):
        t1, sums, n = time.perf_counter(), {}, 0
        for batch in iterate_minibatches(demos, learner.cfg.bc.batch_size, rng):
            for k, v in bc_update(learner.policy, learner.optimizer, batch, learner.cfg.bc).items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
        learner.update += 1
        row = {"epoch": learner.update, **{k: v / max(n, 1) for k, v in sums.items()},
               "epoch_s": time.perf_counter() - t1}
        history.append(learner._log(log, row))
    return history
