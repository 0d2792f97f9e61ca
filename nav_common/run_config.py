"""The run's one typed config: what every process of a run reads from one file.

TrainConfig (the training process's settings: env, policy, PPO / BC, evaluation; saved with every checkpoint),
ServiceConfig (the distributed learner's `--service.*` settings) and LearnerConfig (the two as one: TrainConfig
keys at the top level and a `service` section). A run's file (nav-train's <out>/run_config.json, the run
folder's config.json: {"train": ..., "service": ...}, or a hand-written JSON / TOML file) is read by nav-learner,
nav-actor and nav-eval alike with `--config FILE` (load_run_config here: shape, types and unknown keys checked
against these dataclasses); each takes what it needs and its flags override the file.

Settings only (no torch, trimesh, Embree, zenoh): every command builds its --help from these, and actors and the
evaluator read them without importing nav_learner (nav_learner.train_config, .algo_config and .service_config
re-export them).
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Literal

from nav_common import wandb_log
from nav_common.agent.device import resolve as resolve_device
from nav_common.agent.policy_config import PolicyConfig
from nav_common.data.split_sizes import SPLITS
from nav_common.sim.settings import CameraSpec, EnvConfig, EpisodeRules
from nav_common.config import load_file, to_dict, from_dict
from nav_common.files import atomic_write


# ---- PPO and BC (nav_learner.ppo, nav_learner.bc) -------------------------------------------------------------
@dataclass
class PPOConfig:
    rollout_steps: int = 128  # T, steps per env per update (used by the actors)
    epochs: int = 2  # passes over each update's rollouts
    num_minibatches: int = 2  # split over envs; clamped to the number of envs present
    clip: float = 0.2  # policy ratio clip and value clip
    lr: float = 2.5e-4  # Adam's learning rate
    adam_eps: float = 1e-5  # Adam's epsilon
    entropy_coef: float = 0.01  # weight of the entropy bonus in the loss
    value_coef: float = 0.5  # weight of the value loss in the loss
    max_grad_norm: float = 0.2  # gradients are clipped to this global norm
    gamma: float = 0.99  # discount factor
    gae_lambda: float = 0.95  # the paper writes Monte-Carlo returns: set 1.0 for that
    clipped_value_loss: bool = True  # the value moves at most `clip` from the behaviour policy's value (habitat, CleanRL)
    # DD-PPO's value (habitat-lab ddppo_pointnav.yaml use_normalized_advantage: False). When on, the mean/std
    # are taken over all valid steps of the batch, once per update, as habitat's PPO.get_advantages does.
    normalize_advantages: bool = False
    # True: a time-limit cut bootstraps with V(final obs) (the sound target). False: the cut is a terminal,
    # habitat-lab's behaviour (its env sets episode_over at max_episode_steps and the mask zeroes V(next)).
    bootstrap_truncation: bool = True


@dataclass
class BCConfig:
    lr: float = 2.5e-4  # Adam's learning rate
    adam_eps: float = 1e-5  # Adam's epsilon
    epochs: int = 10  # passes over the fixed set of expert trajectories
    batch_size: int = 16  # trajectories per gradient step
    max_grad_norm: float = 0.2  # gradients are clipped to this global norm
    demo_noise: float = 0.0  # service BC: share of demo steps replaced by a random move (sub-optimal demos)
    # relabel each demo with a hindsight goal (GCSL): cut at a random step k, STOP there, goal = the pose reached
    # (nav_common.data.demos.hindsight_relabel; the cuts seeded by the run seed and the episode id)
    hindsight: bool = False


# ---- the training process -------------------------------------------------------------------------------------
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
    algo: Literal["ppo", "bc"] = "ppo"  # ppo: reinforcement learning; bc: behaviour cloning of the shortest-path expert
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
    eval_splits: list[str] = field(default_factory=lambda: ["seen_pairs", "unseen_pairs", "unseen_scenes"])  # with dataset
    demo_cache: str | None = None  # BC expert-trajectory cache folder; None: {dataset}/demos with dataset, else none
    rules: EpisodeRules = field(default_factory=EpisodeRules)  # habitat's sampling rules for new pairs
    torch_threads: int = 1  # intra-op threads of this process; 1 in actor workers
    retain_heap: bool = True  # keep freed memory in the heap (glibc; nav_common/heap.py): no page faults per update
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


# ---- the distributed learner's service settings, and the run's file -------------------------------------------
@dataclass
class ServiceConfig:
    run: str = "navfleet"  # run id: the key prefix nav/<run>/...
    endpoint: str = "tcp/127.0.0.1:7447"  # the router listens here
    connect: str | None = None  # join an existing router (client mode) instead of hosting one
    zenoh_config: str | None = None  # zenoh json5 file (its settings win)
    user: str | None = None  # usr/pwd authentication of this session
    password: str | None = None  # usr/pwd authentication password of this session (with user)
    users_file: str | None = None  # router: user:password lines the clients must match
    out: str = "runs/navfleet"  # checkpoints/, log.jsonl, tb/
    resume: bool = False  # continue from the latest checkpoint in <out>/checkpoints ("auto": only if there is one;
    #   starting fresh over checkpoints needs --no-service.resume: nav_learner/resume.py)
    keep_checkpoints: int = 0  # keep the newest N checkpoints and every one nav-eval has not evaluated (0 = all)
    preempt_frac: float = 0.6  # DD-PPO: preempt stragglers once this share of workers delivered
    min_steps_frac: float = 0.25  # ... and they have done this share of T
    checkpoint_every: int = 10  # updates (PPO) / epochs (BC)
    minutes: float = 0.0  # stop after this wall time (0 = no limit)
    min_workers: int = 1  # a version starts once this many actors are live
    start_workers: int = 0  # the first version also waits (<= 120 s) for this many, so all start together
    worker_wait_s: float = 60.0  # fewer live actors than needed this long: say so (log, dashboard), keep waiting
    stop_actors: bool = True  # tell the actors to exit at the end
    policy_lag: int = 1  # 1 (default; a deviation from DD-PPO; bench/e2e.py: 1.23x lag 0's steps/s idle): actors
    #   collect with weights k while the learner updates on version k - 1's rollouts (Sample Factory's APPO style
    #   without V-trace): PPO's ratio and clip are taken against the behaviour policy k - 1, and GAE uses its
    #   values and bootstrap value, as collected. 0: DD-PPO's synchronous loop (update k trains on version k's
    #   rollouts; actors idle during the update)
    barrier_timeout_s: float = 0.0  # stop waiting for a live worker's chunk after this long (a lost chunk, a hung
    #   or silent worker the lease does not catch); 0 = auto: 10 s + 3x the median rollout time of recent chunks
    #   (an incarnation's first version: 60 s); < 0 = never (wait for the lease)
    eval_data: str | None = None  # dataset folder (habitat layout) with the held-out eval splits
    eval_splits: list[str] = field(default_factory=lambda: ["unseen_pairs"])  # splits of eval_data to evaluate
    eval_every: int = 0  # evaluate every k updates and at the end (0 = never); actions sampled unless
    #                      --eval.deterministic, seed --eval.seed, --eval.num_envs envs
    eval_episodes: int = 0  # the first n episodes of each split (0 = all)
    nan_limit: int = 3  # an update with a non-finite loss or weights is undone and counted; this many in a row
    #   stop the run (one line, exit 1); 0 = never stop
    ranks: int = 1  # data-parallel learner processes, each a shard of the actors (nav_learner.ranks)


@dataclass
class LearnerConfig(TrainConfig):
    """The learner process's whole config: parsed and checked as one, then split (`split()`) into the
    TrainConfig that checkpoints record and the ServiceConfig of this process."""
    service: ServiceConfig = field(default_factory=ServiceConfig)

    def split(self) -> tuple[TrainConfig, ServiceConfig]:
        train = {f.name: getattr(self, f.name) for f in dataclasses.fields(TrainConfig)}
        return TrainConfig(**train), self.service


def file_dict(path) -> dict:
    """A learner config file as LearnerConfig's dict: the saved {"train": ..., "service": ...} shape is
    flattened; anything else is read as is (TrainConfig keys plus a `service` table)."""

    d = load_file(path)
    if not isinstance(d, dict):
        raise ValueError(f"config file {path}: the top level must be a table/object")
    if "train" in d and isinstance(d["train"], dict) and set(d) <= {"train", "service"}:
        return {**d["train"], "service": d.get("service", {})}
    return d


RUN_CONFIG = "run_config.json"  # nav-train's hand-over to its children (nav-learner, nav-actor, nav-eval --config)


def save_config(path, cfg: TrainConfig, svc: ServiceConfig):
    """The configs as one file in the shape --config reads back exactly ({"train": ..., "service": ...}: the
    run folder's config.json, nav-train's run_config.json); returns `path`."""

    # atomic: nav-eval, a resume and the children read it while a run may be writing it
    atomic_write(path, (json.dumps({"train": to_dict(cfg), "service": to_dict(svc)}, indent=2) + "\n").encode())
    return path


@dataclass
class RunFile:
    """A run's config file as read by a process that takes only part of it (nav-actor, nav-eval --config)."""
    path: str  # the file read
    train: TrainConfig  # its settings, defaults for what it leaves out
    service: ServiceConfig  # its service section, the same
    keys: frozenset[str]  # the dotted keys the file itself gives ("seed", "service.run", "env.camera.width")

    def gives(self, key: str) -> bool:
        return key in self.keys

    def router(self) -> tuple[str, str]:
        """(file key, endpoint) of the run's router: the one the learner joined, else the one it hosts."""
        svc = self.service
        return ("service.connect", svc.connect) if svc.connect else ("service.endpoint", svc.endpoint)

    def take(self, args, typed: set[str], values: dict) -> None:
        """args.<dest> = value for each {dest: (file key, value)} the file gives and no flag typed (`typed`:
        nav_common.cli.flags.typed): flags override the file, the file overrides the environment and defaults."""
        for dest, (key, value) in values.items():
            if dest not in typed and self.gives(key):
                setattr(args, dest, value)


def _dotted(d: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        out.add(prefix + k)
        if isinstance(v, dict):
            out |= _dotted(v, f"{prefix}{k}.")
    return out


def load_run_config(path) -> RunFile:
    """A run's file, checked as nav-learner --config checks it: a missing or unreadable file, bad JSON / TOML, an
    unknown key or a value of the wrong type is a one-line ValueError naming it; what it leaves out is the
    default. Combinations are not checked here (TrainConfig.check() is the learner's: its --device cuda need
    not hold on an actor host)."""

    d = file_dict(path)
    train, service = from_dict(LearnerConfig, d).split()
    return RunFile(str(path), train, service, frozenset(_dotted(d)))
