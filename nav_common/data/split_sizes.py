"""The paper's split names and sizes (nav_common.data.splits builds them; it re-exports these), importable
without numpy or the simulator: command lines build --help from them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

SPLITS = ("train", "seen_pairs", "unseen_pairs", "train_aug", "unseen_scenes")
DISJOINT = ("train", "unseen_pairs", "train_aug")  # seen_pairs is a subset of train, unseen_scenes other scenes
PAIR_TOL = 0.1  # m


@dataclass(frozen=True)
class SplitSizes:
    train: int = 2000  # per training scene
    seen_pairs: int = 200  # per training scene, drawn from its train pairs
    unseen_pairs: int = 200  # per training scene
    train_aug: int = 2000  # per training scene
    unseen_scenes: int = 994  # in total over the validation scenes (the paper: 994 over 14)
    num_train_scenes: int = 4  # the paper's main setting; its ablation uses 1
    num_val_scenes: int | None = None  # None: all validation scenes of the scene set

    def validate(self) -> "SplitSizes":
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None and v < 0:
                raise ValueError(f"split size {f.name} must be >= 0, got {v}")
        if self.seen_pairs > self.train:
            raise ValueError(f"seen_pairs ({self.seen_pairs}) are drawn from train ({self.train}): it cannot be larger")
        return self


PRESETS = {"paper": SplitSizes(),
           "small": SplitSizes(train=40, seen_pairs=10, unseen_pairs=10, train_aug=40, unseen_scenes=20,
                               num_train_scenes=2, num_val_scenes=2)}
