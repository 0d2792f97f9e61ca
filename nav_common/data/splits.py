"""The paper's episode splits for a scene set, and the checks a built dataset must pass.

Per training scene: `train` pairs, `seen_pairs` drawn from them (the seen-pairs eval set), `unseen_pairs` and
`train_aug` (augmented BC), all pairwise disjoint; `unseen_scenes` spread over the validation scenes.
A pair is directional, (scene, start, goal): (s, g) and (g, s) are two tasks. Two pairs are the same when both
their starts and their goals lie within 0.1 m, so an "unseen" pair can never be a jittered copy of a seen one.

Every (scene, split) draws from its own child SeedSequence of (seed, crc32(scene id), split), so changing one
size, adding scenes or building with fewer scenes does not shift the episodes of another (scene, split): the
1-scene ablation's episodes are exactly the first scene's episodes of the 4-scene build. (The one coupling: a
later split of a scene skips candidates that near-duplicate an earlier split's pairs; train is drawn first and
never depends on the others.) Episodes follow habitat's generator: one episode per sampled goal, so ~25-40 ms
of fast marching each; with workers > 1 whole scenes are built in parallel processes, with identical output.
With `fields_dir`, each episode's goal field (the one its geodesic was measured on) is also kept, as a GoalField,
in the dataset's field store (nav_common.data.fields): the env then runs no fast marching on these goals.
"""
from __future__ import annotations

import dataclasses
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Callable

import numpy as np

from nav_common.data.dataset import round_episode
from nav_common.sim.episode import Episode, EpisodeRules, sample_episode
from nav_common.errors import EpisodeError, SceneError
from nav_common.sim.geodesic import DistanceField, FieldCache, GoalField
from nav_common.sim.navgrid import SNAP_TOLERANCE

# the split names and sizes live apart so --help builds without numpy, scipy or the simulator
from nav_common.data.split_sizes import DISJOINT, PAIR_TOL, PRESETS, SPLITS, SplitSizes  # noqa: E402,F401
from nav_common.data.fields import SceneFieldWriter
from nav_common.sim.scenes import load_scene


def spread(total: int, n: int) -> list[int]:
    """total split over n scenes as evenly as possible (994 over 14 -> 71 each), extras to the first scenes."""
    return [total // n + (k < total % n) for k in range(n)] if n else []


def split_rng(seed: int, scene_id: str, split: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(scene_id.encode()), SPLITS.index(split)]))


class PairIndex:
    """Near-duplicate lookup of (scene, start, goal) pairs: a 0.1 m hash of starts, exact test on neighbours."""

    def __init__(self, tol: float = PAIR_TOL):
        self.tol = tol
        self._cells: dict[tuple, list[tuple[np.ndarray, np.ndarray, object]]] = {}

    def _key(self, scene: str, p) -> tuple:
        return scene, int(np.floor(p[0] / self.tol)), int(np.floor(p[2] / self.tol))

    def find(self, scene: str, start, goal):
        """The tag of a stored pair within tol at both ends, else None."""
        s, g = np.asarray(start, np.float64), np.asarray(goal, np.float64)
        _, ci, cj = self._key(scene, s)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                for s2, g2, tag in self._cells.get((scene, ci + di, cj + dj), ()):
                    if np.linalg.norm(s - s2) <= self.tol and np.linalg.norm(g - g2) <= self.tol:
                        return tag
        return None

    def add(self, scene: str, start, goal, tag=True) -> None:
        s = np.asarray(start, np.float64)
        self._cells.setdefault(self._key(scene, s), []).append((s, np.asarray(goal, np.float64), tag))


class _LastField:
    """A FieldCache stand-in for sample_episode that computes every field afresh (goals never repeat) and
    remembers the last one: the field of the goal the accepted episode was measured on."""

    last = None

    def get(self, key, grid, goal):
        self.last = DistanceField(grid, goal)
        return self.last


def distinct_episodes(grid, scene_id: str, n: int, rng, rules: EpisodeRules, index: PairIndex, cache,
                      ids: Callable[[int], str] | None = None, transform: Callable[[Episode], Episode] | None = None):
    """Yield n episodes by habitat's rules, no two the same pair nor one already in `index` (0.1 m at both ends);
    each accepted pair is added to `index`. `transform` (e.g. rounding as stored) applies before the check."""
    rejected = k = 0
    while k < n:
        ep = sample_episode(grid, scene_id, rng, ids(k) if ids else "", rules, cache=cache)
        if transform is not None:
            ep = transform(ep)
        if index.find(scene_id, ep.start_position, ep.goal_position) is not None:
            rejected += 1
            if rejected > 100 + n:
                raise EpisodeError(f"{scene_id}: cannot find {n} distinct pairs (too small a navigable area)")
            continue
        index.add(scene_id, ep.start_position, ep.goal_position)
        k += 1
        yield ep


