"""The study's arms: what each trains on and the nav-learner flags that make it differ from the others.

Every arm trains through nav-train (learner + actor workers + nav-eval), so the only differences are the view of
the dataset it trains on (nav_learner.study.data.make_view) and a few learner flags.
"""
from __future__ import annotations

from dataclasses import dataclass

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only: config checks arm names against ARMS (no import circle)
    from nav_learner.study.config import StudyConfig


@dataclass(frozen=True)
class Arm:
    name: str
    algo: str  # ppo | bc
    view: str  # the dataset view it trains on: all | aug | one
    label: str  # the figures' legend
    what: str  # one line for the report
    budget_scale: float = 1.0  # x the algorithm's budget (and cap): the scene ablation's equal-experience arms
    # the scene ablation's arms are read where their experience equals this arm's (x their budget factor), as
    # reached: the plateau test extends each arm on its own, so equal first budgets alone do not keep them equal
    matches: str = ""


ARMS: dict[str, Arm] = {a.name: a for a in (
    Arm("ppo", "ppo", "all", "PPO", "PPO on the training scenes' train pairs"),
    Arm("bc", "bc", "all", "BC", "BC on the expert's shortest paths of the same train pairs"),
    Arm("bc_aug", "bc", "aug", "augmented BC", "BC on train + train_aug (as many extra pairs per scene)"),
    Arm("ppo_1scene", "ppo", "one", "PPO (1 scene)", "PPO on the first training scene only, PPO's env steps "
        "(equal total experience)", matches="ppo"),
    Arm("bc_1scene", "bc", "one", "BC (1 scene)", "BC on the first training scene only, BC's epochs (equal "
        "per-scene experience)", matches="bc"),
    Arm("ppo_1scene_ps", "ppo", "one", "PPO (1 scene, 1/N steps)", "PPO on the first training scene, 1/N of the env "
        "steps (equal per-scene experience)", budget_scale=-1.0, matches="ppo"),
    Arm("bc_1scene_tot", "bc", "one", "BC (1 scene, N x epochs)", "BC on the first training scene, N x the epochs "
        "(equal total gradient steps)", budget_scale=-2.0, matches="bc"),
    Arm("ppo_maxent", "ppo", "all", "PPO max-ent", "PPO with a stronger maximum-entropy term (the paper's proposal)"),
    Arm("bc_noisy", "bc", "all", "BC noisy demos", "BC on demos with random moves mixed in (the paper's proposal)"),
    Arm("ppo_mc", "ppo", "all", "PPO lambda 1", "PPO with GAE lambda 1 (Monte-Carlo returns, no bootstrapped TD)"),
    Arm("ppo_absgoal", "ppo", "all", "PPO start-frame goal", "PPO with the goal in the episode's start frame, not "
        "updated as it moves (the paper's absolute goal: -40 % SR in one room)"),
    Arm("ppo_nodist", "ppo", "all", "PPO no distance reward", "PPO without the distance-change reward (the paper: "
        "fails completely)"),
    Arm("bc_hindsight", "bc", "all", "BC hindsight", "BC on noisy demos (noise hindsight_noise) relabelled with "
        "hindsight goals: does supervised learning on sub-optimal fragments stitch as PPO does?"),
)}
ENV_FLAGS = {"ppo_absgoal": ["--env.goal_frame", "start"], "ppo_nodist": ["--env.distance_reward", "0"]}


def scale(arm: Arm, cfg: StudyConfig) -> float:
    """The arm's budget factor: N = num_train_scenes for the scene ablation's equal-experience arms."""
    return {-1.0: 1.0 / cfg.num_train_scenes, -2.0: float(cfg.num_train_scenes)}.get(arm.budget_scale,
                                                                                      arm.budget_scale)


def matched_point(arm: Arm, cfg: StudyConfig, ref_reached: dict) -> float | None:
    """Where (env steps for PPO, epochs for BC) the arm's experience equals what its `matches` arm reached."""
    got = ref_reached.get("env_steps" if arm.algo == "ppo" else "epochs")
    return None if not arm.matches or got is None else float(got) * scale(arm, cfg)


def first_budget(arm: Arm, cfg: StudyConfig) -> int:
    """PPO env steps or BC epochs of the arm's first training stretch."""
    base = cfg.ppo_steps if arm.algo == "ppo" else cfg.bc_epochs
    return max(1, round(base * scale(arm, cfg)))


def cap_budget(arm: Arm, cfg: StudyConfig) -> int:
    return max(first_budget(arm, cfg), round(first_budget(arm, cfg) * cfg.cap_factor))


def extension(arm: Arm, cfg: StudyConfig) -> int:
    return max(1, round(first_budget(arm, cfg) * cfg.extend_factor))

VIEWS = {"all": (None, False), "aug": (None, True), "one": (1, False)}  # view -> (num_scenes, with train_aug)


def learner_flags(arm: Arm, cfg: StudyConfig) -> list[str]:
    """nav-learner flags (passed through nav-train) for this arm; cfg.learner_flags come last and win. The budget
    (--bc.epochs, --steps) is budget_flags'."""
    c = cfg.camera
    flags = ["--algo", arm.algo, "--env.camera.width", str(c), "--env.camera.height", str(c),
             "--policy.hidden", str(cfg.hidden), "--env.max_steps", str(cfg.max_steps),
             "--ppo.rollout_steps", str(cfg.rollout_steps), "--ppo.epochs", str(cfg.ppo_epochs),
             "--ppo.num_minibatches", str(min(2, cfg.envs)), "--ppo.lr", str(cfg.ppo_lr),
             "--ppo.entropy_coef", str(cfg.maxent_entropy_coef if arm.name == "ppo_maxent" else cfg.entropy_coef),
             "--bc.lr", str(cfg.bc_lr), "--bc.batch_size", str(cfg.bc_batch),
             "--bc.max_grad_norm", "0.5", "--bc.demo_noise", str(_demo_noise(arm, cfg)),
             "--ppo.gae_lambda", str(1.0 if arm.name == "ppo_mc" else cfg.ppo_gae_lambda), *ENV_FLAGS.get(arm.name, [])]
    if arm.name == "bc_hindsight":
        flags.append("--bc.hindsight")  # a bool flag takes no value (--bc.hindsight / --no-bc.hindsight)
    return flags + list(cfg.learner_flags)


def _demo_noise(arm: Arm, cfg: StudyConfig) -> float:
    return {"bc_noisy": cfg.demo_noise, "bc_hindsight": cfg.hindsight_noise}.get(arm.name, 0.0)


def budget_flags(arm: Arm, cfg: StudyConfig, budget: int) -> list[str]:
    """nav-train's budget: PPO env steps (cumulative over a resume: the learner restores its counter) or BC
    epochs (cumulative too; after learner_flags' --bc.epochs, so it wins), under the wall-time cap."""
    steps = ["--steps", str(budget)] if arm.algo == "ppo" else ["--bc.epochs", str(budget)]
    every = cfg.ppo_checkpoint_every if arm.algo == "ppo" else cfg.bc_checkpoint_every
    every = max(1, round(every * scale(arm, cfg)))  # as many evaluations per first budget as the full arms get
    return [*steps, "--minutes", str(cfg.minutes), "--checkpoint-every", str(every)]
