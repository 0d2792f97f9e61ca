"""The coverage analysis' fragment decomposition (nav_learner.study.coverage) on hand-made paths."""
from __future__ import annotations

import numpy as np
import pytest

from nav_learner.study.coverage import Library, compress, decompose, path_stats, subsample


def line(x0: float, z0: float, dx: float, dz: float, n: int) -> np.ndarray:
    """n points from (x0, z0) in steps of (dx, dz) metres."""
    return np.array([[x0 + k * dx, z0 + k * dz] for k in range(n)])


A = line(0.0, 0.0, 0.25, 0.0, 11)  # along x, 2.5 m
B = line(5.0, 0.0, 0.0, 0.25, 11)  # along z, far from A
LIB = Library([A, B])


def test_a_library_trajectory_is_one_fragment_with_full_coverage():
    s = path_stats(LIB, A.copy())
    assert s == {"points": 11, "coverage": 1.0, "fragments": 1, "longest": 11}


def test_two_halves_of_two_trajectories_are_two_fragments():
    q = np.concatenate([A[:6], B[4:10]])
    s = path_stats(LIB, q)
    assert s["fragments"] == 2 and s["coverage"] == 1.0 and s["longest"] == 6
    assert decompose(LIB.longest(q, 0.15), 4) == [(0, 6), (6, 6)]


def test_a_path_nowhere_near_is_not_covered():
    s = path_stats(LIB, A + [0.0, 1.0])
    assert s == {"points": 11, "coverage": 0.0, "fragments": 0, "longest": 0}
    assert path_stats(Library([]), A)["coverage"] == 0.0 and path_stats(None, A)["longest"] == 0


def test_the_radius_is_respected():
    assert path_stats(LIB, A + [0.0, 0.14], radius=0.15)["coverage"] == 1.0
    assert path_stats(LIB, A + [0.0, 0.16], radius=0.15)["coverage"] == 0.0
    assert path_stats(LIB, A + [0.0, 0.16], radius=0.2)["coverage"] == 1.0
    one_off = A.copy()
    one_off[5] += [0.0, 0.3]  # one point away: the match breaks there, both sides are fragments of 5
    s = path_stats(LIB, one_off)
    assert s["fragments"] == 2 and s["coverage"] == pytest.approx(10 / 11) and s["longest"] == 5


def test_short_matches_do_not_count_and_min_points_is_the_threshold():
    q = np.concatenate([A[:3], A[:3] + [0.0, 2.0]])
    assert path_stats(LIB, q, min_points=4)["coverage"] == 0.0
    assert path_stats(LIB, q, min_points=3) == {"points": 6, "coverage": 0.5, "fragments": 1, "longest": 3}


def test_a_fragment_never_crosses_from_one_trajectory_into_the_next():
    # one straight line cut in two trajectories: consecutive in the library's arrays, not one trajectory
    lib = Library([A[:5], A[5:]])
    s = path_stats(lib, A.copy())
    assert s["fragments"] == 2 and s["longest"] == 6 and s["coverage"] == 1.0


def test_forward_only_unless_reverse():
    back = A[::-1].copy()
    assert path_stats(LIB, back)["coverage"] == 0.0 and path_stats(LIB, back)["longest"] == 1
    assert path_stats(LIB, back, reverse=True) == {"points": 11, "coverage": 1.0, "fragments": 1, "longest": 11}


def test_compress_drops_repeats_and_reads_cm():
    np.testing.assert_allclose(compress([[0, 0], [0, 0], [25, 0], [25, 0], [50, 0]]), [[0, 0], [0.25, 0], [0.5, 0]])
    assert compress([]).shape == (0, 2)
    with pytest.raises(ValueError, match="empty path"):
        path_stats(LIB, np.zeros((0, 2)))


def test_subsample_is_deterministic_and_capped():
    trajs = [np.zeros((k, 2)) for k in range(1, 30)]
    a, b = subsample(trajs, 100), subsample(trajs, 100)
    assert [len(t) for t in a] == [len(t) for t in b] and 0 < sum(map(len, a)) <= 100
    assert subsample(trajs, 10 ** 6) == trajs
