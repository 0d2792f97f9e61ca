"""--device: every tensor path follows the policy's device; the learner path runs with --device cpu through
the same code (and uint8 depth on the wire through the real learner and workers); what cannot work is one line."""
import subprocess
import sys

import pytest
import torch

from nav_common.agent import device
from nav_common.agent.policy import PolicyConfig
from nav_learner.ppo import PPOConfig, make_optimizer, ppo_update
from nav_learner.train_config import TrainConfig
from tests.agent.test_ppo import collect, make_policy
from tests.service.test_service import HW, RATIO_TOL, cluster_factory, episodes, train_cfg  # noqa: F401 (fixtures)

torch.set_num_threads(1)


def test_device_spelling_and_availability_are_one_line_errors():
    assert device.resolve("cpu") == torch.device("cpu")
    assert device.resolve("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    for bad in ("gpu", "cuda:x", "CUDA"):
        with pytest.raises(ValueError, match=r"--device .*expected auto, cpu, cuda or cuda:N"):
            device.resolve(bad)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="--device cuda: torch sees no CUDA device here"):
            TrainConfig(device="cuda").check()
        with pytest.raises(ValueError, match="--amp is bfloat16 autocast for a CUDA learner"):
            TrainConfig(device="cpu", amp=True).check()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a machine without CUDA")
def test_nav_learner_refuses_cuda_without_one_in_one_line():
    r = subprocess.run([sys.executable, "-m", "nav_learner.learner_cli", "--device", "cuda"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "--device cuda" in lines[0] and "Traceback" not in r.stderr


def test_amp_update_runs_and_stays_close_on_cpu():
    """bf16 autocast is CUDA-only in the CLI (slower on this CPU); the code path itself is device-agnostic and
    its losses stay within bf16 rounding of float32's."""
    policy = make_policy()
    batch = collect(policy, T=8, N=2)
    twin = make_policy()
    m32 = ppo_update(policy, make_optimizer(policy), batch, PPOConfig(epochs=1, num_minibatches=1))
    m16 = ppo_update(twin, make_optimizer(twin), batch, PPOConfig(epochs=1, num_minibatches=1), amp=True)
    assert abs(m16["value_loss"] - m32["value_loss"]) <= 0.02 * abs(m32["value_loss"]) + 1e-3
    assert m16["first_ratio_max_abs_dev"] < 0.05  # bf16 logits vs the actor's float32 ones


def test_learner_path_with_device_cpu_and_uint8_depth(cluster_factory):  # noqa: F811
    """The real Learner with device 'cpu' and workers with --device cpu, uint8 depth on the wire: 2 updates,
    PPO's first ratio 1 through the quantised chunks, the policy where the flag put it."""
    cfg = train_cfg(num_updates=2, device="cpu",
                    policy=PolicyConfig(depth=(HW, HW), hidden=32, depth_dtype="uint8"))
    c = cluster_factory(cfg, checkpoint_every=0, min_workers=1, policy_lag=0)
    assert next(c.learner.policy.parameters()).device == torch.device("cpu")
    assert c.learner.obs_spec["depth"][1] == "|u1"
    c.thread.start()
    c.start_worker("w0", 0, device="cpu")
    c.wait(lambda: not c.thread.is_alive(), what="2 updates")
    h = c.learner.history
    assert [r["update"] for r in h] == [1, 2] and h[0]["rejected"] == 0
    assert h[0]["first_ratio_max_abs_dev"] <= RATIO_TOL
