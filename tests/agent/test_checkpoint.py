"""Checkpoints: round trip, atomic writes under a concurrent reader, corruption detected, mismatches named."""
import threading

import pytest
import torch

from tests.conftest import assert_one_line
from nav_common.agent.checkpoint import (FORMAT, checkpoint_path, list_checkpoints, load_checkpoint,
                                         policy_from_checkpoint, save_checkpoint)
from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.config import to_dict
from nav_common.errors import CheckpointError
from nav_common.sim.env import EnvConfig
from nav_common.sim.render import CameraSpec

CAM = CameraSpec(40, 40)
PCFG = PolicyConfig(depth=(40, 40), hidden=32)


def save(path, update=3, policy=None, cfg=PCFG, cam=CAM, **extra):
    torch.manual_seed(update)
    policy = policy or Policy(cfg)
    return save_checkpoint(path, policy_state=policy.state_dict(), policy_config=to_dict(cfg),
                           env_config=to_dict(EnvConfig(camera=cam, max_steps=30)), algo="ppo", update=update,
                           env_steps=1000 * update, extra=extra)


def test_round_trip_keeps_weights_and_extra_state(tmp_path):
    torch.manual_seed(0)
    policy = Policy(PCFG)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    policy(*_step_inputs())[0].sum().backward()
    opt.step()
    rng = torch.get_rng_state()
    p = save(checkpoint_path(tmp_path, 7), update=7, policy=policy, optimizer=opt.state_dict(), rng=rng,
             counters={"chunks": 12})
    assert p == tmp_path / "checkpoints" / "ckpt-000007.pt"
    ck = load_checkpoint(p)
    assert (ck.algo, ck.update, ck.env_steps, ck.extra["counters"]) == ("ppo", 7, 7000, {"chunks": 12})
    assert torch.equal(ck.extra["rng"], rng)
    opt2 = torch.optim.Adam(Policy(PCFG).parameters(), lr=1e-3)
    opt2.load_state_dict(ck.extra["optimizer"])  # the optimizer resumes from the file
    again = policy_from_checkpoint(ck, camera=CAM, policy=PCFG)
    for a, b in zip(policy(*_step_inputs()), again(*_step_inputs())):
        assert torch.equal(a, b)


def _step_inputs(n=2):
    g = torch.Generator().manual_seed(1)
    obs = {"depth": torch.rand(1, n, 40, 40, 1, generator=g), "pointgoal": torch.rand(1, n, 2, generator=g)}
    return obs, torch.zeros(1, n, dtype=torch.int64), torch.zeros(1, n), torch.zeros(1, n, 32)


def test_listing_is_in_step_order_and_ignores_temp_files(tmp_path):
    for k in (12, 3, 100000, 45):
        save(checkpoint_path(tmp_path, k), update=k)
    (tmp_path / "checkpoints" / ".ckpt-000046.pt.123.tmp").write_bytes(b"partial")
    (tmp_path / "checkpoints" / "notes.txt").write_text("x")
    assert [s for s, _ in list_checkpoints(tmp_path / "checkpoints")] == [3, 12, 45, 100000]
    assert list_checkpoints(tmp_path / "nothing") == []


def test_concurrent_reader_never_sees_a_partial_file(tmp_path):
    path = checkpoint_path(tmp_path, 1)
    save(path)
    stop, errors, reads = threading.Event(), [], [0]

    def reader():
        while not stop.is_set():
            try:
                load_checkpoint(path)
                reads[0] += 1
            except CheckpointError as e:
                errors.append(str(e))

    t = threading.Thread(target=reader)
    t.start()
    for k in range(15):
        save(path, update=k)
    stop.set()
    t.join()
    assert not errors and reads[0] > 0
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temp file left behind


def test_missing_truncated_and_corrupt_files_are_one_line_errors(tmp_path):
    good = save(tmp_path / "good.pt").read_bytes()
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "absent.pt")
    assert_one_line(e, "absent.pt", "no such file")
    (tmp_path / "cut.pt").write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "cut.pt")
    assert_one_line(e, "cut.pt", "unreadable")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "junk.pt")
    assert_one_line(e, "junk.pt")
    # A well-formed torch file whose weights changed after the checksum was taken.
    data = torch.load(tmp_path / "good.pt", weights_only=True)
    name = next(iter(data["payload"]["policy_state"]))
    data["payload"]["policy_state"][name] = data["payload"]["policy_state"][name] + 1e-3
    torch.save(data, tmp_path / "flipped.pt")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "flipped.pt")
    assert_one_line(e, "flipped.pt", "checksum")
    torch.save({"format": "other", "payload": {}}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "foreign.pt")
    assert_one_line(e, FORMAT)


def test_other_architecture_or_camera_is_named(tmp_path):
    ck = load_checkpoint(save(tmp_path / "c.pt"))
    with pytest.raises(CheckpointError) as e:
        policy_from_checkpoint(ck, policy=PolicyConfig(depth=(40, 40), hidden=32, rnn="lstm"))
    assert_one_line(e, "architecture", "policy.rnn", "'gru'", "'lstm'")
    with pytest.raises(CheckpointError) as e:
        policy_from_checkpoint(ck, policy={"hidden": 64})
    assert_one_line(e, "policy.hidden", "32", "64")
    with pytest.raises(CheckpointError) as e:
        policy_from_checkpoint(ck, camera=CameraSpec(64, 64))
    assert_one_line(e, "camera", "env.camera.width", "40", "64")
    # critic is not architecture: a PPO checkpoint serves an evaluator that expects the actor only
    assert policy_from_checkpoint(ck, camera=CAM, policy={"critic": False}).critic is not None
