"""AP@0.5 with all-point interpolation on hand-made precision/recall cases."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.detect.metrics import average_precision, evaluate_detections
from leafkit.errors import InvalidParameter

BOX = np.array([[10.0, 10, 50, 30]])
OTHER = np.array([[100.0, 100, 140, 120]])


def test_perfect_detections_give_ap_one():
    m = evaluate_detections([BOX, OTHER], [np.array([0.9]), np.array([0.8])], [BOX, OTHER])
    assert m.ap50 == pytest.approx(1.0)
    assert (m.precision, m.recall) == (1.0, 1.0)


def test_ranked_tp_fp_tp():
    # Ranked: TP (0.9), FP (0.8, image 1 at the wrong place), TP (0.7).
    # precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1 -> envelope: 1 on (0, .5], 2/3 on (.5, 1].
    preds = [BOX, np.concatenate([OTHER + 300, OTHER])]
    scores = [np.array([0.9]), np.array([0.8, 0.7])]
    m = evaluate_detections(preds, scores, [BOX, OTHER])
    assert m.ap50 == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
    # At score >= 0.75: 2 detections, one right -> P = 1/2, R = 1/2.
    m = evaluate_detections(preds, scores, [BOX, OTHER], score_threshold=0.75)
    assert (m.precision, m.recall) == (0.5, 0.5)


def test_envelope_differs_from_raw_curve():
    # FP first, then two TPs: precision 0, 1/2, 2/3 -> envelope 2/3 everywhere -> AP 2/3.
    gt = np.array([[0.0, 0, 10, 10], [20.0, 0, 30, 10]])
    preds = np.array([[50.0, 50, 60, 60], [0.0, 0, 10, 10], [20.0, 0, 30, 10]])
    m = evaluate_detections([preds], [np.array([0.9, 0.8, 0.7])], [gt])
    assert m.ap50 == pytest.approx(2 / 3)


def test_duplicate_detection_is_a_false_positive():
    preds = np.concatenate([BOX, BOX + 1])
    m = evaluate_detections([preds], [np.array([0.9, 0.8])], [BOX], score_threshold=0.0)
    assert m.ap50 == pytest.approx(1.0)  # the duplicate comes after full recall
    assert m.precision == pytest.approx(0.5)


def test_iou_threshold_is_inclusive_at_half():
    # Same height, shifted by a third of the width: IoU = (2/3) / (4/3) = 0.5 exactly.
    gt = np.array([[0.0, 0, 30, 10]])
    pred = np.array([[10.0, 0, 40, 10]])
    assert evaluate_detections([pred], [np.array([0.9])], [gt]).ap50 == pytest.approx(1.0)
    pred = np.array([[10.5, 0, 40.5, 10]])
    assert evaluate_detections([pred], [np.array([0.9])], [gt]).ap50 == 0.0


def test_missed_boxes_cap_recall():
    m = evaluate_detections([BOX, np.zeros((0, 4))], [np.array([0.9]), np.zeros(0)], [BOX, OTHER])
    assert m.ap50 == pytest.approx(0.5)
    assert m.recall == 0.5 and m.n_ground_truth == 2 and m.n_images == 2


def test_no_detections_and_no_truth():
    assert average_precision(np.zeros(0), np.zeros(0)) == 0.0
    m = evaluate_detections([np.zeros((0, 4))], [np.zeros(0)], [BOX])
    assert m.ap50 == 0.0 and m.precision == 0.0 and m.recall == 0.0


def test_all_point_against_explicit_integral():
    # Random ranked curves: AP equals the integral of the envelope evaluated on a fine recall grid.
    rng = np.random.default_rng(3)
    tp = rng.random(50) < 0.6
    n_gt = tp.sum() + 5
    rec = np.cumsum(tp) / n_gt
    prec = np.cumsum(tp) / np.arange(1, 51)
    grid = np.linspace(0, 1, 200_001)[1:]
    env = np.array([prec[rec >= r].max() if np.any(rec >= r) else 0.0 for r in grid[::50]])
    approx = env.mean()
    assert average_precision(rec, prec) == pytest.approx(approx, abs=2e-3)


def test_mismatched_lengths_raise():
    with pytest.raises(InvalidParameter, match="same images"):
        evaluate_detections([BOX], [np.array([0.9])], [BOX, OTHER])


def test_a_data_set_not_split_into_images_is_refused_not_read_row_by_row():
    two = np.concatenate([BOX, OTHER])
    # (2, 4) arrays without the per-image list: each row would have been one image, AP 0 instead of 1
    with pytest.raises(InvalidParameter, match=r"pred_boxes\[0\] must be an \(N, 4\) array .*one array per image"):
        evaluate_detections(two[::-1], np.array([0.9, 0.8]), two)
    assert evaluate_detections([two[::-1]], [np.array([0.9, 0.8])], [two]).ap50 == 1.0


@pytest.mark.parametrize("scores, match", [
    ([np.array([0.9])], r"pred_scores\[0\] must be 2 finite scores"),  # would drop a box
    ([np.array([0.9, 0.8, 0.7])], r"pred_scores\[0\] must be 2 finite scores"),
    ([np.array([0.9, np.nan])], "NaN"),
    ([["a", "b"]], "must be numbers"),
])
def test_one_score_per_box(scores, match):
    two = np.concatenate([BOX, OTHER])
    with pytest.raises(InvalidParameter, match=match):
        evaluate_detections([two], scores, [two])


@pytest.mark.parametrize("kwargs, match", [
    ({"iou_threshold": 50}, r"iou_threshold must be a number in \(0, 1\]"),  # a percentage: AP 0 before
    ({"iou_threshold": 0}, "iou_threshold"), ({"iou_threshold": "0.5"}, "iou_threshold"),
    ({"score_threshold": 25}, r"score_threshold must be a number in \[0, 1\]"),
])
def test_thresholds_are_fractions(kwargs, match):
    with pytest.raises(InvalidParameter, match=match):
        evaluate_detections([BOX], [np.array([0.9])], [BOX], **kwargs)


def test_average_precision_wants_matching_fractions():
    with pytest.raises(InvalidParameter, match="one value per ranked detection"):
        average_precision([0.5, 1.0], [1.0])
    with pytest.raises(InvalidParameter, match=r"recall must be fractions in \[0, 1\] \(not percentages\)"):
        average_precision([50, 100], [100, 100])
    with pytest.raises(InvalidParameter, match="precision"):
        average_precision([0.5, 1.0], [np.nan, 1.0])
    assert average_precision([0.5, 1.0], [1.0, 1.0]) == 1.0
