"""Evaluation: every episode of a list exactly once, habitat's metrics, actions sampled by default (the paper).

Used by the single-process trainer, and by the evaluator service; it needs the simulator and the policy only.
"""
from __future__ import annotations

import numpy as np
import torch

from nav_common.agent.policy import Policy
from nav_common.agent.rollout import obs_to_torch
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode
from nav_common.sim.metrics import summarize
from nav_common.sim.scenes import SceneLibrary


@torch.no_grad()
def evaluate(policy: Policy, episodes: list[Episode], scenes: SceneLibrary, env_cfg: EnvConfig,
             deterministic: bool = False, seed: int = 0, num_envs: int = 8,
             return_episodes: bool = False):
    """Run every episode of `episodes` exactly once (envs go idle when the list is used up) and summarise
    (habitat metrics: success, spl, soft_spl, ...). Actions are sampled unless `deterministic`.
    With return_episodes, returns (summary, per-episode metrics in completion order)."""
    if not episodes:
        raise ValueError("evaluate: no episodes")
    queue = iter(list(episodes))
    n = min(num_envs, len(episodes))
    env = PointNavBatchEnv(env_cfg, n, lambda b: next(queue, None), scenes)
    obs = env.reset()
    gen = torch.Generator().manual_seed(seed)
    hidden, masks = policy.initial_hidden(n), torch.zeros(n)
    prev_actions = torch.zeros(n, dtype=torch.int64)
    results = []
    while env.active.any():
        actions, _, _, hidden = policy.act(obs_to_torch(obs), prev_actions, masks, hidden,
                                           deterministic=deterministic, generator=gen)
        obs, _, terminated, truncated, infos = env.step(actions.numpy())
        done = terminated | truncated
        results += [infos[b]["metrics"] for b in np.flatnonzero(done)]
        done_t = torch.from_numpy(done)
        masks = (~done_t).float()
        prev_actions = torch.where(done_t, torch.zeros_like(actions), actions)
    summary = summarize(results)
    return (summary, results) if return_episodes else summary
