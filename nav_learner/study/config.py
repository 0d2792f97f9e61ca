"""The study's one typed config: presets tiny / small / paper, overridable by one file (--config) and flags.

    nav-study --preset small --out runs/study --seeds 0 1 --arms ppo bc --ppo_steps 400000

Every field is a flag (nav_common.config); `--preset` picks the starting values (the class defaults are the
`small` preset), a JSON/TOML file overrides them, typed flags override the file. The config is saved as
DIR/study.json; a rerun into the same DIR with a different dataset definition is refused (the dataset is part of
every arm's result).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

ALL_ARMS = ("ppo", "bc", "bc_aug", "ppo_1scene", "bc_1scene", "ppo_1scene_ps", "bc_1scene_tot", "ppo_maxent",
            "bc_noisy", "ppo_mc", "ppo_absgoal", "ppo_nodist", "bc_hindsight")


@dataclass
class StudyConfig:
    PRESETS: ClassVar[dict[str, dict]] = {}
    out: str = "runs/study"  # the study folder: data/, runs/<arm>/seed<k>/, results.json, report.md, figures/
    # training seeds (each arm runs once per seed); with vary_data_seed, seed k also resamples the pairs (data seed
    # data_seed + k) for every arm alike, so arms of one seed stay paired; the scene set (scene_set_seed) is fixed
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    vary_data_seed: bool = True  # seed k also resamples the pairs (see seeds)
    arms: list[str] = field(default_factory=lambda: list(ALL_ARMS))  # which arms to run (see nav_learner.study.arms)
    # -- the dataset (the paper's splits; procedural scenes) ------------------------------------------------------
    # a `nav-dataset build` folder to run on (scene files, habitat episode files, another scene-set seed) instead of
    # building DIR/data; its pairs are fixed across seeds (vary_data_seed does not resample them)
    dataset: str = ""
    train_family: str = "apartment"  # procedural generator family of the training scenes (procgen_layout.STYLES)
    val_family: str = "apartment"  # ... of the unseen scenes: another family makes them unseen in what depth sees
    scene_size: float = 0.6  # procgen size factor of every scene (1 = Gibson-sized apartments)
    scene_set_seed: int = 0  # seed of the procedural scene set
    data_seed: int = 0  # episode sampling seed
    num_train_scenes: int = 4  # the paper's 4 (the 1-scene arms use the first)
    num_val_scenes: int = 3  # unseen scenes (the paper: 14 Gibson validation scenes)
    train: int = 200  # training pairs per training scene (the paper: 2000)
    seen_pairs: int = 50  # per training scene, drawn from train (the paper: 200)
    unseen_pairs: int = 50  # per training scene, disjoint from train (the paper: 200)
    train_aug: int = 200  # per training scene, augmented BC's extra pairs (the paper: 2000)
    unseen_scenes: int = 150  # episodes over all validation scenes (the paper: 994)
    max_geodesic: float = 5.0  # m (habitat's generator: 30; short pairs make a CPU-sized task)
    # -- training (through nav-train: learner + actor workers + nav-eval) ----------------------------------------
    camera: int = 32  # square depth camera (the policy's input follows it)
    hidden: int = 128  # recurrent core width
    max_steps: int = 150  # episode step cap (the paper: 500)
    workers: int = 2  # actor worker processes
    envs: int = 8  # envs per worker
    rollout_steps: int = 64  # PPO T
    ppo_epochs: int = 4  # PPO epochs per update
    ppo_lr: float = 1e-3  # PPO's learning rate
    ppo_steps: int = 800_000  # first env-step budget of each PPO arm (then extended to a plateau, up to the cap)
    entropy_coef: float = 0.01  # PPO's entropy coefficient (DD-PPO's 0.01)
    maxent_entropy_coef: float = 0.05  # the ppo_maxent arm's stronger maximum-entropy term
    bc_epochs: int = 60  # first BC budget: passes over the fixed demonstrations (then extended, up to the cap)
    bc_lr: float = 1e-3  # BC's learning rate
    bc_batch: int = 16  # trajectories per BC step
    demo_noise: float = 0.2  # bc_noisy: share of demo steps replaced by a random move
    # bc_hindsight: the same for its demos, which hindsight relabelling then turns into demos of where they went
    hindsight_noise: float = 0.5
    minutes: float = 60.0  # wall-time cap of one arm's training (the budgets above normally end it first)
    ppo_checkpoint_every: int = 75  # updates between checkpoints (each is evaluated on every split: the curves)
    bc_checkpoint_every: int = 5  # epochs between checkpoints
    learner_threads: int = 1  # torch threads of the learner's update (1 on a shared 2-core box)
    eval_workers: int = 1  # nav-eval's worker processes
    learner_flags: list[str] = field(default_factory=list)  # extra nav-learner flags for every arm
    ppo_gae_lambda: float = 0.95  # GAE lambda of every PPO arm but ppo_mc (lambda 1: Monte-Carlo returns)
    # -- convergence: an arm trains until its mean eval SR over the splits plateaus, or up to cap_factor x budget ---
    plateau_k: int = 4  # the last k evaluations (>= 3)
    plateau_delta: float = 0.03  # the last-k mean within this of the best k-window mean
    # the slope test over the second half of the evaluations when that is more than k (a slow rise over few noisy
    # points passes a k-point test); off: over the last k, as before
    plateau_half: bool = True
    cap_factor: float = 2.0  # budget cap = cap_factor x the first budget
    extend_factor: float = 0.25  # each extension adds this x the first budget
    # -- diagnostics beside the protocol's sampled numbers (final checkpoint) ---------------------------------------
    greedy_eval: bool = True  # also evaluate the final checkpoint with argmax actions
    extra_eval_seeds: int = 2  # and with this many further action-sampling seeds
    expert_eval: bool = True  # evaluate the shortest-path expert (claim 4's margin: its own SR - SPL gap)
    # the mechanism's coverage (nav_learner.study.coverage): the PPO arms' actors record their training paths and the
    # final checkpoint's unseen-pair evaluation of those and the BC arms saves its paths
    record_paths: bool = True
    # -- tuning (nav-study --tune): lr x epochs per algorithm on a dev split that no verdict reads ----------------
    tune_lr_factors: list[float] = field(default_factory=lambda: [0.33, 1.0, 3.0])  # x ppo_lr / bc_lr, each tried
    tune_ppo_epochs: list[int] = field(default_factory=lambda: [2, 4])  # PPO epochs per update, each tried
    tune_bc_epochs: list[int] = field(default_factory=lambda: [30, 60])  # BC epoch budgets, each tried
    tune_fraction: float = 0.5  # a tuning run's PPO env steps: this x ppo_steps
    dev_pairs: int = 25  # per training scene, taken from train_aug (no verdict reads train_aug; bc_aug trains on it)
    # -- verdicts --------------------------------------------------------------------------------------------------
    margin: float = 0.05  # the equivalence band +-margin: "about equal" inside it, "beats" needs more than it
    gap_scale: float = 2.0  # claim 4's margin: max(gap_scale x the expert's SR - SPL gap on the split, gap_floor)
    gap_floor: float = 0.02  # claim 4's margin is at least this
    bootstrap: int = 2000  # bootstrap resamples of the CIs
    progress: bool = True  # rich progress on the console

    def check(self) -> "StudyConfig":
        bad = [a for a in self.arms if a not in ALL_ARMS]  # (arms.ARMS defines them: tests/study/test_study_units.py)
        if bad:
            raise ValueError(f"--arms: unknown arm {bad[0]!r} (arms: {', '.join(ALL_ARMS)})")
        if not self.arms or not self.seeds:
            raise ValueError("--arms and --seeds need at least one value each")
        if len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ValueError(f"--seeds must be distinct and >= 0, got {self.seeds}")
        for name in ("num_train_scenes", "train", "seen_pairs", "unseen_pairs", "camera", "hidden", "max_steps",
                     "workers", "envs", "rollout_steps", "ppo_epochs", "ppo_steps", "bc_epochs", "bc_batch",
                     "learner_threads", "eval_workers", "bootstrap", "plateau_k"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if self.seen_pairs > self.train:
            raise ValueError(f"--seen_pairs {self.seen_pairs} > --train {self.train}: seen pairs are training pairs")
        if "bc_aug" in self.arms and self.train_aug < 1:
            raise ValueError("arm bc_aug needs --train_aug >= 1 (augmented BC's extra pairs per scene)")
        if self.num_val_scenes < 1 or self.unseen_scenes < 1:
            raise ValueError("--num_val_scenes and --unseen_scenes must be >= 1 (the unseen-scenes split)")
        for name in ("demo_noise", "hindsight_noise"):
            if not 0.0 <= getattr(self, name) < 1.0:  # 1: no expert step left to recover with
                raise ValueError(f"--{name} must be in [0, 1), got {getattr(self, name)}")
        if not 0.0 < self.margin < 1.0:
            raise ValueError(f"--margin must be in (0, 1), got {self.margin}")
        if self.plateau_k < 3:
            raise ValueError(f"--plateau_k must be >= 3 (a slope and its interval), got {self.plateau_k}")
        if self.cap_factor < 1.0 or self.extend_factor <= 0.0:
            raise ValueError("--cap_factor must be >= 1 and --extend_factor > 0")
        if not 0.0 <= self.ppo_gae_lambda <= 1.0:
            raise ValueError(f"--ppo_gae_lambda must be in [0, 1], got {self.ppo_gae_lambda}")
        if not self.scene_size > 0 or not self.max_geodesic > 1.0 or not self.minutes > 0:
            raise ValueError("--scene_size and --minutes must be > 0 and --max_geodesic > 1 (m)")
        return self

    def dataset_definition(self) -> dict:
        """What the dataset depends on: a study folder built for another definition is refused."""
        keys = ("scene_size", "scene_set_seed", "data_seed", "num_train_scenes", "num_val_scenes", "train",
                "seen_pairs", "unseen_pairs", "train_aug", "unseen_scenes", "max_geodesic")
        return {k: getattr(self, k) for k in keys}


# tiny: minutes end to end (tests, first contact: the pipeline, not the verdicts; one seed, no budget extension).
# small: the class defaults, 3 seeds (see docs/study.md for its wall time on a 2-core machine). paper: the paper's sizes (4 x 2000 pairs, 994 over 14 val scenes,
# 500-step episodes, 1-30 m) with DD-PPO's settings and network, budgets for a cluster.
StudyConfig.PRESETS = {
    "tiny": dict(scene_size=0.5, num_train_scenes=2, num_val_scenes=1, train=6, seen_pairs=3, unseen_pairs=3,
                 train_aug=4, unseen_scenes=4, max_geodesic=2.5, camera=16, hidden=16, max_steps=24, workers=1,
                 envs=2, rollout_steps=8, ppo_epochs=1, ppo_steps=32, bc_epochs=2, minutes=3.0,
                 ppo_checkpoint_every=1, bc_checkpoint_every=1, bootstrap=200, seeds=[0], plateau_k=3, cap_factor=1.0,
                 greedy_eval=False, extra_eval_seeds=0, tune_lr_factors=[1.0, 3.0], tune_ppo_epochs=[1],
                 tune_bc_epochs=[2], dev_pairs=2),
    # warren unseen scenes: the training scenes' geodesic distribution (W1 0.11 m) in a layout depth sees differently
    # (start depth W1 0.30 m, narrower clearance); apartment ones were no harder than seen pairs (docs/study.md)
    "small": dict(val_family="warren"),
    "paper": dict(scene_size=1.0, num_train_scenes=4, num_val_scenes=14, train=2000, seen_pairs=200,
                  unseen_pairs=200, train_aug=2000, unseen_scenes=994, max_geodesic=30.0, camera=256, hidden=512,
                  max_steps=500, workers=64, envs=4, rollout_steps=128, ppo_epochs=2, ppo_lr=2.5e-4,
                  ppo_steps=500_000_000, bc_epochs=50, bc_lr=2.5e-4, minutes=7 * 24 * 60.0,
                  ppo_checkpoint_every=500, bc_checkpoint_every=5, learner_threads=8, eval_workers=8,
                  learner_flags=["--policy.preset", "paper", "--policy.hidden", "512", "--ppo.max_grad_norm", "0.2"]),
}
