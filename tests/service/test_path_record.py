"""Training-path recording (nav-actor --record-paths): the recorder on a real PointNavBatchEnv changes no training
data, its paths move by 0 or one forward step, and a real worker of a real learner writes them per rollout."""
from __future__ import annotations

import json

import numpy as np
import torch

from nav_common.agent.path_record import PathRecorder, read_paths, to_cm
from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.agent.rollout import ActorState, RolloutStorage, collect_rollout
from nav_common.agent.step_schema import STEP_FIELDS
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_learner.episodes import sample_episodes
from nav_learner.ppo import PPOConfig
from tests.service.test_service import ROOM, Cluster, train_cfg
import pytest

HW, B, T = 16, 3, 48
# few collisions allowed and a short cap: episodes end by STOP, the collision cap and the step limit alike
ENV = EnvConfig(camera=CameraSpec(HW, HW), max_steps=14, max_collisions=3)


def _rollouts(episodes, record: bool, file=None, n: int = 2):
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(HW, HW), hidden=16))
    rng = np.random.default_rng(7)
    env = PointNavBatchEnv(ENV, B, lambda b: episodes[int(rng.integers(len(episodes)))], SceneLibrary())
    rec = PathRecorder(env, file) if record else None
    acting = rec or env
    gen = torch.Generator().manual_seed(3)
    state = ActorState.initial(policy, acting.reset())
    out = []
    for _ in range(n):
        storage = RolloutStorage.like(T, state.obs, state.hidden)
        state, boot, ended, returns = collect_rollout(policy, acting, storage, state, gen)
        out.append((storage, boot.numpy().copy(), ended, returns))
        if rec is not None:
            rec.flush()
    return out


def _step_lengths_cm(xz) -> np.ndarray:
    return np.hypot(*np.diff(np.asarray(xz, np.float64), axis=0).T)


def _check_steps(xz, collisions: int) -> np.ndarray:
    """Every step moves 0 (turn, STOP, blocked) or one forward step (25 cm, within the 1 cm rounding), except a
    step that hit a wall (the env's collision: less than a full step, sliding along it): at most `collisions`."""
    step = _step_lengths_cm(xz)
    partial = (step > 0) & (np.abs(step - 25.0) > 1.5)
    assert np.all(step <= 26.5) and partial.sum() <= collisions, (step, collisions)
    return step


def test_recording_changes_no_training_data_and_paths_move_by_forward_steps(tmp_path):
    episodes = sample_episodes(SceneLibrary(), [ROOM], 8, seed=1)
    file = tmp_path / "paths" / "w0.jsonl"
    bare, recorded = _rollouts(episodes, False), _rollouts(episodes, True, file)
    for (s0, b0, e0, r0), (s1, b1, e1, r1) in zip(bare, recorded):
        for k in [f.name for f in STEP_FIELDS] + ["hidden"]:  # every per-step array the chunk carries
            np.testing.assert_array_equal(getattr(s0, k), getattr(s1, k), err_msg=k)
        for k in s0.obs:
            np.testing.assert_array_equal(s0.obs[k], s1.obs[k], err_msg=k)
        np.testing.assert_array_equal(b0, b1)
        assert e0 == e1 and r0 == r1
    ended = [m for _, _, e, _ in recorded for m in e]
    lines = read_paths(file)
    assert len(lines) == len(ended) > 5  # one line per ended episode, in order
    assert [(d["episode_id"], d["success"]) for d in lines] == [(m["episode_id"], int(m["success"] > 0)) for m in ended]
    ids = {e.episode_id: e for e in episodes}
    for d, m in zip(lines, ended):
        xz = d["xz_cm"]
        assert len(xz) == m["steps"] + 1 and d["scene_id"] == ROOM  # the start and every step
        start = ids[d["episode_id"]].start_position
        assert np.hypot(*(np.subtract(xz[0], to_cm([start])[0]))) <= 1.5  # the episode's start (x, z)
        step = _check_steps(xz, m["collisions"])
        # the final point is where the episode ended, not the next one's start: the env's path length agrees
        assert abs(step.sum() / 100 - m["path_length"]) <= 0.015 * (step > 0).sum() + 1e-9
    ends = {"cap" if m["collisions"] >= ENV.max_collisions else "limit" if m["steps"] >= ENV.max_steps else "stop"
            for m in ended}
    assert "stop" in ends and len(ends) >= 2, ends  # the final pose is right whatever ended the episode
    assert file.read_text().count("\n") == len(lines)  # written whole, once per rollout


@pytest.fixture(scope="module")
def episodes():
    return sample_episodes(SceneLibrary(), [ROOM], 6, seed=0)


@pytest.fixture
def cluster(tmp_path, episodes):
    made = []

    def make(cfg, **svc):
        made.append(Cluster(tmp_path, cfg, episodes, **svc))
        return made[-1]
    yield make
    for c in made:
        c.stop()


def test_a_real_worker_records_its_training_episodes(cluster, tmp_path, episodes):
    cfg = train_cfg(num_updates=2, env=EnvConfig(camera=CameraSpec(40, 40), max_steps=10),
                    ppo=PPOConfig(rollout_steps=16, epochs=1))
    c = cluster(cfg, checkpoint_every=10, min_workers=1, policy_lag=0)
    c.thread.start()
    c.start_worker("w0", 0, record_paths=str(tmp_path / "paths"))
    c.wait(lambda: not c.thread.is_alive(), what="2 updates")
    c.procs["w0"].join(30)
    lines = read_paths(tmp_path / "paths" / "w0.jsonl")
    known = {e.episode_id for e in episodes}
    assert lines and all(d["episode_id"] in known and d["scene_id"] == ROOM for d in lines)
    assert {d["version"] for d in lines} <= {0, 1, 2}
    for d in lines:
        assert len(d["xz_cm"]) == d["steps"] + 1
        _check_steps(d["xz_cm"], d["collisions"])
    raw = (tmp_path / "paths" / "w0.jsonl").read_text().splitlines()
    assert all(json.loads(x) for x in raw)  # no torn line: each rollout's lines are written at once


def test_record_paths_into_a_folder_that_cannot_be_made_is_one_line(tmp_path, capsys):
    from nav_actors.main import main

    (tmp_path / "file").write_text("")
    assert main(["--record-paths", str(tmp_path / "file" / "paths"), "--run", "r"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--record-paths" in err and "cannot make the folder" in err, err
