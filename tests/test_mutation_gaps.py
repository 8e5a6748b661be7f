"""Tests written from a hand mutation-testing pass: each one kills a mutant that the rest of the suite let live.

Every expected value comes from outside the code under test: a hand-worked number, a rule stated in a
docstring or in the firmware, a brute-force loop or a finite-difference derivative.  The mutant each test
kills is named in its docstring.
"""

from __future__ import annotations

import binascii
import math

import numpy as np
import pytest
import torch

from leafkit import evaluate, sizing, units
from leafkit.camera import CameraModel, CameraRig, _distort, _distort_jacobian, make_transform, rotation_about
from leafkit.detect.boxes import batched_nms, box_iou, clip_boxes
from leafkit.detect.metrics import evaluate_detections
from leafkit.device.gps import Fix
from leafkit.device.protocol import MAX_LINE, ErrorCode, ProtocolError, decode_command, decode_reply, encode_command
from leafkit.device.samplelog import SampleLog
from leafkit.errors import InvalidParameter
from leafkit.fusion.angles import mean_direction_angle
from leafkit.fusion.grasp import grasp_points
from leafkit.fusion.points import check_boxes, frame_points, points_in_boxes
from leafkit.fusion.select import choose_cluster, stalk_like

# --------------------------------------------------------------------------- sizing (chapter 2)


def test_component_choice_is_the_cheapest_adequate_part_whatever_the_catalogue_order():
    """Kills: choose() walking the catalogue in file order instead of by rating.

    data/components.yaml lists the thesis's 191 ozf solenoid *before* the 80 and 140 ozf ones, so the
    thesis choice comes out right either way; the rejected parts show whether the cheaper ones were tried.
    """
    r = sizing.size()
    rejected = dict(r.solenoid.rejected)
    need_ozf = units.n_to_ozf(r.punch_force_N)  # 154.5 ozf, thesis 2.2.1
    assert set(rejected) == {"open-frame push solenoid, 12 V, 20 W", "tubular push solenoid, 12 V, 36 W"}
    assert rejected["tubular push solenoid, 12 V, 36 W"] == pytest.approx(140 / need_ozf)
    # a catalogue given largest first: the smallest part with margin >= 1.5 is the 3.0 one
    cat = [sizing.Component("stepper", n, v, "test") for n, v in (("big", 9.0), ("mid", 3.0), ("small", 1.0))]
    ch = sizing.choose("stepper", 2.0, cat, 1.5)
    assert ch.component.name == "mid" and ch.margin == 1.5
    assert ch.rejected == (("small", 0.5),)


def test_a_part_at_exactly_the_minimum_margin_is_accepted():
    """Kills: ``margin > min_margin`` for ``>=`` (the docstring: rating / required >= min_margin)."""
    cat = [sizing.Component("solenoid", "exact", 2.4, "test"), sizing.Component("solenoid", "bigger", 5.0, "test")]
    ch = sizing.choose("solenoid", 2.0, cat, 1.2)  # 2.4 / 2.0 == 1.2 exactly in binary floating point
    assert ch.component.name == "exact" and ch.rejected == ()


@pytest.mark.parametrize("kind, required, margin, word", [
    ("solenoid", 0, 1.2, "required solenoid rating"),  # was a ZeroDivisionError
    ("solenoid", -5, 1.2, "required solenoid rating"),  # was "no component" without a word
    ("solenoid", float("nan"), 1.2, "required solenoid rating"),
    ("solenoid", 10**400, 1.2, "required solenoid rating"),
    ("solenoid", 2.0, 0, "min_margin"),
    ("solnoid", 2.0, 1.2, "kind must be one of solenoid, stepper"),  # a misspelt kind found nothing
])
def test_component_choice_refuses_what_it_cannot_choose_for(kind, required, margin, word):
    cat = [sizing.Component("solenoid", "exact", 2.4, "test")]
    with pytest.raises(InvalidParameter, match=word):
        sizing.choose(kind, required, cat, margin)
    assert sizing.choose("stepper", 2.0, cat, 1.2).component is None  # none of that kind: no component


