"""The env options behind the study's secondary ablations (the paper's section 2.2 / 3.2): no distance-change
reward, and the goal in the episode's start frame (habitat-lab's PointGoalSensor) instead of the agent's."""
from __future__ import annotations

import numpy as np
import pytest

from nav_common.sim.env import MOVE_FORWARD, TURN_LEFT, EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode, yaw_to_quat
from nav_common.sim.render import CameraSpec

PG = "pointgoal_with_gps_compass"


def _env(lib, **cfg):
    ep = Episode("e0", "room", [-2.0, 0.0, 0.0], yaw_to_quat(0.0), [2.0, 0.0, 0.5])
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(8, 8), **cfg), 1, lambda b: ep, lib, auto_reset=False)
    return env, env.reset()


def test_no_distance_change_reward(room):
    env, _ = _env(room)
    flat, _ = _env(room, distance_reward=0.0)
    for a in (TURN_LEFT, MOVE_FORWARD, MOVE_FORWARD):
        d0 = float(env.distance[0])
        _, r, *_ = env.step([a])
        _, r0, *_ = flat.step([a])
        assert r[0] == pytest.approx(d0 - float(env.distance[0]) - 1e-4, abs=1e-6)  # habitat's reward
        assert r0[0] == pytest.approx(-1e-4, abs=1e-9)  # only the slack: no stepwise guidance


def test_goal_in_the_start_frame_is_fixed_for_the_episode(room):
    env, obs = _env(room)
    fixed, obs_f = _env(room, goal_frame="start")
    np.testing.assert_allclose(obs_f[PG], obs[PG], atol=1e-6)  # at the start the two frames agree
    for a in (TURN_LEFT, TURN_LEFT, MOVE_FORWARD, MOVE_FORWARD):
        obs, *_ = env.step([a])
        obs_f, *_ = fixed.step([a])
    assert abs(float(obs[PG][0, 1]) - float(obs_f[PG][0, 1])) > 0.1  # the agent's frame turned with it
    np.testing.assert_allclose(obs_f[PG], fixed._observe(np.arange(1), [])[0][PG], atol=0)
    first = _env(room, goal_frame="start")[1][PG]
    np.testing.assert_allclose(obs_f[PG], first, atol=1e-6)  # the start frame's vector never moved


def test_start_frame_final_observation_of_a_truncated_episode(room):
    eps = [Episode(str(i), "room", [-2.0, 0.0, 0.0], yaw_to_quat(0.0), g) for i, g in
           enumerate(([2.0, 0.0, 0.5], [0.0, 0.0, -1.5], [1.0, 0.0, 1.0]))]
    it = iter(eps)
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(8, 8), max_steps=2, goal_frame="start"), 1,
                           lambda b: next(it, None), room)
    first = env.reset()[PG].copy()
    env.step([TURN_LEFT])
    obs, _, _, truncated, infos = env.step([MOVE_FORWARD])
    assert truncated[0]
    np.testing.assert_allclose(infos[0]["final_observation"][PG], first[0], atol=1e-6)  # the ended episode's own
    assert np.abs(obs[PG][0] - first[0]).max() > 0.1  # the next episode's goal, in its own start frame
