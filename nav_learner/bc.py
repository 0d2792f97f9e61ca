"""Behavior cloning on whole expert trajectories with the recurrent policy (no critic).

The paper's objective: maximise sum_t log pi(a*_t | h*_{0:t}, g) where the history h*_{0:t} = (o*_{0:t},
a*_{0:t-1}) is the EXPERT's, i.e. teacher forcing: the previous-action input at step t is the expert action
a*_{t-1}, and the RNN runs from a zero state over the whole trajectory (no truncated context), exactly as the
policy will run at evaluation from an episode start.

A trajectory is dict(obs={key: array [L, ...]}, actions=array [L]): obs_t is what the agent saw before expert
action a*_t (the final STOP included; the observation after STOP is not). Trajectories of different lengths are
right-padded to [Tmax, N, ...]; `valid` masks the padding out of every mean.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn

from nav_learner.algo_config import BCConfig  # its home before; importers still find it here


@dataclass
class BCBatch:
    obs: dict[str, torch.Tensor]  # [Tmax, N, ...], zero-padded
    actions: torch.Tensor  # int64 [Tmax, N] expert actions (0 on padding)
    prev_actions: torch.Tensor  # int64 [Tmax, N]: a*_{t-1}, 0 at t = 0 (masked to the start index anyway)
    masks: torch.Tensor  # float [Tmax, N]: 0 at t = 0 (episode start), 1 after
    valid: torch.Tensor  # bool [Tmax, N]: t < length
    lengths: torch.Tensor  # int64 [N]

    def to(self, device) -> "BCBatch":
        return BCBatch({k: v.to(device) for k, v in self.obs.items()}, self.actions.to(device),
                       self.prev_actions.to(device), self.masks.to(device), self.valid.to(device),
                       self.lengths.to(device))


def padded_batch(obs: dict[str, np.ndarray], actions: np.ndarray, lengths: np.ndarray) -> BCBatch:
    """A BCBatch from already padded time-major arrays: obs {key: [T, N, ...]}, actions [T, N], lengths [N]."""
    lengths = np.asarray(lengths, np.int64)
    T = actions.shape[0]
    prev_actions = np.zeros_like(actions)
    prev_actions[1:] = actions[:-1]  # teacher forcing: the expert's previous action
    masks = np.ones(actions.shape, dtype=np.float32)
    masks[0] = 0.0
    valid = np.arange(T)[:, None] < lengths[None, :]
    return BCBatch({k: torch.from_numpy(v) for k, v in obs.items()}, torch.from_numpy(actions),
                   torch.from_numpy(prev_actions), torch.from_numpy(masks), torch.from_numpy(valid),
                   torch.from_numpy(lengths))


def pad_trajectories(trajectories: list[dict]) -> BCBatch:
    """Stack trajectories of lengths L_i into a right-padded time-major batch [max L_i, N, ...]."""
    if not trajectories:
        raise ValueError("pad_trajectories: empty list")
    lengths = np.array([len(tr["actions"]) for tr in trajectories], dtype=np.int64)
    if (lengths == 0).any():
        raise ValueError("pad_trajectories: a trajectory has no steps")
    T, N = int(lengths.max()), len(trajectories)
    obs = {}
    for key in trajectories[0]["obs"]:
        first = np.asarray(trajectories[0]["obs"][key])
        buf = np.zeros((T, N) + first.shape[1:], dtype=first.dtype)
        for n, tr in enumerate(trajectories):
            x = np.asarray(tr["obs"][key])
            if x.shape[0] != lengths[n]:
                raise ValueError(f"pad_trajectories: obs[{key!r}] of trajectory {n} has {x.shape[0]} steps, "
                                 f"actions have {lengths[n]}")
            buf[: lengths[n], n] = x
        obs[key] = buf
    actions = np.zeros((T, N), dtype=np.int64)
    for n, tr in enumerate(trajectories):
        actions[: lengths[n], n] = np.asarray(tr["actions"])
    return padded_batch(obs, actions, lengths)


def iterate_minibatches(trajectories, batch_size: int, rng: np.random.Generator):
    """One epoch: yields padded BCBatches of `batch_size` trajectories in a fresh random order each call.
    `trajectories` is a list of {"obs", "actions"} dicts, or an on-demand source with
    `padded(indices) -> (obs [T, N, ...], actions [T, N], lengths [N])` (nav_common.data.demos.DemoObservations:
    it renders a whole minibatch at once, so the observations of the whole set are never all in memory)."""
    order = rng.permutation(len(trajectories))
    padded = getattr(trajectories, "padded", None)
    for s in range(0, len(order), batch_size):
        idx = order[s: s + batch_size]
        yield padded_batch(*padded(idx)) if padded is not None else pad_trajectories([trajectories[i] for i in idx])


def bc_loss(policy: nn.Module, batch: BCBatch):
    """Masked cross-entropy of the expert action given the full expert history, from a zero RNN state.
    Returns (loss, metrics) with loss averaged over all valid steps of the batch."""
    N = batch.actions.shape[1]
    hidden = policy.initial_hidden(N, device=batch.actions.device)
    logits, _, _ = policy(batch.obs, batch.prev_actions, batch.masks, hidden)
    logp_all = torch.log_softmax(logits, dim=-1)
    nll = -logp_all.gather(-1, batch.actions.unsqueeze(-1)).squeeze(-1)
    valid = batch.valid
    n = valid.sum().clamp(min=1)
    loss = torch.where(valid, nll, torch.zeros_like(nll)).sum() / n
    with torch.no_grad():
        correct = (logits.argmax(-1) == batch.actions) & valid
        entropy = -(logp_all.exp() * logp_all).sum(-1)
        metrics = {
            "loss": loss.detach(),
            "accuracy": correct.sum() / n,
            "entropy": torch.where(valid, entropy, torch.zeros_like(entropy)).sum() / n,
        }
    return loss, metrics


def bc_update(policy: nn.Module, optimizer: torch.optim.Optimizer, batch: BCBatch, cfg: BCConfig) -> dict[str, float]:
    """One gradient step on one padded batch (moved to the policy's device); metrics are measured before the
    step."""
    p = next(policy.parameters())
    loss, m = bc_loss(policy, batch.to(p.device) if batch.actions.device != p.device else batch)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    m["grad_norm"] = nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
    optimizer.step()
    return {k: float(v) for k, v in m.items()}