def test_sensitivity_labels_the_thickness_cases_correctly():
    """Kills: swapped 'mean - sd' / 'mean + sd' labels.  Table 2.1: 127.82 um +- 9.12 um."""
    df = sizing.force_sensitivity()
    by_case = df.groupby("thickness_case")["thickness_um"].unique()
    assert by_case["mean - sd"].tolist() == pytest.approx([127.82 - 9.12])
    assert by_case["mean"].tolist() == pytest.approx([127.82])
    assert by_case["mean + sd"].tolist() == pytest.approx([127.82 + 9.12])


def test_torque_grid_has_frictions_on_rows_and_masses_on_columns():
    """Kills: the grid transposed.  Each cell is Eq. 2.2, M = 2/3 mu m g r, worked out by hand."""
    mu, m = [0.3, 0.492], [0.5, 0.71, 1.0]
    grid = sizing.torque_grid(mu, m)
    assert grid.shape == (2, 3)
    for i, f in enumerate(mu):
        for j, mass in enumerate(m):
            assert grid[i, j] == pytest.approx(2 / 3 * f * mass * 9.80665 * 0.1)


def test_metre_millimetre_conversions():
    """Kills: m_to_mm multiplying by 1e-3."""
    assert units.m_to_mm(0.02) == pytest.approx(20.0)  # the thesis's 20 mm sample disc
    assert units.mm_to_m(20.0) == pytest.approx(0.02)


# --------------------------------------------------------------------------- detection metrics and boxes


def test_a_detection_scored_exactly_at_the_threshold_is_in_the_operating_point():
    """Kills: ``scores > score_threshold`` (the docstring: detections with score >= score_threshold)."""
    gt = [np.array([[0.0, 0.0, 10.0, 10.0]])]
    m = evaluate_detections([gt[0].copy()], [np.array([0.5])], gt, score_threshold=0.5)
    assert m.precision == 1.0 and m.recall == 1.0 and m.f1 == 1.0


def test_a_duplicate_of_a_matched_box_is_a_false_positive_even_if_it_overlaps_another():
    """Kills: matching a detection to the best *unmatched* ground truth (COCO-like) instead of the
    best-overlapping one, which must then be free (PASCAL VOC, the rule metrics.py states).

    GT A = [0,0,10,10], GT B = [2,0,12,10].  Detection 1 = A (IoU 1).  Detection 2 = [0.5,0,10.5,10]:
    IoU with A = 95/105, with B = 85/115 >= 0.5, but its best box A is taken -> FP.  Ranked TP, FP with
    2 ground-truth boxes: recall 0.5 at precision 1, then nothing: AP = 0.5 by hand.
    """
    gt = [np.array([[0.0, 0.0, 10.0, 10.0], [2.0, 0.0, 12.0, 10.0]])]
    pred = [np.array([[0.0, 0.0, 10.0, 10.0], [0.5, 0.0, 10.5, 10.0]])]
    m = evaluate_detections(pred, [np.array([0.9, 0.8])], gt, score_threshold=0.0)
    assert m.ap50 == pytest.approx(0.5)
    assert m.precision == pytest.approx(0.5) and m.recall == pytest.approx(0.5)


def _nms_by_hand(boxes, scores, thr):
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    keep = []
    for i in order:
        if all(float(box_iou(boxes[i : i + 1], boxes[k : k + 1])) <= thr for k in keep):
            keep.append(i)
    return keep


def test_batched_nms_never_lets_one_class_suppress_another():
    """Kills: a class offset smaller than the boxes' extent (boxes of class 1 shifted onto class 0's).

    Reference: plain greedy NMS run on each class separately.
    """
    boxes = torch.tensor([[50.0, 50.0, 100.0, 100.0], [0.0, 0.0, 50.0, 50.0], [52.0, 52.0, 100.0, 100.0],
                          [0.0, 0.0, 49.0, 50.0]])  # fmt: skip
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6])
    classes = torch.tensor([0, 1, 0, 1])
    expect = []
    for c in (0, 1):
        idx = [i for i in range(4) if int(classes[i]) == c]
        kept = _nms_by_hand(boxes[idx], scores[idx].tolist(), 0.5)
        expect += [idx[k] for k in kept]
    got = batched_nms(boxes, scores, classes, 0.5).tolist()
    assert sorted(got) == sorted(expect) == [0, 1]


