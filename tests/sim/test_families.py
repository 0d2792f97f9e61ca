"""Procedural generator families (styles) and the distribution shift between a dataset's splits."""
import hashlib
import json
from dataclasses import asdict

import numpy as np
import pytest

from nav_common.data.shift import distribution_shift, shift_lines
from nav_common.data.splits import SplitSizes, build_splits
from nav_common.errors import SceneError
from nav_common.sim.procgen import SceneParams, default_scene_set, generate_layout, parse_scene_id, scene_id
from nav_common.sim.scenes import SceneLibrary

# Layout digest of default-style scenes, taken from the code before styles existed (commit 7b7d8c2):
# every existing id and seed must keep producing the same scene.
OLD_IDS = [f"proc://train/{i}?seed=0" for i in range(4)] + ["proc://val/1?seed=3&size=0.6",
                                                            "proc://val/2?seed=5&size=1.3&clutter=1.7"]
OLD_DIGEST = "bf30eb9da18d3b74a3835cd53b0284ea7305eff4a482c956cc5f69954a30df04"


def _digest(ids) -> str:
    def r(x):
        if isinstance(x, float):
            return round(x, 6)
        if isinstance(x, dict):
            return {k: r(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [r(v) for v in x]
        return x
    blob = [r([[asdict(o) for o in getattr(L, f)] for f in ("rooms", "walls", "doors", "furniture")]
              + [L.ceiling_height, L.wall_thickness]) for L in map(generate_layout, ids)]
    return hashlib.sha256(json.dumps(blob).encode()).hexdigest()


def test_default_style_scenes_are_unchanged():
    assert _digest(OLD_IDS) == OLD_DIGEST
    assert default_scene_set(0).scene_ids("train")[:2] == ["proc://train/0?seed=0", "proc://train/1?seed=0"]


def test_style_ids_round_trip_and_change_the_scene():
    p = SceneParams("val", 4, 1, size=0.6, style="loft")
    assert scene_id(p) == "proc://val/1?seed=4&size=0.6&style=loft" and parse_scene_id(scene_id(p)) == p
    assert _digest([scene_id(p)]) != _digest([scene_id(SceneParams("val", 4, 1, size=0.6))])
    with pytest.raises(SceneError, match="unknown scene style 'castle'"):
        parse_scene_id("proc://train/0?seed=0&style=castle")
    s = default_scene_set(3, 2, 2, train_style="warren", val_style="loft")
    assert all(i.endswith("&style=warren") for i in s.scene_ids("train"))
    assert all(i.endswith("&style=loft") for i in s.scene_ids("val")) and s.name == "proc-seed3-warren-loft"


def test_styles_differ_in_what_the_camera_sees():
    """Ceilings, room counts, doors and openness: loft is open and tall, warren small, low and full of doors."""
    def stats(style):
        ls = [generate_layout(SceneParams("train", 0, i, style=style)) for i in range(6)]
        return (np.mean([L.ceiling_height for L in ls]), np.mean([len(L.rooms) for L in ls]),
                np.mean([len(L.doors) / L.free_area_estimate() for L in ls]))
    loft, apt, warren = stats("loft"), stats("apartment"), stats("warren")
    assert loft[0] > 3.2 > apt[0] > 2.5 > warren[0]  # ceiling ranges do not overlap
    assert loft[1] < apt[1] < warren[1]
    assert warren[2] > 1.5 * apt[2]


def test_distribution_shift_between_families():
    """Training on warren scenes, unseen scenes from loft: the start depth and free space shift measurably, far
    more than between the training scenes' own seen pairs."""
    sizes = SplitSizes(train=4, seen_pairs=2, unseen_pairs=2, train_aug=0, unseen_scenes=4, num_train_scenes=1,
                       num_val_scenes=1)
    scene_set = default_scene_set(41, 1, 1, train_style="warren", val_style="loft", size=0.6)
    lib = SceneLibrary()
    splits = build_splits(scene_set, sizes, seed=41, scenes=lib)
    rep = distribution_shift({s: splits[s] for s in ("train", "seen_pairs", "unseen_scenes")}, lib, expert=False)
    tr, un = rep["splits"]["train"], rep["splits"]["unseen_scenes"]
    assert un["start_depth"]["mean"] > tr["start_depth"]["mean"]  # taller, open spaces: the camera sees farther
    assert un["free_space"]["clearance_median"]["mean"] > tr["free_space"]["clearance_median"]["mean"]
    assert rep["shift"]["unseen_scenes"]["clearance"]["ks"] > 3 * rep["shift"]["seen_pairs"]["clearance"]["ks"]
    assert tr["episodes"] == 4 and un["scenes"] == 1 and "expert_path" in tr
    lines = shift_lines(rep)
    assert len(lines) == 5 and lines[-1].startswith("shift train -> unseen_scenes: geodesic W1")
