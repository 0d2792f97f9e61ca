"""Geodesic accuracy against an exact visibility-graph oracle on polygonal layouts."""
import networkx as nx
import numpy as np
import pytest
import trimesh
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import unary_union

from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode, yaw_to_quat
from nav_common.sim.geodesic import DistanceField, GoalField, geodesic_distance
from nav_common.sim.navgrid import AgentSpec, build_navgrid
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneAsset, SceneLibrary

RADIUS = AgentSpec().radius


def _extrude(poly: Polygon, y0: float, y1: float) -> trimesh.Trimesh:
    # shapely (x, y) is world (x, z); extrude_polygon builds along +Z, so rotate Z -> Y.
    m = trimesh.creation.extrude_polygon(poly, y1 - y0)
    rot = np.array([[1, 0, 0, 0], [0, 0, 1, y0], [0, 1, 0, 0], [0, 0, 0, 1]], float)
    m.apply_transform(rot)  # (x, y, z) -> (x, z + y0, y): a reflection, fine for ray casting
    return m


def _layout(kind: int):
    room = box(0, 0, 10, 8)
    if kind == 0:  # two walls with doors, forming an S-shaped corridor, plus a pillar
        obstacles = [box(3, 0, 3.15, 6.5), box(6.5, 1.5, 6.65, 8), Polygon([(1, 6.5), (1.8, 6.8), (1.4, 7.4)])]
    else:  # scattered convex and non-convex blocks
        obstacles = [box(2, 2, 4, 3), Polygon([(5, 1), (7, 1.5), (6, 3.5)]), box(1, 5, 2, 7.5),
                     Polygon([(4, 5), (8, 5), (8, 5.3), (4.3, 5.3), (4.3, 7), (4, 7)])]
    return room, obstacles


def _scene(room, obstacles) -> trimesh.Trimesh:
    x0, z0, x1, z1 = room.bounds
    outer = box(x0 - 0.2, z0 - 0.2, x1 + 0.2, z1 + 0.2)
    parts = [_extrude(outer, -0.1, 0.0), _extrude(outer.difference(room), 0.0, 2.5)]
    parts += [_extrude(o, 0.0, 2.0) for o in obstacles]
    return trimesh.util.concatenate(parts)


class Oracle:
    """Exact shortest paths for a disc agent: visibility graph over the radius-buffered obstacles."""

    def __init__(self, room, obstacles):
        blocked = unary_union([o.buffer(RADIUS, quad_segs=32) for o in obstacles])
        self.free = room.buffer(-RADIUS, join_style=2).difference(blocked)
        self.tol = self.free.buffer(1e-6)
        nodes = []
        for geom in [self.free]:
            for ring in [geom.exterior, *geom.interiors]:
                nodes += list(ring.coords)[:-1]
        self.nodes = [tuple(n) for n in nodes]
        self.g = nx.Graph()
        for a in range(len(self.nodes)):
            for b in range(a + 1, len(self.nodes)):
                if self._visible(self.nodes[a], self.nodes[b]):
                    self.g.add_edge(a, b, weight=float(np.hypot(*np.subtract(self.nodes[a], self.nodes[b]))))

    def _visible(self, p, q):
        return LineString([p, q]).within(self.tol)

    def distance(self, s, t):
        g = self.g.copy()
        for name, p in (("s", s), ("t", t)):
            for k, n in enumerate(self.nodes):
                if self._visible(p, n):
                    g.add_edge(name, k, weight=float(np.hypot(*np.subtract(p, n))))
        if self._visible(s, t):
            g.add_edge("s", "t", weight=float(np.hypot(*np.subtract(s, t))))
        return nx.dijkstra_path_length(g, "s", "t")


@pytest.mark.parametrize("kind", [0, 1])
def test_fmm_matches_visibility_graph_oracle(kind):
    room, obstacles = _layout(kind)
    grid = build_navgrid(_scene(room, obstacles))
    lib = SceneLibrary()
    lib.add(SceneAsset("layout", None, grid))
    oracle = Oracle(room, obstacles)
    rng = np.random.default_rng(kind)
    inner = oracle.free.buffer(-0.05)  # keep samples off the exact boundary, where the grid is ambiguous
    pts = []
    while len(pts) < 160:
        p = rng.uniform([0, 0], [10, 8])
        if inner.contains(Point(p)) and grid.is_navigable(p[0], p[1]):
            pts.append(p)
    current = [None, None]

    class Given:  # a field store holding the field the env would compute: GoalField of the same F=2 field
        def get(self, scene_id, grid, goal):
            return GoalField.from_distance_field(current[1])

    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(1, 1)), 1, lambda b: current[0], lib, auto_reset=False,
                           fields=Given())
    env._slot_of = lambda scene_id: 0  # geometry only: this scene has no mesh to render
    recorded, used, below = [], [], 0
    for a, b in zip(pts[::2], pts[1::2]):
        exact = oracle.distance(tuple(a), tuple(b))
        goal, start = np.array([b[0], 0.0, b[1]]), np.array([a[0], 0.0, a[1]])
        df = current[1] = DistanceField(grid, goal)
        current[0] = Episode("e", "layout", start.tolist(), yaw_to_quat(0.0), goal.tolist())
        env._begin(0, current[0])
        # What the env uses: distance_to_goal / reward / success and SPL's l (spl_distance="sim") at the start.
        d_env, l_env = float(env.distance[0]), float(env.start_distance[0])
        assert d_env == l_env == env.goal_field(0).distance(start)
        euclid = float(np.hypot(*(a - b)))
        below += (df.distance(start) < euclid) + (d_env < euclid)
        if exact < 1.0:
            continue
        recorded.append(abs(df.distance(start) - exact) / exact)
        used.append(abs(d_env - exact) / exact)
    recorded, used = np.array(recorded), np.array(used)
    assert len(recorded) >= 60
    assert below == 0  # geodesic >= Euclidean, always
    # The bar, for the distances that are recorded (episodes, checks) and for those the env uses.
    for err in (recorded, used):
        assert np.median(err) <= 0.01 and err.max() <= 0.03, (np.median(err), err.max())


def test_unreachable_is_infinite():
    room = box(0, 0, 6, 4)
    wall = [box(2.9, 0, 3.1, 4)]  # splits the room into two closed halves
    grid = build_navgrid(_scene(room, wall))
    left, right = grid.island_at(np.array([1.0, 5.0]), np.array([2.0, 2.0]))
    assert left != right and min(grid.island_area[left], grid.island_area[right]) > 10
    d = geodesic_distance(grid, np.array([1.0, 0, 2.0]), np.array([5.0, 0, 2.0]))
    assert d == np.inf


def test_path_is_short_and_navigable():
    room, obstacles = _layout(0)
    grid = build_navgrid(_scene(room, obstacles))
    start, goal = np.array([1.5, 0, 1.0]), np.array([8.5, 0, 7.0])
    f = DistanceField(grid, goal)
    path = f.path(start)
    assert np.allclose(path[0, [0, 2]], start[[0, 2]]) and np.allclose(path[-1, [0, 2]], goal[[0, 2]])
    seg = np.diff(path[:, [0, 2]], axis=0)
    length = np.linalg.norm(seg, axis=1).sum()
    for p, d in zip(path[:-1], seg):
        assert grid.free_fraction(p[[0, 2]], d) == 1.0
    exact = Oracle(room, obstacles).distance(tuple(start[[0, 2]]), tuple(goal[[0, 2]]))
    assert length == pytest.approx(exact, rel=0.02)
    assert f.distance(start) == pytest.approx(exact, rel=0.02)