def test_clip_boxes_uses_width_for_x_and_height_for_y():
    """Kills: y clipped to the width.  A non-square image tells the two apart."""
    out = clip_boxes(torch.tensor([[-5.0, -5.0, 300.0, 300.0], [10.0, 150.0, 150.0, 90.0]]), 200, 100)
    assert out.tolist() == [[0.0, 0.0, 200.0, 100.0], [10.0, 100.0, 150.0, 90.0]]


# --------------------------------------------------------------------------- camera


def test_scaled_camera_follows_the_pixel_centre_rule_in_both_axes():
    """Kills: the cy shift computed with sx.  A resize by (sx, sy) maps a pixel centre u to
    (u + 0.5) sx - 0.5 (and v likewise with sy); checked on a non-uniform resize."""
    cam = CameraModel(K=[[600.0, 0.0, 330.0], [0.0, 610.0, 250.0], [0.0, 0.0, 1.0]], size=(640, 480))
    small = cam.scaled((320, 120))  # sx = 0.5, sy = 0.25
    P = np.array([[0.1, -0.05, 1.0], [-0.2, 0.15, 2.0]])
    uv = cam.project(P)
    expect = np.stack([(uv[:, 0] + 0.5) * 0.5 - 0.5, (uv[:, 1] + 0.5) * 0.25 - 0.5], axis=1)
    np.testing.assert_allclose(small.project(P), expect, atol=1e-9)


def test_distortion_jacobian_matches_finite_differences():
    """Kills: wrong tangential terms in the Jacobian the Newton polish of undistort() uses (an error there
    only slows convergence, so round-trip tests miss it).  Reference: central differences of _distort."""
    d = np.array([-0.43, 0.2, 0.011, -0.007, -0.05, 0.02, 0.01, 0.003])
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.5, 0.5, (50, 2))
    h = 1e-6
    J = np.stack(_distort_jacobian(xy[:, 0], xy[:, 1], d), axis=-1).reshape(-1, 2, 2)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        num = (_distort(xy + e, d) - _distort(xy - e, d)) / (2 * h)  # column k: d(xd, yd) / d(x or y)
        np.testing.assert_allclose(J[:, :, k], num, atol=1e-7)


def test_depth_points_in_colour_frame_are_the_same_with_and_without_pixels():
    """Kills: the return_pixels branch applying the inverse extrinsic.  Reference: R p + t by hand."""
    T = make_transform(rotation_about("y", 7.0), [0.015, -0.002, 0.004])
    cam = CameraModel(K=[[385.0, 0.0, 32.0], [0.0, 385.0, 24.0], [0.0, 0.0, 1.0]], size=(64, 48))
    rig = CameraRig(color=cam, depth=cam, T_depth_to_color=T)
    depth = np.full((48, 64), 0.8)
    pts_d, px = cam.depth_to_points(depth, return_pixels=True)
    expect = pts_d @ T[:3, :3].T + T[:3, 3]
    with_px, px2 = rig.depth_points_in_color(depth, return_pixels=True)
    np.testing.assert_allclose(with_px, expect, atol=1e-12)
    np.testing.assert_allclose(rig.depth_points_in_color(depth), expect, atol=1e-12)
    assert np.array_equal(px, px2)


# --------------------------------------------------------------------------- fusion: points in boxes


def _exact_rig(K_color=None):
    """A rig whose pixels project exactly (powers of two): depth pixel (u, v) at 0.5 m -> colour (u, v)."""
    K = [[128.0, 0.0, 32.0], [0.0, 128.0, 32.0], [0.0, 0.0, 1.0]]
    depth = CameraModel(K=K, size=(64, 64))
    color = CameraModel(K=K if K_color is None else K_color, size=(64, 64))
    return CameraRig(color=color, depth=depth)


def test_box_edges_follow_the_pixel_centre_convention_exactly():
    """Kills: ``u <= x2 - 0.5`` for ``<``.  The module's rule: a point is in the box when
    x1 - 0.5 <= u < x2 - 0.5 (and in v).  Box [10.5, 10.5, 20.5, 20.5] holds columns/rows 10..19."""
    rig = _exact_rig()
    bp = points_in_boxes(np.full((64, 64), 0.5), [[10.5, 10.5, 20.5, 20.5]], rig, max_depth=1.0)[0]
    cols, rows = bp.index % 64, bp.index // 64
    assert bp.n == 100
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (10, 19, 10, 19)
    np.testing.assert_array_equal(bp.uv, np.stack([cols, rows], axis=1).astype(float))


