"""Training episodes: (start, goal) pairs drawn by habitat's rules, and the uniform draw the paper trains on."""
from __future__ import annotations

from typing import Callable

import numpy as np

from nav_common.data.splits import PairIndex, distinct_episodes
from nav_common.sim.episode import Episode, EpisodeRules
from nav_common.sim.geodesic import FieldCache
from nav_common.sim.scenes import SceneLibrary


def sample_episodes(scenes: SceneLibrary, scene_ids: list[str], n_per_scene: int, seed: int,
                    rules: EpisodeRules = EpisodeRules(), prefix: str = "ep",
                    avoid: PairIndex | None = None) -> list[Episode]:
    """n_per_scene (s0, g) pairs per scene by habitat's rules, reproducible from `seed`, no two the same pair
    (starts and goals both within 0.1 m, nav_common.data.splits' rule) nor a pair already in `avoid`; the
    accepted pairs are added to `avoid`, so a later call with it draws pairs disjoint from these."""
    index = avoid if avoid is not None else PairIndex()
    out = []
    for k, sid in enumerate(scene_ids):
        rng = np.random.default_rng([seed, k])
        grid, cache = scenes.get(sid).grid, FieldCache(64 << 20)
        out += distinct_episodes(grid, sid, n_per_scene, rng, rules, index, cache,
                                 ids=lambda i, k=k: f"{prefix}-{k}-{i}")
    return out


def uniform_source(episodes: list[Episode], rng: np.random.Generator) -> Callable[[int], Episode]:
    """The paper's training distribution: every new episode is a uniform draw from the training pairs."""
    if not episodes:
        raise ValueError("no training episodes")
    return lambda b: episodes[int(rng.integers(len(episodes)))]