def _sample(grid, scene_id: str, n: int, rng, rules: EpisodeRules, index: PairIndex, tick,
            writer=None) -> list[Episode]:
    out = []
    probe = _LastField()
    for ep in distinct_episodes(grid, scene_id, n, rng, rules, index, probe, transform=round_episode):
        if writer is not None:  # the generator is paused right after accepting ep: probe.last is its field
            writer.add(ep.goal_position, GoalField.from_distance_field(probe.last))
        out.append(ep)
        tick(1)
    return out


def scene_splits(scene_id: str, role: str, counts: dict[str, int], seed: int, rules: EpisodeRules,
                 scene_dir=None, tick: Callable[[int], None] = lambda n: None, grid=None, fields_dir=None) -> dict:
    """All splits of one scene (role 'train' or 'val'); seen_pairs are returned as indices into train.
    With fields_dir (a dataset folder), the goals' fields go to its field store as they are computed."""

    grid = grid if grid is not None else load_scene(scene_id, scene_dir).grid
    index = PairIndex()
    writer = SceneFieldWriter(fields_dir, scene_id, grid) if fields_dir is not None else None
    try:
        if role == "val":
            out = {"unseen_scenes": _sample(grid, scene_id, counts["unseen_scenes"],
                                            split_rng(seed, scene_id, "unseen_scenes"), rules, index, tick, writer)}
        else:
            # Order matters only for the rare rejected near-duplicate: later splits avoid earlier ones.
            out = {s: _sample(grid, scene_id, counts[s], split_rng(seed, scene_id, s), rules, index, tick, writer)
                   for s in DISJOINT}
            seen = split_rng(seed, scene_id, "seen_pairs").choice(counts["train"], counts["seen_pairs"], replace=False)
            out["seen_pairs"] = sorted(int(i) for i in seen)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    if writer is not None:
        writer.close()
    return out


def _job(args) -> dict:
    return scene_splits(*args[:6], fields_dir=args[6])


def build_splits(scene_set, sizes: SplitSizes = SplitSizes(), seed: int = 0, rules: EpisodeRules = EpisodeRules(),
                 progress: Callable[[int, int], None] | None = None, scene_dir=None, workers: int = 1,
                 scenes=None, fields_dir=None) -> dict[str, list[Episode]]:
    """{split: [Episode]} for the first `num_train_scenes` training and `num_val_scenes` validation scenes.
    Episode ids are str(k) per split in scene order; a seen pair keeps its train episode's id. `scenes` (a
    SceneLibrary) lends already loaded grids in serial mode; worker processes load their own. With
    `fields_dir`, every goal's field is written to that dataset folder's field store (fields/{scene}.*)."""
    sizes.validate()
    train_ids = scene_set.scene_ids("train")[: sizes.num_train_scenes]
    val_ids = scene_set.scene_ids("val")[: sizes.num_val_scenes]
    if len(train_ids) < sizes.num_train_scenes:
        raise SceneError(f"scene set has {len(train_ids)} training scenes, {sizes.num_train_scenes} asked")
    if sizes.num_val_scenes is not None and len(val_ids) < sizes.num_val_scenes:
        raise SceneError(f"scene set has {len(val_ids)} validation scenes, {sizes.num_val_scenes} asked")
    if sizes.unseen_scenes and not val_ids:  # never drop the unseen-scenes split silently
        raise SceneError(f"{sizes.unseen_scenes} unseen_scenes episodes asked but no validation scene: "
                         "set num_val_scenes >= 1 or unseen_scenes = 0")
    per = {s: getattr(sizes, s) for s in SPLITS}
    fd = None if fields_dir is None else str(fields_dir)
    jobs = [(sid, "train", per, seed, rules, scene_dir) for sid in train_ids]
    jobs += [(sid, "val", {"unseen_scenes": c}, seed, rules, scene_dir)
             for sid, c in zip(val_ids, spread(sizes.unseen_scenes, len(val_ids)))]
    jobs = [j + (fd,) for j in jobs]
    total = sum(sizes.train + sizes.unseen_pairs + sizes.train_aug for _ in train_ids) + sizes.unseen_scenes * bool(val_ids)
    done = [0]

    def tick(n: int) -> None:
        done[0] += n
        if progress:
            progress(done[0], total)

    if workers > 1 and len(jobs) > 1:
        # spawn, not fork: callers may hold zenoh sessions or torch threads
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_job, j) for j in jobs]
            results = []
            for f in futures:
                results.append(f.result())
                tick(sum(len(v) for k, v in results[-1].items() if k != "seen_pairs"))
    else:
        results = [scene_splits(*j[:6], tick=tick, grid=None if scenes is None else scenes.get(j[0]).grid,
                                fields_dir=fd) for j in jobs]
    out: dict[str, list[Episode]] = {s: [] for s in SPLITS}
    for res in results:
        for s in ("train", "unseen_pairs", "train_aug", "unseen_scenes"):
            for ep in res.get(s, []):
                out[s].append(dataclasses.replace(ep, episode_id=str(len(out[s]))))
        if "seen_pairs" in res:
            first = len(out["train"]) - len(res["train"])
            out["seen_pairs"] += [dataclasses.replace(out["train"][first + i]) for i in res["seen_pairs"]]
    return out


