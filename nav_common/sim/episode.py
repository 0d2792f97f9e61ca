"""PointNav episodes: the record, habitat's rotation convention, and habitat's sampling rules.

Sampling follows habitat-lab's pointnav_generator: geodesic 1-30 m, start and goal on one floor
(|dy| <= 0.5 m), neither on an island smaller than 1.5 m in radius, and "easy" near-straight pairs
(geodesic / euclid < 1.1) kept only with probability 20 * (ratio - 0.98)^2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nav_common.errors import EpisodeError
from nav_common.sim.geodesic import DistanceField, FieldCache
from nav_common.sim.navgrid import NavGrid
from nav_common.sim.settings import EpisodeRules  # its home before; importers still find it here


def yaw_to_quat(yaw: float) -> list[float]:
    """Rotation about +Y as habitat's [x, y, z, w]."""
    return [0.0, float(np.sin(yaw / 2)), 0.0, float(np.cos(yaw / 2))]


def quat_to_yaw(q) -> float:
    """Heading of a [x, y, z, w] rotation: the angle of its rotated -Z axis about +Y."""
    x, y, z, w = (float(v) for v in q)
    # Third column of the rotation matrix is R @ (0, 0, 1); forward is its negation.
    fx = -(2 * (x * z + w * y))
    fz = -(1 - 2 * (x * x + y * y))
    return float(np.arctan2(-fx, -fz))


@dataclass
class Episode:
    episode_id: str
    scene_id: str
    start_position: list[float]
    start_rotation: list[float]  # [x, y, z, w]
    goal_position: list[float]
    goal_radius: float | None = 0.2
    geodesic_distance: float | None = None
    shortest_path: list[list[float]] | None = None
    extra: dict = field(default_factory=dict)

    @property
    def start_yaw(self) -> float:
        return quat_to_yaw(self.start_rotation)


def check_episode_numbers(ep: "Episode") -> None:
    """EpisodeError naming the episode and the field when a position, rotation or radius is not a finite number
    of the right length (NaN in a file, a hand-edited list): caught here, not as a NaN cast deep in the grid."""
    def vec(name: str, v, n: int) -> np.ndarray:
        try:
            a = np.asarray(v, np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise EpisodeError(f"episode {ep.episode_id}: {name} {v!r} is not a list of {n} numbers") from None
        if a.size != n:
            raise EpisodeError(f"episode {ep.episode_id}: {name} has {a.size} numbers, needs {n}")
        if not np.isfinite(a).all():
            raise EpisodeError(f"episode {ep.episode_id}: {name} {a.tolist()} is not finite (NaN or infinite): fix "
                               "the episode file")
        return a

    vec("start_position", ep.start_position, 3)
    vec("goal_position", ep.goal_position, 3)
    q = vec("start_rotation", ep.start_rotation, 4)
    if not np.linalg.norm(q) > 1e-6:
        raise EpisodeError(f"episode {ep.episode_id}: start_rotation {q.tolist()} is not a rotation (zero "
                           "quaternion); [0, 0, 0, 1] faces -Z")
    r = ep.goal_radius
    if r is not None and not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
        raise EpisodeError(f"episode {ep.episode_id}: goal_radius {r!r} must be a finite number > 0 (or null)")


def keep_probability(ratio: float, rules: EpisodeRules = EpisodeRules()) -> float:
    """habitat keeps a pair with geodesic/euclid ratio r < 1.1 only with probability 20 (r - 0.98)^2."""
    if ratio >= rules.easy_ratio:
        return 1.0
    return float(min(1.0, 20.0 * (ratio - 0.98) ** 2)) if ratio > 0.98 else 0.0


def sample_episode(grid: NavGrid, scene_id: str, rng: np.random.Generator, episode_id: str,
                   rules: EpisodeRules = EpisodeRules(), cache: FieldCache | None = None,
                   island: int | None = None) -> Episode:
    """One episode by habitat's rules; rejection sampling, deterministic for a given rng state."""
    for _ in range(rules.max_tries):
        goal = grid.sample_point(rng, island)
        label = int(grid.island_at(goal[0], goal[2]))
        if grid.island_radius(label) < rules.min_island_radius:
            continue
        field_ = cache.get(scene_id, grid, goal) if cache is not None else DistanceField(grid, goal)
        for _ in range(10):  # several starts per goal: the field is the expensive part
            start = grid.sample_point(rng, label)
            if abs(start[1] - goal[1]) > rules.max_dy:
                continue
            geo = field_.distance(start)
            if not (rules.min_geodesic <= geo <= rules.max_geodesic):
                continue
            euclid = float(np.hypot(start[0] - goal[0], start[2] - goal[2]))
            if rng.random() > keep_probability(geo / max(euclid, 1e-9), rules):
                continue
            yaw = float(rng.uniform(0, 2 * np.pi))
            return Episode(episode_id, scene_id, [float(v) for v in start], yaw_to_quat(yaw),
                           [float(v) for v in goal], rules.goal_radius, float(geo))
    raise EpisodeError(f"could not sample an episode in {scene_id} after {rules.max_tries} tries (geodesic "
                       f"{rules.min_geodesic:g}-{rules.max_geodesic:g} m, island radius >= "
                       f"{rules.min_island_radius:g} m): the navigable area may be too small for these rules")
