"""The one config of a training process (single-process trainer now, the distributed learner later).

Set it from flags and one file with nav_common.config (`--ppo.lr 1e-3`, `--config run.toml`); it is saved next
to every run (config.json) so a checkpoint always says how it was made.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import EpisodeRules
from nav_common.agent.policy import PolicyConfig
from nav_common.data.splits import SPLITS
from nav_learner.bc import BCConfig
from nav_learner.ppo import PPOConfig


@dataclass
class EvalConfig:
    num_envs: int = 8  # envs stepped together while evaluating
    deterministic: bool = False  # argmax actions; the paper samples at evaluation (False)
    every_updates: int = 0  # evaluate during training every k updates (PPO) or epochs (BC); 0 = only at the end
    seed: int = 0  # seeds the action sampling of the evaluator
    pairs: int = 50  # quick start (no dataset): per scene, seen pairs (the first training pairs) and as many unseen
    max_episodes: int = 0  # > 0: evaluate an evenly spread subset of at most this many episodes per eval split


@dataclass
class TrainConfig:
    algo: Literal["ppo", "bc"] = "ppo"
    seed: int = 0  # seeds the network init, action sampling, episode order and minibatch order
    num_envs: int = 8  # B envs in this process (PPO)
    num_updates: int = 100  # PPO updates (ignored when total_env_steps > 0)
    total_env_steps: int = 0  # > 0: run ceil(total_env_steps / (num_envs * ppo.rollout_steps)) updates
    anneal_lr: bool = False  # linear learning-rate decay to 0 over the run (CleanRL / habitat option)
    scenes: list[str] = field(default_factory=lambda: ["proc://room/0?w=4&d=4"])  # training scene ids
    scene_dir: str | None = None  # folder that relative scene paths resolve against
    episodes_per_scene: int = 200  # training (s0, g) pairs sampled per scene when no episode file is given
    episode_file: str | None = None  # habitat episodes .json.gz instead of sampling (read by the caller)
    dataset: str | None = None  # a `nav-dataset build` folder: the paper's protocol (train on it, evaluate its splits)
    train_splits: list[str] = field(default_factory=lambda: ["train"])  # with dataset; augmented BC: train,train_aug
    eval_splits: list[str] = field(default_factory=lambda: ["seen_pairs", "unseen_pairs", "unseen_scenes"])
    demo_cache: str | None = None  # BC expert-trajectory cache folder; None: {dataset}/demos with dataset, else none
    rules: EpisodeRules = field(default_factory=EpisodeRules)  # habitat's sampling rules for new pairs
    torch_threads: int = 1  # intra-op threads of this process; 1 in actor workers
    log_dir: str | None = None  # tensorboard events + config.json here when set
    log_every: int = 10  # console line every k updates (PPO) or epochs (BC)
    progress: bool = True  # rich progress bar on the console
    env: EnvConfig = field(default_factory=EnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def updates(self) -> int:
        if self.total_env_steps > 0:
            return math.ceil(self.total_env_steps / (self.num_envs * self.ppo.rollout_steps))
        return self.num_updates

    def check(self) -> "TrainConfig":
        """Cross-section consistency the dataclass types cannot express; one-line ValueErrors."""
        cam = self.env.camera
        if tuple(self.policy.depth) != (cam.height, cam.width):
            raise ValueError(f"policy.depth {tuple(self.policy.depth)} must equal the camera's (height, width) "
                             f"({cam.height}, {cam.width})")
        if self.policy.rgb != cam.rgb:
            raise ValueError(f"policy.rgb={self.policy.rgb} but env.camera.rgb={cam.rgb}")
        if self.num_envs < 1 or self.ppo.rollout_steps < 1:
            raise ValueError("num_envs and ppo.rollout_steps must be >= 1")
        if not self.scenes and not self.dataset:
            raise ValueError("scenes: give at least one training scene id (or --dataset DIR)")
        if self.dataset and self.episode_file:
            raise ValueError("dataset and episode_file are two sources of training episodes: give one")
        for name in ("train_splits", "eval_splits"):
            bad = [s for s in getattr(self, name) if s not in SPLITS]
            if bad:
                raise ValueError(f"{name}: unknown split {bad[0]!r} (splits: {', '.join(SPLITS)})")
        if not self.train_splits:
            raise ValueError("train_splits: give at least one split to train on (e.g. train)")
        if self.eval.max_episodes < 0:
            raise ValueError(f"eval.max_episodes must be >= 0, got {self.eval.max_episodes}")
        return self
