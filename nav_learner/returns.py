"""Generalized advantage estimation with explicit terminal / time-limit / rollout-end bootstrapping.

Index convention (all [T, N], step t of env n): the agent saw obs_t, had value values[t] = V(obs_t), took an
action and got rewards[t]. dones[t] / truncated[t] say the episode ended AFTER step t, so step t+1 in the
rollout (if any) is the first step of a new episode.

What V(next) is for the TD error delta_t = r_t + gamma * V(next) - V(obs_t):

    true terminal  (dones & ~truncated)  -> 0
    time-limit cut (truncated)           -> next_values_for_truncation[t] = V(final obs of the cut episode),
                                            or 0 when None: habitat-lab's behaviour, a cut is a terminal
                                            (PPOConfig.bootstrap_truncation picks between the two)
    last valid step of the rollout       -> bootstrap_value[n] = V(obs after the last step)
    otherwise                            -> values[t + 1]

and the GAE recursion A_t = delta_t + gamma * lam * A_{t+1} is cut at every episode end and at the rollout
end. `dones` may or may not include the truncated steps: truncation wins either way. lam = 1 gives the Monte-Carlo
return (bootstrapped at cuts), lam = 0 the one-step TD target.

`valid` (optional bool [T, N]) marks padded steps of envs that delivered fewer than T steps (straggler
preemption): each column must be a prefix of True then False. The last valid step bootstraps from
bootstrap_value and padded steps get advantage 0 and return 0.
"""
from __future__ import annotations

import torch


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, truncated: torch.Tensor,
        bootstrap_value: torch.Tensor, next_values_for_truncation: torch.Tensor | None = None,
        gamma: float = 0.99, lam: float = 0.95, valid: torch.Tensor | None = None):
    """Returns (advantages [T,N], returns [T,N]) with returns = advantages + values (0 at padded steps)."""
    T, N = rewards.shape
    rewards, values = rewards.float(), values.float()
    dones, truncated = dones.bool(), truncated.bool()
    bootstrap_value = bootstrap_value.float()
    if valid is None:
        valid = torch.ones(T, N, dtype=torch.bool, device=rewards.device)
    else:
        valid = valid.bool()
        if (valid[1:] & ~valid[:-1]).any():
            raise ValueError("gae: `valid` must be a prefix (True... then False...) in every env column")
    if next_values_for_truncation is None:
        next_values_for_truncation = torch.zeros_like(values)
    next_values_for_truncation = next_values_for_truncation.float()

    # A step is the last of the rollout for its env if the next one is padded (or absent).
    next_valid = torch.cat([valid[1:], torch.zeros(1, N, dtype=torch.bool, device=valid.device)], dim=0)
    next_values = torch.cat([values[1:], bootstrap_value.view(1, N)], dim=0)
    next_values = torch.where(next_valid, next_values, bootstrap_value.view(1, N))
    next_values = torch.where(dones & ~truncated, torch.zeros_like(next_values), next_values)
    next_values = torch.where(truncated, next_values_for_truncation, next_values)
    # The recursion continues into t+1 only inside one episode and inside the valid rollout.
    carry = (next_valid & ~dones & ~truncated).float()

    deltas = rewards + gamma * next_values - values
    advantages = torch.zeros_like(values)
    last = torch.zeros(N, device=values.device)
    for t in reversed(range(T)):
        last = deltas[t] + gamma * lam * carry[t] * last
        last = torch.where(valid[t], last, torch.zeros_like(last))
        advantages[t] = last
    returns = torch.where(valid, advantages + values, torch.zeros_like(values))
    return advantages, returns