def test_a_point_exactly_at_max_depth_is_kept():
    """Kills: ``z < max_depth`` in the box kernel and in frame_points (the docstring: depth at most max_depth)."""
    rig = _exact_rig()
    depth = np.full((64, 64), 0.5)
    assert points_in_boxes(depth, [[0, 0, 64, 64]], rig, max_depth=0.5)[0].n == 64 * 64
    idx, pts_d, _ = frame_points(depth, rig, 0.5)
    assert idx.size == 64 * 64 and np.allclose(pts_d[:, 2], 0.5)


def test_points_in_boxes_with_a_skewed_colour_camera_match_eq_4_8_by_hand():
    """Kills: the pinhole pre-selection dropping the skew term (with no distortion its margin is 1 px,
    while a skew of 16 moves pixels by up to 4 px).  Reference: u = fx x/z + skew y/z + cx by hand."""
    rig = _exact_rig(K_color=[[128.0, 16.0, 32.0], [0.0, 128.0, 32.0], [0.0, 0.0, 1.0]])
    depth = np.full((64, 64), 0.5)
    box = np.array([10.0, 0.0, 20.0, 12.0])
    v, u = np.mgrid[0:64, 0:64]
    x, y = (u - 32) / 128, (v - 32) / 128  # x/z, y/z of each depth pixel
    uc, vc = 128 * x + 16 * y + 32, 128 * y + 32
    inside = (uc >= box[0] - 0.5) & (uc < box[2] - 0.5) & (vc >= box[1] - 0.5) & (vc < box[3] - 0.5)
    bp = points_in_boxes(depth, [box], rig, max_depth=1.0)[0]
    assert bp.n == int(inside.sum()) > 0
    assert np.array_equal(np.sort(bp.index), np.flatnonzero(inside.ravel()))


def test_zero_width_boxes_are_refused():
    """Kills: ``x2 < x1`` for ``x2 <= x1`` (the docstring: x1 < x2 and y1 < y2)."""
    with pytest.raises(InvalidParameter, match="x1 < x2"):
        check_boxes([[5.0, 5.0, 5.0, 10.0]])
    with pytest.raises(InvalidParameter, match="x1 < x2"):
        check_boxes([[5.0, 5.0, 8.0, 5.0]])


# --------------------------------------------------------------------------- fusion: angles, clusters, grasp


def test_mean_direction_angle_uses_the_weights():
    """Kills: weights ignored.  Normals y (weight 1) and x (weight 3): mean direction (3, 1, 0), whose
    angle to y is atan2(3, 1) = 71.57 deg; unweighted it would be 45 deg."""
    n = np.array([[0.0, 2.0, 0.0], [1.0, 0.0, 0.0]])  # lengths differ: the normals are made unit first
    assert mean_direction_angle(n, weights=[1.0, 3.0]) == pytest.approx(math.degrees(math.atan2(3, 1)))
    assert mean_direction_angle(n) == pytest.approx(45.0)


def test_grasp_point_is_the_mean_of_the_biggest_cluster():
    """Kills: keeping the cluster of the first point instead of the biggest one.  Reference: by hand."""
    P = np.array([[0.0, 0, 1], [0.1, 0, 1], [1.0, 0, 1], [1.2, 0, 1], [1.4, 0, 1], [5.0, 5, 5]])
    comp = np.zeros(6, int)
    labels = np.array([0, 0, 1, 1, 1, -1])  # the first point's cluster (0) is the smaller one
    grasp, sizes, keep, best = grasp_points(P, comp, 1, lambda mask: labels[mask])
    assert sizes.tolist() == [3] and best == 0
    np.testing.assert_allclose(grasp[0], [1.2, 0.0, 1.0])
    assert keep.tolist() == [-1, -1, 0, 0, 0, -1]


