"""The service learner's rules around an update and its inbox: the annealed lr counts every worker's env steps, a
non-finite update is undone (and k in a row stop the run in one line), another incarnation's chunks are dropped,
and zenoh's receiving never waits for a stalled update. Real router, real spawned workers on loopback."""
import json
import math
import threading
import time

import pytest
import torch
from tests.service.test_service import B, T, cluster_factory, episodes, train_cfg, zero_chunk  # noqa: F401 (fixtures)

from nav_common.transport import keys
from nav_common.transport.bus import Bus, zenoh_config
from nav_common.transport.wire import decode, encode
from nav_learner.gather import assemble
from nav_learner.ppo import PPOConfig, ppo_update
from nav_learner.update_rules import NanGuard, annealed_lr


def test_anneal_lr_over_all_workers_env_steps(cluster_factory):
    """2 workers, --total_env_steps = 4 updates' worth of BOTH workers' steps. Old rule (update / updates(),
    updates() counting one worker's envs): the last update ran at 5/8 lr0 and the run ended near 1/2 lr0."""
    total = 4 * 2 * T * B
    c = cluster_factory(train_cfg(total_env_steps=total, anneal_lr=True), checkpoint_every=0, min_workers=2,
                        start_workers=2, policy_lag=0)
    c.thread.start()
    c.start_worker("w0", 0)
    c.start_worker("w1", 1)
    c.wait(lambda: not c.thread.is_alive(), what="the env-step budget")
    h = c.learner.history
    assert [r["workers"] for r in h] == [2, 2, 2, 2] and h[-1]["env_steps"] == total
    lr0 = c.learner.cfg.ppo.lr
    assert math.isclose(c.learner.optimizer.param_groups[0]["lr"], lr0 * 0.25, rel_tol=1e-9)  # the 4th of 4
    assert annealed_lr(lr0, 4, total, 0, total) == 0.0  # and it reaches 0 at the budget


def test_a_non_finite_update_is_undone_and_k_in_a_row_stop_the_run(cluster_factory, capfd):
    """Weights that have diverged to 1e30 (finite): the forward overflows, ppo_update gives a non-finite loss;
    the guard restores weights and Adam state exactly; the third in a row stops the learner with one line."""
    c = cluster_factory(train_cfg(), checkpoint_every=0)
    learner = c.learner
    batch = assemble([decode(zero_chunk(0, c.run_id), learner.expect)], T)
    with torch.no_grad():
        for p in learner.policy.parameters():
            p.fill_(1e30)
    before = {k: v.clone() for k, v in learner.policy.state_dict().items()}
    for i in range(3):
        saved = learner.nan_guard.snapshot(learner.policy, learner.optimizer)
        metrics = ppo_update(learner.policy, learner.optimizer, batch, PPOConfig(rollout_steps=T, epochs=1),
                             learner.mb_gen)
        assert not all(math.isfinite(metrics[k]) for k in ("policy_loss", "value_loss"))
        learner.guard(metrics, saved)
        assert metrics["nan_skipped"] == 1 and learner.stopping == (i == 2)
    assert all(torch.equal(before[k], v) for k, v in learner.policy.state_dict().items())
    assert not learner.optimizer.state  # Adam's moments as before the first (none yet)
    err = [x for x in capfd.readouterr().err.splitlines() if "nav-learner: error" in x]
    assert len(err) == 1 and "diverged" in err[0] and learner.failed
    ok = NanGuard(3)
    assert ok.check({"policy_loss": 0.1}, learner.policy, learner.optimizer, saved) and ok.in_a_row == 0


def test_a_chunk_of_another_incarnation_is_dropped_and_counted(cluster_factory):
    """A live worker's chunk of the right version collected for a learner before its restart (another
    incarnation): not trained on. Old: used (chunks had no incarnation)."""
    c = cluster_factory(train_cfg(num_updates=2), checkpoint_every=0, min_workers=1, policy_lag=0,
                        barrier_timeout_s=1.0)
    old = decode(zero_chunk(0, c.run_id), c.learner.expect)
    ghost = Bus.open(zenoh_config("client", c.endpoint))
    try:
        ghost.token(keys.alive(c.run_id, "actor", "evil"))
        c.thread.start()
        c.wait(lambda: "evil" in c.learner.live.members, what="the ghost live")
        ghost.put(keys.chunk(c.run_id, "evil"),
                  encode("chunk", c.run_id, "evil", 0, 0, old.arrays, {"incarnation": "before-restart"}))
        c.start_worker("w0", 0)
        c.wait(lambda: not c.thread.is_alive(), what="2 updates")
    finally:
        ghost.close()
    h = c.learner.history
    assert all("evil" not in r["worker_ids"] for r in h) and h[-1]["dropped_incarnation"] == 1


