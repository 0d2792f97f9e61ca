"""The pictures' helpers: titles wrap instead of being cut, a crop near the map's edge is padded instead of cut
(the start marker stays whole), the legend strip names every colour and carries a scale bar of the right
length, the depth colour bar runs bright (near) to dark (far) like depth_image."""
import numpy as np

from tests.conftest import box_room
from nav_common.sim import topdown as td
from nav_common.sim.navgrid import build_navgrid


def test_a_long_title_wraps_and_keeps_every_word():
    img = np.zeros((50, 120, 3), np.uint8)
    out = td.titled(img, "#12 success SPL 0.93 117 steps unseen_pairs and more words")
    assert out.shape[0] > 50 + 22  # more than one title line
    assert np.array_equal(out[-50:], img)


def test_crop_near_the_edge_is_padded_not_cut():
    grid = build_navgrid(box_room(3.0, 2.0))
    img = td.map_image(grid, 40)
    corner = [grid.spec.x0 + 0.05, 0.0, grid.spec.z0 + 0.05]  # at the map's top-left corner
    crop = td.crop_around(img, grid, [corner], 40, margin=1.0)
    assert crop.shape[:2] == (80, 80)  # the full 2 x 1 m margin window, not clipped to the map
    assert tuple(crop[0, 0]) == td.NO_FLOOR


def test_legend_names_every_colour_and_has_a_scale_bar():
    img = np.full((100, 300, 3), 200, np.uint8)
    out = td.with_legend(img, px=40)
    strip = out[100:]
    for _, colour in td.LEGEND:
        assert (strip == np.array(colour, np.uint8)).all(axis=2).sum() >= 50, colour  # an 11 x 11 swatch
    black = (strip[8:13] == 0).all(axis=2)
    assert black[:, 6:46].all() and not black[:, 48:52].any()  # 1 m = 40 px at px 40


def test_depth_colorbar_matches_depth_image():
    bar = td.depth_colorbar(100, 10.0)
    near = td.depth_image(np.zeros((4, 4, 1), np.float32), 4)[0, 0]
    far = td.depth_image(np.ones((4, 4, 1), np.float32), 4)[0, 0]
    assert np.abs(bar[0, 0].astype(int) - near).max() <= 8 and np.abs(bar[-1, 0].astype(int) - far).max() <= 8
