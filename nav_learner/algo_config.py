"""PPO's and BC's settings, without torch: command lines build --help from them at once (nav_learner.ppo and
nav_learner.bc use and re-export them).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PPOConfig:
    rollout_steps: int = 128  # T, steps per env per update (used by the actors)
    epochs: int = 2
    num_minibatches: int = 2  # split over envs; clamped to the number of envs present
    clip: float = 0.2  # policy ratio clip and value clip
    lr: float = 2.5e-4
    adam_eps: float = 1e-5
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 0.2
    gamma: float = 0.99
    gae_lambda: float = 0.95  # the paper writes Monte-Carlo returns: set 1.0 for that
    clipped_value_loss: bool = True
    # DD-PPO's value (habitat-lab ddppo_pointnav.yaml use_normalized_advantage: False). When on, the mean/std
    # are taken over all valid steps of the batch, once per update, as habitat's PPO.get_advantages does.
    normalize_advantages: bool = False
    # True: a time-limit cut bootstraps with V(final obs) (the sound target). False: the cut is a terminal,
    # habitat-lab's behaviour (its env sets episode_over at max_episode_steps and the mask zeroes V(next)).
    bootstrap_truncation: bool = True


@dataclass
class BCConfig:
    lr: float = 2.5e-4
    adam_eps: float = 1e-5
    epochs: int = 10  # passes over the fixed set of expert trajectories
    batch_size: int = 16  # trajectories per gradient step
    max_grad_norm: float = 0.2
    demo_noise: float = 0.0  # service BC: share of demo steps replaced by a random move (sub-optimal demos)
