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
    # touching, 20 cm behind: 0.04 m + 4 x (1 px at 0.7 m = 1.8 mm) is far less than 0.2 m
    lab, mask, z = scene(between=0.7, right_depth=0.8, width=0)
    assert np.array_equal(join_fragments(lab, mask, z, PIX, gap_px=30), lab)
    # behind a 10 px strip (1.8 cm at 0.7 m): 0.04 + 4 x 0.018 < 0.2, apart; a slope of 20 joins them
    lab, mask, z = scene(between=0.3, right_depth=0.8, width=10)
    assert np.array_equal(join_fragments(lab, mask, z, PIX, gap_px=30), lab)
    out = join_fragments(lab, mask, z, PIX, gap_px=30, slope=20.0)
    assert set(np.unique(out[lab == 1])) == {0}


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
                {"fragment_max_behind_share": 1.5}, {"stalk_part_points": -1}, {"stalk_part_points": 2.5}):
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

    before, ids = chosen_ids(fragment_gap_px=0, level_power=0)
    assert np.mean(before == leaf_id) < 0.5  # the thesis's score picks the occluder
    for kw in ({"level_power": 0}, {}):  # the joining alone, and with the level factor (the default)
        after, _ = chosen_ids(**kw)
        assert np.mean(after == leaf_id) > 0.8  # the joined pieces win
        assert np.sum(after == leaf_id) > 0.6 * np.sum(ids == leaf_id)  # and hold most of its points in the box