@pytest.mark.slow  # 16 spawned workers starting on a loaded box
def test_weights_and_liveliness_flow_while_the_learner_is_stalled_past_the_lease(cluster_factory, tmp_path,
                                                                               monkeypatch):
    """16 workers (1 env, T 8), a 2 s zenoh lease, one update stalled 6 s, and 32 stray messages on the chunk
    key during it. Old: a 16-deep FifoChannel filled and blocked zenoh's receive thread: keep-alives starved
    (workers dropped by the lease), queries unanswered. Now the inbox takes everything at once."""
    import nav_learner.learner as learner_mod

    zcfg = tmp_path / "lease.json5"
    zcfg.write_text(json.dumps({"transport": {"link": {"tx": {"lease": 2000, "keep_alive": 4}}}}))
    stalled = threading.Event()
    real = learner_mod.ppo_update

    def stalling(*a, **kw):
        if n_calls.append(1) or len(n_calls) == 3:
            stalled.set()
            time.sleep(6.0)  # the stall: the learner's thread busy, as in a long update
            stalled.clear()
        return real(*a, **kw)

    n_calls: list = []
    monkeypatch.setattr(learner_mod, "ppo_update", stalling)
    cfg = train_cfg(num_envs=1, num_updates=8, ppo=PPOConfig(rollout_steps=8, epochs=1))
    c = cluster_factory(cfg, checkpoint_every=0, min_workers=16, start_workers=16, policy_lag=1,
                        zenoh_config=str(zcfg))
    tap = Bus.open(zenoh_config("client", c.endpoint, str(zcfg)))
    try:
        c.thread.start()
        for i in range(16):
            c.start_worker(f"w{i:02d}", i, zenoh_config=str(zcfg))
        c.wait(stalled.is_set, timeout=300, what="the stalled update")
        pub = tap.publisher(keys.chunk(c.run_id, "stray"), drop=True)
        for _ in range(32):
            pub.put(b"stray bytes")
        answers = [tap.query(keys.weights(c.run_id), timeout=1.0) for _ in range(3)]  # during the stall
        c.wait(lambda: not c.thread.is_alive(), timeout=300, what="8 updates")
    finally:
        tap.close()
    h = c.learner.history
    assert all(a is not None for a in answers)  # queries answered while the update was stalled
    assert [r["update"] for r in h] == list(range(1, 9))
    assert all(r["live_workers"] == 16 for r in h), [r["live_workers"] for r in h]  # no lease ran out
    assert all(r["workers"] == 16 for r in h[3:]), [r["workers"] for r in h]
    assert h[-1]["rejected_garbage"] == 32 and h[-1]["inbox_overflow"] == 0


def test_lag_1_chunks_carry_the_behaviour_versions_log_probs(cluster_factory):
    """Lag 1: update v + 2 trains version v's chunks while the learner holds weights v + 1. Re-evaluating a
    chunk's actions under checkpoint v gives its stored log-probs (to float32 rounding across batch shapes) and
    under checkpoint v + 1 does not: the label the barrier keys on is the policy that acted."""
    from tests.conftest import RATIO_TOL

    from nav_common.agent.checkpoint import checkpoint_path, load_checkpoint
    from nav_common.agent.policy import Policy

    c = cluster_factory(train_cfg(num_updates=5), checkpoint_every=1, min_workers=1, policy_lag=1)
    tap = Bus.open(zenoh_config("client", c.endpoint))
    chunks = {}
    try:
        sub = tap.fifo(keys.chunks(c.run_id), capacity=64)
        c.thread.start()
        c.start_worker("w0", 0)
        c.wait(lambda: not c.thread.is_alive(), what="5 updates")
        while (s := sub.try_recv()) is not None:
            m = decode(s.payload.to_bytes(), c.learner.expect)
            chunks.setdefault(m.version, m)
    finally:
        tap.close()
    assert {2, 3} <= set(chunks), sorted(chunks)

    def logp(update: int, m) -> torch.Tensor:
        policy = Policy(c.learner.policy.cfg)
        policy.load_state_dict(load_checkpoint(checkpoint_path(c.learner.out, update)).policy_state)
        b = assemble([m], T)
        with torch.no_grad():
            logits, _, _ = policy(b.obs, b.prev_actions, b.masks, b.hidden)
        return torch.log_softmax(logits, -1).gather(-1, b.actions.long().unsqueeze(-1)).squeeze(-1), b

    for v in (2, 3):
        own, b = logp(v, chunks[v])
        newer, _ = logp(v + 1, chunks[v])
        assert float((own - b.old_log_probs).abs().max()) <= RATIO_TOL
        assert float((newer - b.old_log_probs).abs().max()) > 100 * RATIO_TOL  # the weights moved in between


def test_lag_1_preemption_of_the_start_version_spares_the_fast_workers_second_rollout(cluster_factory):
    """Lag 1 trains the start version twice. Update 1's preempt (w0 delivered, w1 a straggler) must cut w1's
    first rollout, not w0's second one, which w0 is collecting when the preempt goes out. Old (one-shot, by
    version only): both of update 2's chunks were partial."""
    c = cluster_factory(train_cfg(num_updates=3), checkpoint_every=0, min_workers=2, start_workers=2,
                        preempt_frac=0.5, min_steps_frac=0.25, policy_lag=1)
    c.thread.start()
    c.start_worker("w0", 0)
    c.start_worker("w1", 1, step_delay_s=0.05)  # 16 steps take >= 0.8 s
    c.wait(lambda: not c.thread.is_alive(), what="3 updates")
    h = c.learner.history
    assert [r["workers"] for r in h] == [2, 2, 2]
    assert h[0]["preempted"] == 1 and h[0]["partial_chunks"] == 1  # the straggler's first rollout cut
    assert h[1]["preempted"] == 1 and h[1]["partial_chunks"] == 1, h[1]  # and only its second: w0's is whole
