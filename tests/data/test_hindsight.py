"""Hindsight relabelling (GCSL) of noisy expert demos: each demo cut at a seeded step k ends there with STOP, and
its goal moves to the pose it reached, so the rendered pointgoal says "arrived" exactly where it stops."""
import numpy as np
import pytest

from nav_common.data.demos import DemoObservations, Trajectories, hindsight_relabel, hindsight_stats
from nav_common.sim.env import STOP, EnvConfig
from nav_common.sim.episode import Episode, yaw_to_quat
from nav_common.sim.expert import demonstrate
from nav_common.sim.render import CameraSpec

CFG = EnvConfig(camera=CameraSpec(8, 6), max_steps=120)
SEED = 3


@pytest.fixture(scope="module")
def noisy(room):
    """Six noisy demos in the conftest room, made as the BC workers make them (the real expert, noise 0.5)."""
    # start on the left, goal on the right of the 6 x 4 m room (no sampling: its geodesic search costs seconds)
    eps = [Episode(f"ep-{i}", "room", [-2.0 + 0.1 * i, 0.0, -1.2 + 0.5 * i], yaw_to_quat(0.7 * i),
                   [2.0 - 0.2 * i, 0.0, 1.3 - 0.4 * i], geodesic_distance=4.0) for i in range(6)]
    parts = []
    for i, ep in enumerate(eps):
        d = demonstrate(ep, room, CFG, render=False, noise=0.5, rng=np.random.default_rng([SEED, i]))
        parts.append((d.actions, d.positions, d.yaws, d.metrics))
    tr = Trajectories.from_parts(eps, parts)
    assert (tr.lengths() > 1).all()  # every demo can be cut
    return tr


def cuts(tr: Trajectories, seed: int) -> list[int]:
    return (hindsight_relabel(tr, seed).lengths() - 1).tolist()  # a cut demo keeps k actions, then STOP


def test_relabelled_demos_are_the_original_prefix_then_stop(noisy):
    out = hindsight_relabel(noisy, SEED)
    assert len(out) == len(noisy)
    for i, (ep, new) in enumerate(zip(noisy.episodes, out.episodes)):
        a0, (p0, y0) = noisy.actions_of(i), noisy.poses_of(i)
        a, (p, y) = out.actions_of(i), out.poses_of(i)
        k = len(a) - 1
        assert 1 <= k <= len(a0) - 1 and a[-1] == STOP and len(p) == len(y) == k + 2
        assert np.array_equal(a[:k], a0[:k])  # bit for bit: the prefix is what the demo did
        assert np.array_equal(p[: k + 1], p0[: k + 1]) and np.array_equal(y[: k + 1], y0[: k + 1])
        assert np.array_equal(p[k + 1], p0[k]) and y[k + 1] == y0[k]  # STOP does not move
        assert np.array_equal(np.asarray(new.goal_position, np.float64), p0[k])
        assert (new.episode_id, new.scene_id, new.start_position) == (ep.episode_id, ep.scene_id, ep.start_position)
        assert new.geodesic_distance is None  # it measured the old goal
    assert {k: v.tolist() for k, v in out.metrics.items()} == {k: v.tolist() for k, v in noisy.metrics.items()}
    stats = hindsight_stats(noisy, out)
    assert stats["relabelled"] == len(noisy) and 0.0 < stats["kept_fraction"] < 1.0


def test_cuts_are_seeded_by_the_run_seed_and_the_episode(noisy):
    assert cuts(noisy, SEED) == cuts(noisy, SEED)
    assert cuts(noisy, SEED) != cuts(noisy, SEED + 1)
    # the same episode gets the same cut whatever else is in the set (a worker's order does not matter)
    assert cuts(Trajectories.from_parts(noisy.episodes[2:4], [noisy.part(2), noisy.part(3)]), SEED) == \
        cuts(noisy, SEED)[2:4]
    with pytest.raises(ValueError, match="seed must be >= 0"):
        hindsight_relabel(noisy, -1)


def test_a_stop_only_demo_is_kept_as_it_is(noisy):
    pos, yaw = noisy.poses_of(0)
    one = Trajectories.from_parts(noisy.episodes[:1], [(np.array([STOP]), pos[[0, 0]], yaw[[0, 0]], {})])
    out = hindsight_relabel(one, SEED)
    assert np.array_equal(out.actions, one.actions) and np.array_equal(out.positions, one.positions)
    assert out.episodes[0] == one.episodes[0]
    assert hindsight_stats(one, out) == {"relabelled": 0, "kept_fraction": 1.0}


def test_the_rendered_goal_is_reached_exactly_where_the_relabelled_demo_stops(room, noisy):
    """What BC trains on: at the STOP step the pointgoal is zero (the agent stands on its goal); before it, the
    goal is pose k. The original demo's same steps pointed at the original goal, from the same depth images."""
    out = hindsight_relabel(noisy, SEED)
    old, new = DemoObservations(noisy, room, CFG), DemoObservations(out, room, CFG)
    for i in range(len(noisy)):
        o, n = old[i]["obs"], new[i]["obs"]
        k = len(out.actions_of(i)) - 1
        pg, pg0 = n["pointgoal_with_gps_compass"], o["pointgoal_with_gps_compass"]
        assert pg.shape == (k + 1, 2) and abs(float(pg[k, 0])) <= 1e-6  # metres
        assert np.array_equal(n["depth"], o["depth"][: k + 1])  # the same poses, the same images
        p0, goal0 = noisy.poses_of(i)[0], np.asarray(noisy.episodes[i].goal_position)
        to_old = np.hypot(goal0[0] - p0[: k + 1, 0], goal0[2] - p0[: k + 1, 2])
        to_new = np.hypot(p0[k, 0] - p0[: k + 1, 0], p0[k, 2] - p0[: k + 1, 2])
        np.testing.assert_allclose(pg0[: k + 1, 0], to_old, atol=1e-5)  # float32 rho: 1e-5 m
        np.testing.assert_allclose(pg[:, 0], to_new, atol=1e-5)
        assert pg0[k, 0] > 1e-3  # the original goal is elsewhere: the cut point was not it


def test_the_single_process_trainer_relabels_through_the_same_function(room, noisy):
    from nav_learner.local_trainer import bc_data

    want = hindsight_relabel(noisy, SEED)
    for given in (noisy, DemoObservations(noisy, room, CFG)):  # both forms train_bc takes with poses
        got = bc_data(given, room, CFG, hindsight_seed=SEED).trajectories
        assert np.array_equal(got.actions, want.actions) and np.array_equal(got.positions, want.positions)
        assert [e.goal_position for e in got.episodes] == [e.goal_position for e in want.episodes]
    assert bc_data(noisy, room, CFG).trajectories is noisy  # off: the demos as given
    with pytest.raises(ValueError, match="--bc.hindsight needs Trajectories"):
        bc_data([{"obs": {}, "actions": np.zeros(2, np.int64)}], room, CFG, hindsight_seed=SEED)
