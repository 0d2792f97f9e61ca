"""The study's arms: what each trains on and the nav-learner flags that make it differ from the others.

Every arm trains through nav-train (learner + actor workers + nav-eval), so the only differences are the view of
the dataset it trains on (nav_learner.study.data.make_view) and a few learner flags.
"""
from __future__ import annotations

from dataclasses import dataclass

from nav_learner.study.config import StudyConfig


@dataclass(frozen=True)
class Arm:
    name: str
    algo: str  # ppo | bc
    view: str  # the dataset view it trains on: all | aug | one
    label: str  # the figures' legend
    what: str  # one line for the report

    @property
    def one_scene(self) -> bool:
        return self.view == "one"


ARMS: dict[str, Arm] = {a.name: a for a in (
    Arm("ppo", "ppo", "all", "PPO", "PPO on the training scenes' train pairs"),
    Arm("bc", "bc", "all", "BC", "BC on the expert's shortest paths of the same train pairs"),
    Arm("bc_aug", "bc", "aug", "augmented BC", "BC on train + train_aug (as many extra pairs per scene)"),
    Arm("ppo_1scene", "ppo", "one", "PPO (1 scene)", "PPO on the first training scene's train pairs only"),
    Arm("bc_1scene", "bc", "one", "BC (1 scene)", "BC on the first training scene's train pairs only"),
    Arm("ppo_maxent", "ppo", "all", "PPO max-ent", "PPO with a stronger maximum-entropy term (the paper's proposal)"),
    Arm("bc_noisy", "bc", "all", "BC noisy demos", "BC on demos with random moves mixed in (the paper's proposal)"),
)}

VIEWS = {"all": (None, False), "aug": (None, True), "one": (1, False)}  # view -> (num_scenes, with train_aug)


def learner_flags(arm: Arm, cfg: StudyConfig) -> list[str]:
    """nav-learner flags (passed through nav-train) for this arm; cfg.learner_flags come last and win."""
    c = cfg.camera
    flags = ["--algo", arm.algo, "--env.camera.width", str(c), "--env.camera.height", str(c),
             "--policy.depth", str(c), str(c), "--policy.hidden", str(cfg.hidden), "--env.max_steps", str(cfg.max_steps),
             "--ppo.rollout_steps", str(cfg.rollout_steps), "--ppo.epochs", str(cfg.ppo_epochs),
             "--ppo.num_minibatches", str(min(2, cfg.envs)), "--ppo.lr", str(cfg.ppo_lr),
             "--ppo.entropy_coef", str(cfg.maxent_entropy_coef if arm.name == "ppo_maxent" else cfg.entropy_coef),
             "--bc.epochs", str(cfg.bc_epochs), "--bc.lr", str(cfg.bc_lr), "--bc.batch_size", str(cfg.bc_batch),
             "--bc.max_grad_norm", "0.5", "--bc.demo_noise", str(cfg.demo_noise if arm.name == "bc_noisy" else 0.0)]
    return flags + list(cfg.learner_flags)


def budget_flags(arm: Arm, cfg: StudyConfig) -> list[str]:
    """nav-train's budget: PPO env steps (cumulative over a resume: the learner restores its counter), BC
    epochs (--bc.epochs above, also cumulative), both under the wall-time cap."""
    steps = ["--steps", str(cfg.ppo_steps)] if arm.algo == "ppo" else []
    every = cfg.ppo_checkpoint_every if arm.algo == "ppo" else cfg.bc_checkpoint_every
    return [*steps, "--minutes", str(cfg.minutes), "--eval-every", str(every)]
