"""Data-parallel learners (nav_learner.ranks): 2 gloo ranks on loopback end with the weights of one learner on
the union of their batches, and `nav-learner --ranks 2` trains end to end with real actors."""
import json
import multiprocessing as mp
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from tests.conftest import RATIO_TOL

from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.agent.rollout import RolloutBatch
from nav_learner.ppo import PPOConfig, make_optimizer, ppo_update

ROOT = Path(__file__).resolve().parents[2]
T, N, HW, SPLIT = 8, 5, 16, 3  # rank 0 holds columns 0..2, rank 1 columns 3..4 (uneven on purpose)


def make_batch(seed: int = 0) -> RolloutBatch:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g)  # noqa: E731
    valid = torch.ones(T, N, dtype=torch.bool)
    valid[5:, 4] = False  # a preempted column: padding after its valid prefix
    valid[3:, 1] = False
    return RolloutBatch(
        obs={"depth": r(T, N, HW, HW, 1), "pointgoal_with_gps_compass": r(T, N, 2) * 5},
        prev_actions=torch.randint(0, 4, (T, N), generator=g), masks=(r(T, N) > 0.2).float(),
        actions=torch.randint(0, 4, (T, N), generator=g), old_log_probs=-r(T, N) * 2, old_values=r(T, N),
        rewards=r(T, N) - 0.5, dones=r(T, N) > 0.8, truncated=r(T, N) > 0.95, bootstrap_value=r(N),
        hidden=r(1, N, 16), valid=valid, truncation_values=r(T, N))


def single(cfg: PPOConfig) -> np.ndarray:
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(HW, HW), hidden=16, critic=True))
    opt = make_optimizer(policy, cfg.lr, cfg.adam_eps)
    ppo_update(policy, opt, make_batch(), cfg, torch.Generator().manual_seed(1))
    return torch.cat([p.detach().reshape(-1) for p in policy.parameters()]).numpy()


CFGS = {"plain": PPOConfig(rollout_steps=T, epochs=2, num_minibatches=2, lr=1e-3),
        "normalized": PPOConfig(rollout_steps=T, epochs=2, num_minibatches=3, lr=1e-3, normalize_advantages=True),
        # rank 1's shard sent nothing (batch None): it still takes part, rank 0 holds every column
        "empty_shard": PPOConfig(rollout_steps=T, epochs=2, num_minibatches=3, lr=1e-3, normalize_advantages=True)}


def _rank(rank: int, init: str, out: str) -> None:
    import torch.distributed as dist

    from nav_learner.ranks import dp_ppo_update
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    try:
        cols = torch.arange(SPLIT) if rank == 0 else torch.arange(SPLIT, N)
        for name, cfg in CFGS.items():
            torch.manual_seed(0)
            policy = Policy(PolicyConfig(depth=(HW, HW), hidden=16, critic=True))
            opt = make_optimizer(policy, cfg.lr, cfg.adam_eps)
            shard = make_batch().select_envs(cols) if name != "empty_shard" else make_batch() if rank == 0 else None
            m = dp_ppo_update(policy, opt, shard, cfg, torch.Generator().manual_seed(1))
            flat = torch.cat([p.detach().reshape(-1) for p in policy.parameters()]).numpy()
            np.save(Path(out) / f"{name}-{rank}.npy", flat, allow_pickle=False)
            (Path(out) / f"{name}-{rank}.json").write_text(json.dumps(m))
    finally:
        dist.destroy_process_group()


def test_two_ranks_equal_one_learner_on_the_union(tmp_path):
    from nav_common.transport.bus import free_port
    init = f"tcp://127.0.0.1:{free_port()}"
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_rank, args=(r, init, str(tmp_path))) for r in range(2)]
    for p in procs:
        p.start()
    try:
        for p in procs:
            p.join(120)
            assert p.exitcode == 0
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
    torch.set_num_threads(1)
    for name, cfg in CFGS.items():
        ref = single(cfg)
        torch.manual_seed(0)
        init_w = torch.cat([p.detach().reshape(-1) for p in Policy(PolicyConfig(depth=(HW, HW), hidden=16,
                                                                                critic=True)).parameters()]).numpy()
        r0, r1 = (np.load(tmp_path / f"{name}-{r}.npy", allow_pickle=False) for r in range(2))
        assert np.array_equal(r0, r1), name  # the ranks hold identical weights (same all-reduced gradient)
        assert np.abs(ref - init_w).max() > 1e-4  # the update moved the weights ...
        np.testing.assert_allclose(r0, ref, rtol=0, atol=2e-6, err_msg=name)  # ... exactly as one learner
        m = json.loads((tmp_path / f"{name}-0.json").read_text())
        assert m["num_valid"] == float(make_batch().valid.sum())


def test_nav_learner_two_ranks_end_to_end(tmp_path):
    from bench.netns import actor_argv, learner_argv, rows, write_zenoh
    from nav_common.transport.bus import free_port
    ep = f"tcp/127.0.0.1:{free_port()}"
    run, out = f"rk{os.getpid()}", tmp_path / "run"
    z = write_zenoh(tmp_path / "l.json5", "router", [ep])
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = learner_argv(run, out, z, 3, 2, extra=["--ranks", "2", "--service.preempt_frac", "1.0",
                                                  "--service.checkpoint_every", "3"])
    learner = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               start_new_session=True, text=True)
    actors = subprocess.Popen(actor_argv(run, ep, "w", workers=2), env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        out_text, _ = learner.communicate(timeout=240)
        assert learner.returncode == 0, out_text[-2000:]
        assert actors.wait(60) == 0
    finally:
        for p in (learner, actors):
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait()
    r = rows(out)
    assert [x["update"] for x in r] == [1, 2, 3]
    assert all(x["ranks"] == 2 and x["workers"] == 2 and x["num_valid"] == 2 * 2 * 16 for x in r)
    assert all(x["rank_worker_ids"] == "w0" for x in r)  # rank 0's shard; w1 is rank 1's
    assert r[0]["first_ratio_max_abs_dev"] <= RATIO_TOL
    assert (out / "checkpoints").exists() and not (out / "rank1" / "checkpoints").exists()


@pytest.mark.parametrize("argv, needle", [(["--ranks", "0"], "--service.ranks must be >= 1"),
                                          (["--ranks", "2", "--algo", "bc"], "PPO only")])
def test_bad_ranks_are_one_line_errors(argv, needle, capsys):
    from nav_learner.learner_cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
