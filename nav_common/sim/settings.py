"""The simulator's settings and limits: plain dataclasses and constants, nothing heavy imported, so a command
builds its --help from them without loading trimesh, Embree or numba. Their users re-export them (CameraSpec
from nav_common.sim.render, EnvConfig from nav_common.sim.env, EpisodeRules from nav_common.sim.episode).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    import numpy as np

SNAP_TOLERANCE = 0.15  # m
# Grids above this many cells are refused (20 M cells at 5 cm is 224 m x 224 m; building one takes
# several GB): a bigger extent is almost always a stray triangle far from the scene.
MAX_GRID_CELLS = 20_000_000
UP_AXES = ("y", "z", "auto")  # mesh import: the scene's up axis, or a vote of its horizontal faces
# The procedural generator families (nav_common.sim.procgen_layout.STYLES) and the code each adds to a scene's
# seed words: a code is part of every scene of its family, so it never changes.
STYLE_CODES = {"apartment": 0, "loft": 1, "warren": 2}


@dataclass(frozen=True)
class CameraSpec:
    width: int = 64  # image width, pixels (16-256)
    height: int = 64  # image height, pixels (16-256)
    hfov: float = 90.0  # degrees
    sensor_height: float = 1.25  # camera height above the agent's feet, m
    min_depth: float = 0.0  # depth is clipped to [min_depth, max_depth] m, then scaled to [0, 1]
    max_depth: float = 10.0  # m; see min_depth
    rgb: bool = False  # also render an RGB image of the same size
    depth_miss: Literal["zero", "max"] = "zero"  # depth of rays that hit nothing: habitat-sim's 0, or max_depth

    def ray_directions(self) -> np.ndarray:
        """(H*W, 3) camera-frame directions (right, up, forward=1): tfar along them is planar depth."""
        import numpy as np  # lazy: a settings module, imported by --help

        tx = np.tan(np.radians(self.hfov) / 2)
        ty = tx * self.height / self.width  # square pixels
        u = ((np.arange(self.width) + 0.5) / self.width * 2 - 1) * tx
        v = -((np.arange(self.height) + 0.5) / self.height * 2 - 1) * ty  # row 0 looks up
        U, V = np.meshgrid(u, v)
        return np.stack([U.ravel(), V.ravel(), np.ones(U.size)], 1)


@dataclass(frozen=True)
class EpisodeRules:
    min_geodesic: float = 1.0  # shortest start-goal geodesic distance of a sampled pair, m
    max_geodesic: float = 30.0  # longest one, m
    max_dy: float = 0.5  # largest start-goal height difference (the same floor), m
    min_island_radius: float = 1.5  # goals only on navigable islands at least this large, m
    easy_ratio: float = 1.1  # geodesic / euclidean below this: kept only with probability 20 (r - 0.98)^2 (habitat)
    goal_radius: float = 0.2  # the goal radius recorded in each sampled episode, m
    max_tries: int = 1000  # goals drawn for one pair before sampling gives up (one line)


@dataclass
class EnvConfig:
    camera: CameraSpec = field(default_factory=CameraSpec)
    forward_step: float = 0.25  # MOVE_FORWARD's step, m
    turn_angle: float = 10.0  # degrees
    sliding: bool = True  # a blocked step slides along the wall (habitat-sim's default); False: it stops there
    success_distance: float = 0.2  # STOP closer than this (geodesic, m) to the goal is a success
    max_steps: int = 500  # episode step cap (a time-limit cut)
    max_collisions: int = 200  # the episode ends after this many blocked steps
    success_reward: float = 2.5  # reward of a successful STOP (the paper's s)
    slack_reward: float = -1e-4  # reward of every step (the paper's lambda)
    start_snap: float = SNAP_TOLERANCE  # a start this close to the navigable area is snapped onto it
    field_cache_mb: int = 256  # LRU of computed fields, for goals the field store does not hold
    # SPL's l. "sim" (default, habitat-lab's SPL): the simulator's geodesic start-goal distance at reset;
    # "episode": the episode's recorded info.geodesic_distance (older habitat-lab), "sim" when it has none.
    spl_distance: Literal["sim", "episode"] = "sim"
    # The study's ablations (the paper's section 2.2 and 3.2); the defaults are habitat's PointNav task.
    distance_reward: float = 1.0  # x (d_prev - d) in the reward; 0: no distance-change reward
    # "agent": habitat's pointgoal_with_gps_compass (goal relative to the agent's current pose, every step);
    # "start": habitat-lab's PointGoalSensor (goal relative to the episode's start pose, fixed for the episode:
    # the paper's "absolute goal", no GPS+compass update)
    goal_frame: Literal["agent", "start"] = "agent"
