"""The Gymnasium Env passes gymnasium's own checker and is deterministic by seed."""
import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from nav_common.sim.env import EnvConfig
from nav_common.sim.gym_env import PointNavGymEnv
from nav_common.sim.render import CameraSpec


def test_gymnasium_env_checker(shared_data):
    env = PointNavGymEnv("simple_room.glb", scene_dir=str(shared_data), up_axis="z",
                         config=EnvConfig(camera=CameraSpec(16, 16)))
    check_env(env, skip_render_check=True)


def test_registered_and_deterministic():
    env = gym.make("nav_common.sim.gym_env:navfleet/PointNav-v0", config=EnvConfig(camera=CameraSpec(16, 16)))
    o1, i1 = env.reset(seed=3)
    o2, i2 = env.reset(seed=3)
    assert np.array_equal(o1["depth"], o2["depth"])
    assert np.array_equal(o1["pointgoal_with_gps_compass"], o2["pointgoal_with_gps_compass"])
    total = 0.0
    for _ in range(600):
        o, r, te, tr, info = env.step(env.action_space.sample())
        total += r
        if te or tr:
            assert "metrics" in info
            break
    assert te or tr
    env.close()
