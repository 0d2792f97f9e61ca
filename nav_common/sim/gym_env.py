"""A Gymnasium `Env` over one PointNav agent: gymnasium.make("navfleet/PointNav-v0").

With gymnasium 0.26-0.29 the plain id works after `pip install` (a plugin entry point, see gym_plugin.py);
gymnasium >= 1.0 has no plugins: there use gymnasium.make("nav_common.sim.gym_env:navfleet/PointNav-v0"), which
imports this module for you, or import it first."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode, EpisodeRules, sample_episode
from nav_common.sim.gym_plugin import register_envs
from nav_common.sim.scenes import SceneLibrary

DEFAULT_SCENE = "proc://room/0?w=4&d=4"


class PointNavGymEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, scene_id: str = DEFAULT_SCENE, episodes: list[Episode] | None = None,
                 config: EnvConfig | None = None, scene_dir: str | None = None, up_axis: str = "y",
                 render_mode: str | None = None, rules: EpisodeRules = EpisodeRules()):
        self.config = config or EnvConfig()
        self.scene_id, self.episodes, self.rules, self.render_mode = scene_id, episodes, rules, render_mode
        self._next: Episode | None = None
        self._env = PointNavBatchEnv(self.config, 1, lambda b: self._next, SceneLibrary(scene_dir, up_axis), auto_reset=False)
        cam = self.config.camera
        obs = {"depth": spaces.Box(0.0, 1.0, (cam.height, cam.width, 1), np.float32),
               "pointgoal_with_gps_compass": spaces.Box(np.array([0.0, -np.pi], np.float32),
                                                        np.array([np.inf, np.pi], np.float32), dtype=np.float32)}
        if cam.rgb:
            obs["rgb"] = spaces.Box(0, 255, (cam.height, cam.width, 3), np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(4)

    def _one(self, obs: dict) -> dict:
        return {k: v[0] for k, v in obs.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "episode" in options:
            self._next = options["episode"]
        elif self.episodes:
            self._next = self.episodes[int(self.np_random.integers(len(self.episodes)))]
        else:
            grid = self._env.scenes.get(self.scene_id).grid
            self._next = sample_episode(grid, self.scene_id, self.np_random, "gym", self.rules,
                                        cache=self._env.fields, island=grid.largest_island())
        obs = self._env.reset()
        return self._one(obs), {"episode_id": self._next.episode_id}

    def step(self, action):
        obs, r, te, tr, infos = self._env.step(np.array([int(action)]))
        return self._one(obs), float(r[0]), bool(te[0]), bool(tr[0]), infos[0]

    def render(self):
        """The current depth frame as an RGB image (near = dark)."""
        obs = self._env._observe(np.arange(1), [])[0]
        return np.repeat((obs["depth"][0] * 255).astype(np.uint8), 3, axis=-1)


register_envs()
