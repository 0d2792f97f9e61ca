"""The one config of a training process (single-process trainer now, the distributed learner later).

Set it from flags and one file with nav_common.config (`--ppo.lr 1e-3`, `--config run.toml`); it is saved next
to every run (config.json) so a checkpoint always says how it was made.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

# Settings modules only (no torch, trimesh, Embree): every command builds its --help from this config.
from nav_common import wandb_log
from nav_common.agent.device import resolve as resolve_device
from nav_common.agent.policy_config import PolicyConfig
from nav_common.data.split_sizes import SPLITS
from nav_common.sim.settings import CameraSpec, EnvConfig, EpisodeRules
from nav_learner.algo_config import BCConfig, PPOConfig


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
    device: str = "auto"  # auto | cpu | cuda | cuda:N: where the policy and the update live (auto: cuda if seen)
    amp: bool = False  # bfloat16 autocast of the update's forward, CUDA only (measured slower on this CPU box)
    compile: bool = False  # torch.compile the policy's visual encoder (the update's largest cost)
    log_dir: str | None = None  # tensorboard events + config.json here when set
    log_every: int = 10  # console line every k updates (PPO) or epochs (BC)
    wandb: str | None = None  # a Weights & Biases project: the same rows there too (opt-in; pip install wandb)
    wandb_mode: Literal["auto", "online", "offline", "disabled"] = "auto"  # auto: $WANDB_MODE, else online
    progress: bool = True  # rich progress bar on the console
    env: EnvConfig = field(default_factory=EnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    @classmethod
    def fill_derived(cls, d: dict) -> dict:
        """The policy's input follows the camera: policy.depth = (env.camera.height, env.camera.width) and
        policy.rgb = env.camera.rgb unless the file or a flag gives them (then check() holds them to it)."""
        env, policy = d.get("env", {}), d.get("policy", {})
        cam = env.get("camera", {}) if isinstance(env, dict) else None
        if not isinstance(cam, dict) or not isinstance(policy, dict) or ("depth" in policy and "rgb" in policy):
            return d  # a bad section is reported by the build that follows, under its own name
        from nav_common.config import from_dict

        try:
            spec = from_dict(CameraSpec, {k: v for k, v in cam.items() if k in ("width", "height", "rgb")})
        except ValueError:
            return d
        policy = {"depth": [spec.height, spec.width], "rgb": spec.rgb, **policy}
        return {**d, "policy": policy}

    def updates(self) -> int:
        if self.total_env_steps > 0:
            return math.ceil(self.total_env_steps / (self.num_envs * self.ppo.rollout_steps))
        return self.num_updates

    def check(self) -> "TrainConfig":
        """Every combination that cannot work, refused up front: a one-line ValueError naming the flags."""
        cam, pol, ppo = self.env.camera, self.policy, self.ppo
        if tuple(pol.depth) != (cam.height, cam.width):
            raise ValueError(f"--policy.depth {' '.join(map(str, pol.depth))} must equal the camera's "
                             f"--env.camera.height {cam.height} --env.camera.width {cam.width} "
                             "(leave --policy.depth out: it follows the camera)")
        if pol.rgb != cam.rgb:
            raise ValueError(f"--policy.rgb is {pol.rgb} but --env.camera.rgb is {cam.rgb}: set both or neither")
        pol.check(where="--policy.")
        wandb_log.check(self.wandb, self.wandb_mode)
        resolve_device(self.device)  # the spelling, and cuda where torch sees none: one line
        if self.amp and resolve_device(self.device).type != "cuda":
            raise ValueError("--amp is bfloat16 autocast for a CUDA learner (on this CPU it measured slower, "
                             "docs/benchmarks.md): drop --amp or use --device cuda")
        if not 0.0 < cam.hfov < 180.0:
            raise ValueError(f"--env.camera.hfov {cam.hfov} must be in (0, 180) degrees")
        if not 0.0 <= cam.min_depth < cam.max_depth:
            raise ValueError(f"--env.camera.min_depth {cam.min_depth} and --env.camera.max_depth {cam.max_depth}: "
                             "need 0 <= min_depth < max_depth")
        if pol.num_actions != 4:
            raise ValueError(f"--policy.num_actions {pol.num_actions}: the env has 4 actions "
                             "(STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT)")
        _at_least(1, num_envs=self.num_envs, torch_threads=self.torch_threads, **{
            "env.max_steps": self.env.max_steps, "eval.num_envs": self.eval.num_envs})
        if not self.scenes and not self.dataset:
            raise ValueError("--scenes: give at least one training scene id (or --dataset DIR)")
        if self.dataset and self.episode_file:
            raise ValueError("--dataset and --episode_file are two sources of training episodes: give one")
        for name in ("train_splits", "eval_splits"):
            bad = [s for s in getattr(self, name) if s not in SPLITS]
            if bad:
                raise ValueError(f"--{name}: unknown split {bad[0]!r} (splits: {', '.join(SPLITS)})")
        if not self.train_splits:
            raise ValueError("--train_splits: give at least one split to train on (e.g. train)")
        if self.eval.max_episodes < 0:
            raise ValueError(f"--eval.max_episodes must be >= 0, got {self.eval.max_episodes}")
        if not self.episode_file and not self.dataset:
            _at_least(1, episodes_per_scene=self.episodes_per_scene)
        if self.algo == "ppo":
            _at_least(1, **{"ppo.rollout_steps": ppo.rollout_steps, "ppo.epochs": ppo.epochs,
                            "ppo.num_minibatches": ppo.num_minibatches})
            if self.total_env_steps <= 0:
                _at_least(1, num_updates=self.num_updates)
            if ppo.num_minibatches > self.num_envs:
                raise ValueError(f"--ppo.num_minibatches {ppo.num_minibatches} > --num_envs {self.num_envs}: "
                                 "minibatches hold whole env sequences, so at most one per env")
            _positive(**{"ppo.lr": ppo.lr, "ppo.clip": ppo.clip, "ppo.max_grad_norm": ppo.max_grad_norm})
            if not (0.0 < ppo.gamma <= 1.0 and 0.0 <= ppo.gae_lambda <= 1.0):
                raise ValueError(f"--ppo.gamma {ppo.gamma} must be in (0, 1] and --ppo.gae_lambda "
                                 f"{ppo.gae_lambda} in [0, 1]")
        else:
            _at_least(1, **{"bc.epochs": self.bc.epochs, "bc.batch_size": self.bc.batch_size})
            _positive(**{"bc.lr": self.bc.lr, "bc.max_grad_norm": self.bc.max_grad_norm})
            if not 0.0 <= self.bc.demo_noise < 1.0:
                raise ValueError(f"--bc.demo_noise must be in [0, 1), got {self.bc.demo_noise}")
        return self


def _at_least(low: int, **values: int) -> None:
    for name, v in values.items():
        if v < low:
            raise ValueError(f"--{name} must be >= {low}, got {v}")


def _positive(**values: float) -> None:
    for name, v in values.items():
        if not v > 0:  # also catches NaN
            raise ValueError(f"--{name} must be > 0, got {v}")
