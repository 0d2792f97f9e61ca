"""The seeded initial policy of a run (the initial weights are part of the seeded run)."""
from __future__ import annotations

from dataclasses import replace

import torch

from nav_common.agent.device import prepare
from nav_common.agent.policy import Policy
from nav_common.heap import retain_freed_memory
from nav_learner.train_config import TrainConfig


def make_policy(cfg: TrainConfig, critic: bool) -> Policy:
    torch.manual_seed(cfg.seed)  # the initial weights are part of the seeded run
    # --device / --compile: initialised on the CPU (the same weights on any device), then moved.
    return prepare(Policy(replace(cfg.policy, critic=critic)), cfg.device, cfg.compile)


def process_settings(cfg: TrainConfig) -> None:
    """The training process's own settings, before any tensor: torch threads, and the heap kept (retain_heap)."""
    torch.set_num_threads(cfg.torch_threads)
    if cfg.retain_heap:
        retain_freed_memory()