def test_no_grasp_point_when_every_point_is_noise():
    """Kills: ``best`` = 0 when no component has a cluster (the docstring: -1 when none)."""
    P = np.random.default_rng(0).normal(size=(10, 3))
    grasp, sizes, keep, best = grasp_points(P, np.array([0] * 5 + [1] * 5), 2, lambda mask: -np.ones(mask.sum(), int))
    assert best == -1 and sizes.tolist() == [0, 0] and np.isnan(grasp).all() and (keep == -1).all()


def test_a_cluster_of_exactly_min_size_points_may_be_chosen():
    """Kills: ``sizes > min_size`` (the docstring: clusters with *fewer* than min_size points are never chosen)."""
    P = np.array([[0.0, 0.0, 1.0]] * 5 + [[0.0, 0.0, 3.0]] * 3)
    lab = np.array([0] * 5 + [1] * 3)
    assert choose_cluster(P, lab, min_size=5).label == 0
    assert choose_cluster(P, lab, min_size=6).label == -1


def test_cluster_distance_is_measured_from_the_viewpoint():
    """Kills: the viewpoint ignored (distance from the origin).  Two equal clusters; from (0, 0, 2) the one
    at z = 2.1 is nearer than the one at z = 1.0.  Distances by hand: 0.1 and 1.0."""
    P = np.array([[0.0, 0.0, 1.0]] * 4 + [[0.0, 0.0, 2.1]] * 4)
    lab = np.array([0] * 4 + [1] * 4)
    ch = choose_cluster(P, lab, viewpoint=(0.0, 0.0, 2.0))
    assert ch.label == 1
    np.testing.assert_allclose(ch.distances, [1.0, 0.1], atol=1e-12)
    assert choose_cluster(P, lab).label == 0  # from the camera origin the z = 1 cluster is nearer


def test_a_short_upright_patch_is_not_a_stalk():
    """Kills: dropping "at least twice as long as it is wide" from stalk_like.

    Upright 3 cm x 2 cm patch: narrow enough, but only 1.5x as long as wide -> not a stalk.  Positive
    control: a 30 cm x 2 cm upright strip is one.
    """
    rng = np.random.default_rng(0)
    patch = np.c_[rng.uniform(-0.01, 0.01, 2000), rng.uniform(-0.015, 0.015, 2000), np.full(2000, 0.5)]
    strip = np.c_[rng.uniform(-0.01, 0.01, 2000), rng.uniform(-0.15, 0.15, 2000), np.full(2000, 0.6)]
    out = stalk_like(np.r_[patch, strip], np.r_[np.zeros(2000, int), np.ones(2000, int)])
    assert out.tolist() == [False, True]


# --------------------------------------------------------------------------- device protocol and sample log


def _framed(body: str) -> bytes:
    """A line framed by hand: CRC-16/XMODEM (binascii.crc_hqx, start 0) over the body, 4 upper-case hex."""
    return b"$" + body.encode() + b"*" + f"{binascii.crc_hqx(body.encode(), 0):04X}".encode() + b"\n"


def test_a_line_of_exactly_max_line_bytes_is_legal_and_one_more_is_not():
    """Kills: the command length checked with the line end counted, and the decoder accepting 97 bytes.
    ee_core.h: kMaxLine = 96 bytes of a line without its end."""
    assert MAX_LINE == 96
    arg = "x" * (96 - len("$1 STATUS *0000"))
    line = encode_command(1, "STATUS", arg)
    assert len(line) == 97 and line.endswith(b"\n")  # 96 bytes + the line end
    assert decode_command(line).args == (arg,)
    with pytest.raises(ProtocolError) as exc:
        encode_command(1, "STATUS", arg + "x")
    assert exc.value.code == ErrorCode.BAD_FRAME
    long = _framed("1 STATUS " + arg + "x")
    assert len(long) == 98
    with pytest.raises(ProtocolError) as exc:
        decode_command(long)
    assert exc.value.code == ErrorCode.BAD_FRAME


def test_filled_and_unc_fields_are_hex_masks_as_the_firmware_prints_them():
    """Kills: hex fields read as decimal.  ee_core.cpp prints ``filled=%lX unc=%lX``."""
    r = decode_reply(_framed("0 OK STATUS tray=3 hole=5 filled=1A unc=10 homed=1"))
    assert r.int("filled") == 0x1A == 26 and r.int("unc") == 16 and r.int("hole") == 5 and r.int("tray") == 3