def _cylinder(radius, length, axis, n=3000, seed=0):
    """Front half of a cylinder (the part a camera on -z sees) at 0.6 m, along ``axis`` ("y" or "x")."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-length / 2, length / 2, n)
    phi = rng.uniform(np.pi, 2 * np.pi, n)  # facing the camera
    a, b = radius * np.cos(phi), radius * np.sin(phi)
    if axis == "y":
        return np.c_[a, t, 0.6 + b]
    return np.c_[t, a, 0.6 + b]


def test_stalk_like_finds_thin_upright_cylinders_only():
    from leafkit.fusion.select import stalk_like

    stalk = _cylinder(0.012, 0.3, "y")
    lying = _cylinder(0.012, 0.3, "x")  # a horizontal cylinder (e.g. a midrib seen end-on would not be upright)
    rng = np.random.default_rng(1)
    leaf = np.c_[rng.uniform(-0.04, 0.04, 3000), rng.uniform(-0.15, 0.15, 3000), 0.6 + rng.normal(0, 0.001, 3000)]
    thick = _cylinder(0.04, 0.3, "y")  # 8 cm across: not a corn stalk
    short = _cylinder(0.012, 0.03, "y")  # a stub about as long as wide
    P = np.r_[stalk, lying, leaf, thick, short]
    labels = np.repeat(np.arange(5), 3000)
    assert stalk_like(P, labels, 0.035).tolist() == [True, False, False, False, False]
    assert not stalk_like(P, labels, 0.0).any()  # off
    # tilted by 40 deg about z: beyond the default 25 deg from upright
    c, s = np.cos(np.radians(40)), np.sin(np.radians(40))
    tilted = (stalk - [0, 0, 0.6]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [0, 0, 0.6]
    assert stalk_like(tilted, np.zeros(3000, int), 0.035).tolist() == [False]
    assert stalk_like(tilted, np.zeros(3000, int), 0.035, max_axis_deg=45).tolist() == [True]


def test_a_stalk_in_front_of_a_grazing_leaf_is_not_chosen():
    """Tuning seed 276: a stalk at 0.40 m crosses the box of a leaf seen at 74 deg, 0.79 m away."""
    synth = pytest.importorskip("leafkit.synth")
    rig = CameraRig.thesis_d435i()
    f = synth.render_frame(276, noise=True)
    leaf = next(lf for lf in f.truth["leaves"] if lf["id"] == 122)

    def chosen_ids(**kw):
        e = fuse(f.depth_mm, [leaf["box"]], rig, **kw)[0]
        return f.depth_leaf.ravel()[e.intermediate["box_depth_index"]][e.intermediate["chosen"]], e

    before, _ = chosen_ids(stalk_max_width=0.0, level_power=0)
    assert np.mean(before == -1) > 0.9  # the stalk (no leaf id) wins the thesis's score
    truth = [s["rolling_angle_deg"] for s in leaf["segments"] if s["n_pixels"] > 400]
    # the stalk test alone, the level factor alone (an upright stalk is not level) and both (the default)
    for kw in ({"level_power": 0}, {"stalk_max_width": 0.0}, {}):
        after, est = chosen_ids(**kw)
        assert np.mean(after == 122) > 0.9
        assert min(abs(a - truth[0]) for a in est.angles_deg) < 3.0


def test_a_box_holding_only_a_stalk_is_empty_and_says_why():
    rig = CameraRig.thesis_d435i()
    H, W = rig.depth.height, rig.depth.width
    depth = np.zeros((H, W), np.uint16)
    # an upright cylinder of radius 12 mm at 0.5 m in front of nothing: columns 300-340 of rows 100-400
    u = np.arange(W)
    x = (u - 320) / 385.0 * 0.5
    inside = np.abs(x) < 0.012
    z = 0.5 - np.sqrt(np.clip(0.012**2 - x**2, 0, None))
    depth[100:400, inside] = np.round(z[inside] * 1000).astype(np.uint16)
    box = [250, 80, 420, 420]
    e = fuse(depth, [box], rig)[0]
    assert e.status == "empty" and "stalk-like" in e.reason
    e0 = fuse(depth, [box], rig, stalk_max_width=0.0)[0]
    assert e0.status == "ok"


def test_stalk_part_finds_a_stalk_joined_to_a_leaf_and_nothing_on_leaves():
    from leafkit.fusion.select import stalk_part

    rng = np.random.default_rng(2)
    stalk = _cylinder(0.012, 0.3, "y", n=3000)
    # a leaf growing out of the stalk: a 8 cm wide, 20 cm long strip, nearly horizontal, touching it
    n = 4000
    leaf = np.c_[rng.uniform(0.0, 0.2, n), rng.uniform(-0.04, 0.04, n) * 0.3, 0.6 + rng.uniform(-0.04, 0.04, n)]
    leaf[:, 0] -= 0.01  # its base runs into the stalk
    P = np.r_[stalk, leaf]
    part = stalk_part(P)
    assert part[:3000].mean() > 0.5  # most of the stalk, and the part above and below the leaf
    # of the leaf only its base inside the stalk's tube (1.75 cm around the fitted line, near x = z - 0.6 = 0)
    axis_dist = np.hypot(leaf[:, 0], leaf[:, 2] - 0.6)
    assert part[3000:].mean() < 0.08 and not part[3000:][axis_dist > 0.03].any()
    assert not stalk_part(P, max_width=0.0).any()
    # a leaf face-on standing upright (8 cm wide, 30 cm long) is wider than the tube: no stalk in it
    upright = np.c_[rng.uniform(-0.04, 0.04, n), rng.uniform(-0.15, 0.15, n), 0.6 + rng.normal(0, 0.001, n)]
    assert not stalk_part(upright).any()
    # a stub as long as it is wide is no stalk, and a lying cylinder is not upright
    assert not stalk_part(np.r_[_cylinder(0.012, 0.05, "y"), leaf]).any()
    assert not stalk_part(np.r_[_cylinder(0.012, 0.3, "x"), leaf]).any()


def _chosen_ids(seed, leaf_id, noise=False, **kw):
    synth = pytest.importorskip("leafkit.synth")
    rig = CameraRig.thesis_d435i()
    f = synth.render_frame(seed, noise=noise)
    leaf = next(lf for lf in f.truth["leaves"] if lf["id"] == leaf_id)
    e = fuse(f.depth_mm, [leaf["box"]], rig, **kw)[0]
    return f.depth_leaf.ravel()[e.intermediate["box_depth_index"]][e.intermediate["chosen"]]


def test_a_stalk_joined_to_a_nearer_leaf_no_longer_wins_the_box():
    """Tuning seed 219, leaf 42 (exact depth): a nearer leaf and the stalk it grows from are one DBSCAN
    cluster spanning the box (coverage 0.67); without the stretch of stalk it covers 0.20."""
    before = _chosen_ids(219, 42, stalk_part_points=0)
    after = _chosen_ids(219, 42)
    assert np.mean(before == 42) < 0.1 and np.mean(before == -1) > 0.3
    assert np.mean(after == 42) > 0.95