# -- checks ---------------------------------------------------------------------------------------------
@dataclass
class Problem:
    kind: str  # the problem class, e.g. "geodesic mismatch"
    split: str
    episode_id: str
    detail: str


def check_episodes(split: str, episodes: list[Episode], scenes, rules: EpisodeRules = EpisodeRules(),
                   snap: float = SNAP_TOLERANCE, rel_tol: float = 0.02, abs_tol: float = 0.05,
                   cache: FieldCache | None = None) -> list[Problem]:
    """Per-episode geometry: start/goal navigable (within the env's snapping tolerance) and on one island,
    stored geodesic = recomputed one (2 % or 5 cm), habitat's rules (1-30 m, |dy| <= 0.5 m, island radius)."""
    cache = cache or FieldCache()
    probs: list[Problem] = []
    bad_scene: dict[str, str] = {}
    for ep in episodes:
        P = lambda kind, detail, ep=ep: probs.append(Problem(kind, split, ep.episode_id, detail))  # noqa: E731
        if ep.scene_id in bad_scene:
            P("scene not available", bad_scene[ep.scene_id])
            continue
        try:
            grid = scenes.get(ep.scene_id).grid
        except SceneError as e:
            bad_scene[ep.scene_id] = str(e)
            P("scene not available", str(e))
            continue
        ends = {}
        for name, p in (("start", ep.start_position), ("goal", ep.goal_position)):
            try:
                ends[name] = grid.snap(np.asarray(p, np.float64), snap, what=name)
            except EpisodeError as e:
                P(f"{name} off navigable area", str(e))
        dy = abs(ep.start_position[1] - ep.goal_position[1])
        if dy > rules.max_dy:
            P("start and goal on different floors", f"|dy| = {dy:.2f} m > {rules.max_dy} m")
        geo = ep.geodesic_distance
        if geo is not None and not (rules.min_geodesic <= geo <= rules.max_geodesic):
            P("geodesic out of range", f"{geo:.2f} m outside [{rules.min_geodesic}, {rules.max_geodesic}] m")
        if len(ends) < 2:
            continue
        s, g = ends["start"], ends["goal"]
        label = int(grid.island_at(g[0], g[2]))
        if int(grid.island_at(s[0], s[2])) != label:
            P("start and goal on different islands", "no path between them")
            continue
        if grid.island_radius(label) < rules.min_island_radius:
            P("island too small", f"island radius {grid.island_radius(label):.2f} m < {rules.min_island_radius} m")
        field = cache.get(ep.scene_id, grid, g)
        d = field.distance(s)
        if geo is not None and abs(d - geo) > max(abs_tol, rel_tol * geo):
            P("geodesic mismatch", f"stored {geo:.3f} m, recomputed {d:.3f} m")
    return probs


def _pair(ep: Episode) -> tuple:
    return (ep.scene_id, *ep.start_position, *ep.goal_position)


def check_splits(splits: dict[str, list[Episode]]) -> list[Problem]:
    """Cross-split rules: train / unseen_pairs / train_aug disjoint (0.1 m), seen_pairs a subset of train,
    unseen_scenes in no training scene, (scene, episode id) unique per split."""
    probs: list[Problem] = []
    for s, eps in splits.items():
        seen_ids: set[tuple[str, str]] = set()
        for ep in eps:  # habitat's episode identity is (scene_id, episode_id): ids may restart per scene
            if (ep.scene_id, ep.episode_id) in seen_ids:
                probs.append(Problem("duplicate episode id", s, ep.episode_id, f"id {ep.episode_id!r} repeats in {ep.scene_id}"))
            seen_ids.add((ep.scene_id, ep.episode_id))
    index = PairIndex()
    for s in DISJOINT:
        for ep in splits.get(s, []):
            other = index.find(ep.scene_id, ep.start_position, ep.goal_position)
            if other is not None:
                probs.append(Problem("pair in two splits", s, ep.episode_id,
                                     f"same pair (within {PAIR_TOL} m) as {other[0]} episode {other[1]}"))
        for ep in splits.get(s, []):
            index.add(ep.scene_id, ep.start_position, ep.goal_position, (s, ep.episode_id))
    if "seen_pairs" in splits and "train" in splits:
        train = {_pair(e) for e in splits["train"]}
        for ep in splits["seen_pairs"]:
            if _pair(ep) not in train:
                probs.append(Problem("seen pair not in train", "seen_pairs", ep.episode_id, "no identical train pair"))
    train_scenes = {e.scene_id for s in DISJOINT for e in splits.get(s, [])}
    for ep in splits.get("unseen_scenes", []):
        if ep.scene_id in train_scenes:
            probs.append(Problem("unseen scene used for training", "unseen_scenes", ep.episode_id, ep.scene_id))
    return probs

