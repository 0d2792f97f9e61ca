"""What the service's learners do around each PPO update: the annealed learning rate, and the NaN guard.

anneal: the lr decays linearly to 0 over the run's budget counted the way the budget is given: env steps of ALL
workers (--total_env_steps; the service's env_steps sums every chunk's valid steps), else updates. The old rule
divided updates by cfg.updates(), which assumes one worker's envs: with W workers the lr ended near
(1 - 1/W) lr0 when the env-step budget stopped the run.

NaN guard: an update whose loss or resulting weights are not finite is undone (weights and optimizer state as
before it) and counted; `limit` in a row stop the run with one line (diverged: lower the lr).
"""
from __future__ import annotations

import copy
import math

import torch


def annealed_lr(lr0: float, update: int, env_steps: int, num_updates: int, total_env_steps: int) -> float:
    frac = env_steps / total_env_steps if total_env_steps > 0 else update / max(num_updates, 1)
    return lr0 * max(0.0, 1.0 - frac)


class NanGuard:
    def __init__(self, limit: int = 3):
        self.limit, self.skipped, self.in_a_row = limit, 0, 0

    @staticmethod
    def snapshot(policy: torch.nn.Module, optimizer: torch.optim.Optimizer) -> tuple[dict, dict]:
        return ({k: v.detach().clone() for k, v in policy.state_dict().items()},
                copy.deepcopy(optimizer.state_dict()))

    def check(self, metrics: dict, policy: torch.nn.Module, optimizer: torch.optim.Optimizer,
              saved: tuple[dict, dict]) -> bool:
        """True: the update stands. False: it was undone (non-finite loss, gradient or weights) and counted."""
        keys = ("policy_loss", "value_loss", "entropy", "grad_norm")
        ok = all(math.isfinite(float(metrics.get(k, 0.0))) for k in keys) and all(
            bool(torch.isfinite(p).all()) for p in policy.parameters())
        if ok:
            self.in_a_row = 0
            return True
        policy.load_state_dict(saved[0])
        optimizer.load_state_dict(saved[1])
        self.skipped += 1
        self.in_a_row += 1
        return False

    def exhausted(self) -> bool:
        return self.limit > 0 and self.in_a_row >= self.limit