def test_an_err_reply_without_a_name_is_a_bad_frame():
    """Kills: ``ERR code`` with no NAME accepted by the length check (it then fails with an IndexError)."""
    with pytest.raises(ProtocolError) as exc:
        decode_reply(_framed("5 ERR 6"))
    assert exc.value.code == ErrorCode.BAD_FRAME


FIX = Fix(state="ok", quality=4, lat=40.1, lon=-88.2, alt=220.0, age_s=0.0)


def test_a_tray_reported_with_another_hole_count_opens_a_new_run(tmp_path):
    """Kills: open_run matching on the tray counter alone."""
    with SampleLog(tmp_path / "s.sqlite", durable=False) as log:
        a = log.open_run("sim://", 1, 20)
        b = log.open_run("sim://", 1, 10)
        assert b["id"] != a["id"] and b["holes"] == 10
        assert log.run(a["id"])["ended_utc"] is not None and [r["id"] for r in log.open_runs()] == [b["id"]]
        log.intent(b["id"], 10, FIX)
        with pytest.raises(InvalidParameter, match="from 1 to 10"):
            log.intent(b["id"], 11, FIX)


def test_targets_taken_counts_live_samples_of_this_key_only(tmp_path):
    """Kills: another key's targets counted (no prefix check), and intent rows left out (the docstring:
    intent, stored or flagged)."""
    with SampleLog(tmp_path / "s.sqlite", durable=False) as log:
        run = log.open_run("sim://", 1, 20)["id"]
        log.intent(run, 1, FIX, target="aaaa#1")  # intent only: the punch may have happened
        log.confirm(log.intent(run, 2, FIX, target="aaaa#2"))
        log.abort(log.intent(run, 3, FIX, target="aaaa#3"), "not punched")
        log.confirm(log.intent(run, 4, FIX, target="bbbb#7"))  # another targets file, same key length
        assert log.targets_taken("aaaa") == {1, 2}
        assert log.targets_taken("bbbb") == {7}


# --------------------------------------------------------------------------- evaluation rules (chapter 5)


def test_box_match_at_exactly_the_iou_threshold():
    """Kills: ``iou > threshold`` (the docstring: a pair *below* the threshold is not a match).
    [0,0,10,10] and [0,0,10,5]: IoU = 50 / 100 = 0.5 exactly."""
    a = evaluate.match_boxes([[0, 0, 10, 10]], [[0, 0, 10, 5]], 0.5)
    assert a.pairs.tolist() == [[0, 0]] and a.scores.tolist() == [0.5]


def test_angle_match_at_exactly_the_gate():
    """Kills: ``diff < max_error_deg`` (the docstring: pairs *further apart* than that are unmatched)."""
    a = evaluate.match_angles([10.0], [12.5], max_error_deg=2.5)
    assert a.pairs.tolist() == [[0, 0]]
    assert evaluate.match_angles([10.0], [12.75], max_error_deg=2.5).pairs.size == 0


def test_a_leaf_exactly_at_the_distance_limit_is_scored():
    """Kills: ``distance >= max`` (the docstring: far means above max_distance_m)."""
    assert evaluate.leaf_exclusion({"distance_m": 0.75}, max_distance_m=0.75) is None
    assert evaluate.leaf_exclusion({"distance_m": 0.76}, max_distance_m=0.75) == "far"


def test_table_error_is_computed_minus_truth_like_the_bias():
    """Kills: error_deg = truth - computed.  bias() is mean(computed - measured); the table's error column
    must have that sign so its mean is the bias (here +3 and -1 deg by hand: bias +1)."""
    truth = {"leaves": [{"box": [0, 0, 10, 10], "target": True,
                         "segments": [{"index": 0, "rolling_angle_deg": 30.0}, {"index": 1, "rolling_angle_deg": 70.0}]}]}  # fmt: skip
    fm = evaluate.match_frame([{"angles_deg": [33.0, 69.0], "status": "ok"}], [[0, 0, 10, 10]], truth)
    table, met = evaluate.summarize_matches([fm], n_resamples=200)
    assert sorted(table["error_deg"].tolist()) == [-1.0, 3.0]
    assert met["bias_deg"] == pytest.approx(1.0) == table["error_deg"].mean()
