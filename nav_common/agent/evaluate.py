"""Evaluation: every episode of a list exactly once, habitat's metrics, actions sampled by default (the paper).

Used by the single-process trainer and by the evaluator service (nav_common/evaluation); it needs the simulator
and something that acts: a Policy (PolicyActor) or the shortest-path expert (ExpertActor).

Reproducibility: episode i's actions are sampled from its own generator seeded by (seed, i), so an episode's
samples do not depend on which env row, batch or worker process ran it. The probabilities they are drawn from can
still differ in the last float bit with the batch an episode shares (a conv over 8 frames is not bitwise the conv
over 3), so the evaluator runs fixed chunks of episodes (see nav_common/evaluation/runner.py) to be exactly
reproducible whatever its worker count.
"""
from __future__ import annotations

import numpy as np
import torch

from nav_common.agent.policy import Policy
from nav_common.agent.rollout import obs_to_torch
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode
from nav_common.sim.expert import expert_action
from nav_common.sim.metrics import summarize
from nav_common.sim.scenes import SceneLibrary


def episode_seed(seed: int, index: int) -> int:
    """The sampling seed of episode `index` in an evaluation seeded by `seed` (SeedSequence mixes both)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, np.uint64)[0])


class PolicyActor:
    """Acts with a Policy: the recurrent state, masks and previous actions of N rows, one generator per episode."""

    def __init__(self, policy: Policy, deterministic: bool = False, seed: int = 0):
        self.policy, self.deterministic, self.seed = policy, deterministic, seed

    def reset(self, n: int) -> None:
        self.hidden = self.policy.initial_hidden(n)  # on the policy's device: every tensor below follows it
        self.dev = self.hidden.device
        self.masks, self.prev = torch.zeros(n, device=self.dev), torch.zeros(n, dtype=torch.int64, device=self.dev)
        self.gens = [torch.Generator() for _ in range(n)]

    def begin(self, b: int, index: int) -> None:
        self.gens[b].manual_seed(episode_seed(self.seed, index))

    @torch.no_grad()
    def act(self, obs: dict, env: PointNavBatchEnv) -> np.ndarray:
        o = {k: v.unsqueeze(0) for k, v in obs_to_torch(obs, self.dev).items()}
        logits, _, self.hidden = self.policy(o, self.prev.unsqueeze(0), self.masks.unsqueeze(0), self.hidden)
        logits = logits[0].float()
        if self.deterministic:
            return logits.argmax(-1).cpu().numpy()
        probs = torch.softmax(logits, -1).cpu()  # the per-episode generators are CPU ones
        actions = np.zeros(len(probs), np.int64)
        for b in np.flatnonzero(env.active):  # idle rows draw nothing
            actions[b] = int(torch.multinomial(probs[b], 1, generator=self.gens[b]))
        return actions

    def end_step(self, actions: np.ndarray, done: np.ndarray) -> None:
        done_t = torch.from_numpy(done).to(self.dev)
        a = torch.from_numpy(actions).to(self.dev)
        self.masks = (~done_t).float()
        self.prev = torch.where(done_t, torch.zeros_like(a), a)


class ExpertActor:
    """The shortest-path expert behind the same interface (its metrics check the evaluation path itself)."""

    def reset(self, n: int) -> None:
        pass

    def begin(self, b: int, index: int) -> None:
        pass

    def act(self, obs: dict, env: PointNavBatchEnv) -> np.ndarray:
        return np.array([expert_action(env.navgrid(b), env.goal_field(b), env.pos[b], float(env.yaw[b]), env.cfg)
                         if env.active[b] else 0 for b in range(env.num_envs)], np.int64)

    def end_step(self, actions: np.ndarray, done: np.ndarray) -> None:
        pass


def run_episodes(actor, episodes: list[Episode], scenes: SceneLibrary, env_cfg: EnvConfig, num_envs: int = 8,
                 indices: list[int] | None = None, record: set[int] = frozenset(), fields=None) -> list[dict]:
    """Run every episode exactly once (rows refill from the list and go idle when it is used up); returns one
    metrics row per episode, in episode order, with "index" = its entry of `indices` (default 0..n-1).
    Rows of the indices in `record` also get "path": the agent's positions, start first. `fields`: a dataset's
    goal-field store (nav_common.data.fields.open_field_store), so no fast marching runs per episode."""
    if not episodes:
        raise ValueError("evaluate: no episodes")
    indices = list(range(len(episodes))) if indices is None else list(indices)
    order = iter(range(len(episodes)))
    n = min(num_envs, len(episodes))
    current = [-1] * n  # position in `episodes` of the episode each row is running
    paths: dict[int, list] = {}

    def source(b: int):
        if current[b] >= 0 and current[b] in paths:  # called on episode end, before the row moves on
            paths[current[b]].append(env.pos[b].tolist())
        k = next(order, None)
        current[b] = -1 if k is None else k
        if k is not None:
            actor.begin(b, indices[k])
            if indices[k] in record:
                paths[k] = []
        return None if k is None else episodes[k]

    env = PointNavBatchEnv(env_cfg, n, source, scenes, fields=fields)
    actor.reset(n)
    obs = env.reset()
    rows: dict[int, dict] = {}
    while env.active.any():
        for b in np.flatnonzero(env.active):
            if current[b] in paths:
                paths[current[b]].append(env.pos[b].tolist())
        running = list(current)
        actions = actor.act(obs, env)
        obs, _, terminated, truncated, infos = env.step(actions)
        done = terminated | truncated
        for b in np.flatnonzero(done):
            k = running[b]
            rows[k] = {"index": indices[k], **infos[b]["metrics"]}
            if k in paths:
                rows[k]["path"] = _dedup(paths.pop(k))
        actor.end_step(np.asarray(actions, np.int64), done)
    return [rows[k] for k in range(len(episodes))]


def _dedup(path: list) -> list:
    """Drop consecutive repeats (turns and the final STOP do not move the agent)."""
    return [p for i, p in enumerate(path) if i == 0 or p != path[i - 1]]


def evaluate(policy: Policy, episodes: list[Episode], scenes: SceneLibrary, env_cfg: EnvConfig,
             deterministic: bool = False, seed: int = 0, num_envs: int = 8,
             return_episodes: bool = False, fields=None, device: torch.device | str | None = None):
    """Run every episode of `episodes` exactly once and summarise (habitat metrics: success, spl, soft_spl, ...).
    Actions are sampled unless `deterministic`. With return_episodes, returns (summary, per-episode metrics
    in episode order). `device`: move the policy there first (default: where it is)."""
    if device is not None:
        policy = policy.to(device)
    rows = run_episodes(PolicyActor(policy, deterministic, seed), episodes, scenes, env_cfg, num_envs, fields=fields)
    summary = summarize(rows)
    return (summary, rows) if return_episodes else summary
