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


ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
FRESH = r"""
import sys, tomllib
import gymnasium
from importlib.metadata import entry_points
from gymnasium.envs.registration import namespace
assert not any(m.startswith("nav_common") for m in sys.modules), "nothing of navfleet may be imported up front"
declared = tomllib.load(open(sys.argv[1], "rb"))["project"]["entry-points"]["gymnasium.envs"]
installed = {e.name: e.value for e in entry_points(group="gymnasium.envs")}
if int(gymnasium.__version__.split(".")[0]) >= 1 or installed.get("navfleet") != declared["navfleet"]:
    # gymnasium >= 1.0 dropped plugins (or the venv holds an older install): run what the 0.26-0.29 loader runs
    # (load_plugin_envs: the entry point's function inside namespace(key)) on the entry point pyproject declares.
    module, attr = declared["navfleet"].split(":")
    with namespace("navfleet"):
        getattr(__import__(module, fromlist=[attr]), attr)()
assert "nav_common.sim.gym_env" not in sys.modules, "registration must stay lazy"
from nav_common.sim.env import EnvConfig
from nav_common.sim.render import CameraSpec
from gymnasium.utils.env_checker import check_env
env = gymnasium.make("navfleet/PointNav-v0", config=EnvConfig(camera=CameraSpec(16, 16)))
check_env(env.unwrapped, skip_render_check=True)
print("OK", env.spec.id)
"""


def test_gymnasium_make_by_plain_id_in_a_fresh_interpreter():
    """The plugin entry point pyproject.toml declares registers the plain id, lazily, in a new process."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", FRESH, str(ROOT / "pyproject.toml")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "OK navfleet/PointNav-v0" in r.stdout, r.stderr[-2000:]
