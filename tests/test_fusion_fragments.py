"""Joining occlusion-split pieces of one surface (leafkit.fusion.fragments) on hand-made pixel grids."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.errors import InvalidParameter
from leafkit.fusion import fuse
from leafkit.fusion.fragments import join_fragments

PIX = 1 / 385.0  # m per pixel per m of depth (the D435i depth camera's focal length)


def grid(depth: np.ndarray, labels: np.ndarray):
    """(labels, mask, z) in the raster order fuse uses, from (h, w) depth (NaN = no point) and label images."""
    mask = np.isfinite(depth)
    return labels[mask], mask, depth[mask]


def scene(between: float | None, right_depth: float = 0.6, width: int = 10):
    """A 60 x 120 px plane at 0.6 m cut by a vertical strip of ``width`` px at depth ``between``
    (None: no points there); labels 0 (left piece), 1 (right piece), 2 (strip)."""
    d = np.full((60, 120), 0.6)
    lab = np.zeros((60, 120), np.int64)
    lab[:, 60 + width:] = 1
    d[:, 60 + width:] = right_depth
    strip = slice(60, 60 + width)
    if between is None:
        d[:, strip] = np.nan
        lab[:, strip] = -1
    else:
        d[:, strip] = between
        lab[:, strip] = 2
    return grid(d, lab)


def test_pieces_behind_a_nearer_strip_are_joined_the_strip_is_not():
    lab, mask, z = scene(between=0.4)
    out = join_fragments(lab, mask, z, PIX, gap_px=30)
    assert set(np.unique(out[lab == 0])) == {0} and set(np.unique(out[lab == 1])) == {0}
    assert set(np.unique(out[lab == 2])) == {2}


def test_background_between_keeps_pieces_apart():
    lab, mask, z = scene(between=0.9)
    out = join_fragments(lab, mask, z, PIX, gap_px=30)
    assert np.array_equal(out, lab)


def test_a_gap_wider_than_gap_px_keeps_pieces_apart():
    lab, mask, z = scene(between=0.4, width=40)
    assert np.array_equal(join_fragments(lab, mask, z, PIX, gap_px=30), lab)
    out = join_fragments(lab, mask, z, PIX, gap_px=50)
    assert set(np.unique(out[lab == 1])) == {0}


def test_a_piece_far_behind_is_not_joined():
    lab, mask, z = scene(between=0.3, right_depth=0.8)  # 20 cm behind at ~1 cm lateral distance
    assert np.array_equal(join_fragments(lab, mask, z, PIX, gap_px=30), lab)


def test_no_points_between_counts_as_unknown_and_joins():
    lab, mask, z = scene(between=None)
    out = join_fragments(lab, mask, z, PIX, gap_px=30)
    assert set(np.unique(out[lab >= 0])) == {0}


def test_small_clusters_noise_and_off_switch():
    lab, mask, z = scene(between=0.4)
    assert np.array_equal(join_fragments(lab, mask, z, PIX, gap_px=0), lab)
    # pieces below min_size are left alone
    assert np.array_equal(join_fragments(lab, mask, z, PIX, gap_px=30, min_size=10**6), lab)
    one = np.where(lab == 1, -1, lab)
    assert np.array_equal(join_fragments(one, mask, z, PIX), one)


def test_fuse_parameters_are_checked():
    rig = CameraRig.thesis_d435i()
    depth = np.zeros((rig.depth.height, rig.depth.width), np.uint16)
    for bad in ({"fragment_gap_px": -1}, {"fragment_gap_px": 2.5}, {"fragment_depth_tol": -0.1},
                {"fragment_max_behind_share": 1.5}):
        with pytest.raises(InvalidParameter, match=next(iter(bad))):
            fuse(depth, [[0, 0, 10, 10]], rig, **bad)


@pytest.mark.parametrize("seed, leaf_id", [(117, 52), (150, 57)])
def test_a_leaf_cut_by_a_nearer_one_is_chosen_whole(seed, leaf_id):
    """Two frames of the tuning seeds where a nearer leaf or stalk cuts the target leaf apart."""
    synth = pytest.importorskip("leafkit.synth")
    rig = CameraRig.thesis_d435i()
    f = synth.render_frame(seed, noise=True)
    leaf = next(lf for lf in f.truth["leaves"] if lf["id"] == leaf_id)

    def chosen_ids(**kw):
        e = fuse(f.depth_mm, [leaf["box"]], rig, **kw)[0]
        ids = f.depth_leaf.ravel()[e.intermediate["box_depth_index"]]
        return ids[e.intermediate["chosen"]], ids

    before, ids = chosen_ids(fragment_gap_px=0)
    after, _ = chosen_ids()
    assert np.mean(before == leaf_id) < 0.5  # the thesis's score picks the occluder
    assert np.mean(after == leaf_id) > 0.8  # the joined pieces win
    assert np.sum(after == leaf_id) > 0.6 * np.sum(ids == leaf_id)  # and hold most of its points in the box
