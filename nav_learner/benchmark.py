"""nav-train's built-in default benchmark: what it is, and building its dataset once.

A small procedural apartment and short geodesic pairs, sized so that a 10-minute run on a 2-core CPU
machine visibly learns (held-out success from ~0 to >= 0.5, actions sampled). The dataset is written in
habitat's layout (`<data>/{train,seen_pairs,unseen_pairs}/<split>.json.gz`) by the same code as `nav-dataset
build` (nav_common.data.splits.build_splits): unseen_pairs share no (start, goal) pair with train (not even
within 0.1 m); seen_pairs are training pairs. `benchmark.json` beside it records the definition; a folder
built for another definition is refused rather than silently reused.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

MANIFEST = "benchmark.json"


@dataclass(frozen=True)
class Benchmark:
    scene: str = "proc://train/1?seed=0&size=0.6"  # 3 rooms, ~35 m2 navigable
    max_geodesic: float = 5.0  # m (habitat's generator: 1-30 m; short pairs make a 10-minute CPU task)
    train: int = 500  # training (start, goal) pairs
    seen_pairs: int = 50  # drawn from train
    unseen_pairs: int = 100  # held out: the learning curve's split
    seed: int = 0  # the dataset's seed (the training seed is nav-train --seed)
    # The learner's settings for it (nav-learner flags; nav-train's own flags and the user's win).
    learner: tuple[str, ...] = field(default=(
        "--env.camera.width", "32", "--env.camera.height", "32", "--policy.hidden", "128",
        "--env.max_steps", "150", "--ppo.rollout_steps", "64", "--ppo.epochs", "4",
        "--ppo.num_minibatches", "2", "--ppo.lr", "1e-3", "--ppo.max_grad_norm", "0.5"))
    envs: int = 8  # per worker

    def definition(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("learner"), d.pop("envs")
        return d


DEFAULT = Benchmark()
SPLITS = ("train", "seen_pairs", "unseen_pairs")


def ensure_dataset(data: str | Path, bench: Benchmark = DEFAULT, log=print) -> Path:
    """Build the benchmark's episodes into `data` unless they are already there; returns `data`."""
    # imported here: nav-train --help reads DEFAULT only, and these pull in numpy/scipy/trimesh (seconds)
    from nav_common.data.dataset import split_path, write_split  # lazy: nav-train's --help imports DEFAULT from here
    from nav_common.data.splits import SplitSizes, build_splits
    from nav_common.sim.episode import EpisodeRules
    from nav_common.sim.procgen import SceneSet

    data = Path(data)
    manifest = data / MANIFEST
    if manifest.exists():
        got = json.loads(manifest.read_text())
        if got != bench.definition():
            raise ValueError(f"--data {data} holds another benchmark ({manifest}); pass an empty --data folder")
        if all(split_path(data, s).exists() for s in SPLITS):
            return data
    log(f"building the benchmark dataset in {data} ({bench.train} train, {bench.unseen_pairs} held-out pairs "
        f"in {bench.scene}, geodesic 1-{bench.max_geodesic:g} m)")
    sizes = SplitSizes(train=bench.train, seen_pairs=bench.seen_pairs, unseen_pairs=bench.unseen_pairs,
                       train_aug=0, unseen_scenes=0, num_train_scenes=1, num_val_scenes=0)
    splits = build_splits(SceneSet("navtrain", (bench.scene,), ()), sizes, bench.seed,
                          EpisodeRules(max_geodesic=bench.max_geodesic))
    for s in SPLITS:
        write_split(data, s, splits[s])
    manifest.write_text(json.dumps(bench.definition(), indent=2, sort_keys=True) + "\n")
    return data
