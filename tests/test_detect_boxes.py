"""IoU and NMS of leafkit.detect.boxes against brute-force references."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from leafkit.detect.boxes import (
    batched_nms,
    box_iou,
    cxcywh_to_xyxy,
    elementwise_iou,
    nms,
    wh_iou,
    xyxy_to_cxcywh,
)


def _iou_ref(a, b):
    """IoU of one pair of boxes, the textbook formula."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _random_boxes(rng, n, scale=100.0):
    xy = rng.uniform(0, scale, (n, 2))
    wh = rng.uniform(1, scale / 2, (n, 2))
    return np.concatenate([xy, xy + wh], 1)


def _nms_ref(boxes, scores, thr):
    """The textbook greedy loop, one box at a time."""
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    keep = []
    for i in order:
        if all(_iou_ref(boxes[i], boxes[j]) <= thr for j in keep):
            keep.append(i)
    return keep


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 12), m=st.integers(1, 12))
def test_box_iou_matches_pairwise_formula(seed, n, m):
    rng = np.random.default_rng(seed)
    a, b = _random_boxes(rng, n), _random_boxes(rng, m)
    got = box_iou(torch.tensor(a), torch.tensor(b)).numpy()
    ref = np.array([[_iou_ref(x, y) for y in b] for x in a])
    np.testing.assert_allclose(got, ref, atol=1e-9)
    np.testing.assert_allclose(elementwise_iou(torch.tensor(a), torch.tensor(a)).numpy(), 1.0, atol=1e-9)


def test_iou_by_rasterising():
    """An independent check of the formula: count covered pixels of integer boxes."""
    a, b = np.array([2, 3, 12, 9.0]), np.array([5, 1, 15, 7.0])
    grid = np.zeros((20, 20, 2), bool)
    grid[3:9, 2:12, 0] = True
    grid[1:7, 5:15, 1] = True
    inter, union = (grid[..., 0] & grid[..., 1]).sum(), (grid[..., 0] | grid[..., 1]).sum()
    assert box_iou(torch.tensor(a[None]), torch.tensor(b[None])).item() == pytest.approx(inter / union)


def test_giou_is_negative_for_distant_boxes_and_equals_iou_when_nested():
    a = torch.tensor([[0.0, 0, 10, 10]])
    far = torch.tensor([[20.0, 0, 30, 10]])
    inner = torch.tensor([[2.0, 2, 8, 8]])
    assert elementwise_iou(a, far, giou=True).item() == pytest.approx(-1 / 3)
    assert elementwise_iou(a, inner, giou=True).item() == pytest.approx(elementwise_iou(a, inner).item())


def test_wh_iou_is_iou_of_centred_boxes():
    wh1, wh2 = torch.tensor([[10.0, 4.0], [3.0, 3.0]]), torch.tensor([[4.0, 10.0]])
    centred = lambda wh: torch.cat([-wh / 2, wh / 2], 1)  # noqa: E731
    torch.testing.assert_close(wh_iou(wh1, wh2), box_iou(centred(wh1), centred(wh2)))


def test_format_round_trip():
    b = torch.tensor([[1.0, 2.0, 5.0, 9.0]])
    torch.testing.assert_close(cxcywh_to_xyxy(xyxy_to_cxcywh(b)), b)
    torch.testing.assert_close(xyxy_to_cxcywh(b), torch.tensor([[3.0, 5.5, 4.0, 7.0]]))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 40), thr=st.sampled_from([0.0, 0.3, 0.5, 0.7, 0.95]))
def test_nms_matches_brute_force(seed, n, thr):
    rng = np.random.default_rng(seed)
    boxes = _random_boxes(rng, n, scale=60.0)
    # Rounded scores so that ties happen and the tie order is tested too.
    scores = np.round(rng.uniform(0, 1, n), 1)
    got = nms(torch.tensor(boxes), torch.tensor(scores), thr).tolist()
    assert got == _nms_ref(boxes, scores, thr)


@pytest.mark.parametrize("dtype", [torch.int32, torch.int64])
def test_integer_boxes_give_the_float_answer(dtype):
    """Integer boxes (pixels) as their float64 values: an int32 area of a 50 000 px box wrapped negative,
    IoU came out -1.39 and NMS kept the duplicate."""
    rng = np.random.default_rng(7)
    b = np.round(_random_boxes(rng, 9, scale=60_000.0))
    bi, bf = torch.tensor(b).to(dtype), torch.tensor(b)
    torch.testing.assert_close(box_iou(bi, bi), box_iou(bf, bf))
    torch.testing.assert_close(elementwise_iou(bi, bi.flip(0), giou=True), elementwise_iou(bf, bf.flip(0), giou=True))
    twice = torch.cat([bi, bi])
    scores = torch.linspace(1, 0.1, len(twice))
    assert nms(twice, scores, 0.5).tolist() == _nms_ref(np.concatenate([b, b]), scores.numpy(), 0.5)
    assert len(nms(twice, scores, 0.5)) <= len(b)  # every duplicate is suppressed


def test_batched_nms_keeps_overlapping_boxes_of_other_classes():
    boxes = torch.tensor([[0.0, 0, 10, 10], [0.5, 0.5, 10, 10], [0, 0, 10, 10.5]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    classes = torch.tensor([0, 0, 1])
    assert batched_nms(boxes, scores, classes, 0.5).tolist() == [0, 2]
    assert nms(boxes, scores, 0.5).tolist() == [0]


def test_box_utilities_refuse_bad_input_in_one_line():
    from leafkit.detect.boxes import clip_boxes
    from leafkit.errors import LeafkitError

    good = torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 5.0, 15.0, 15.0]])
    scores = torch.tensor([0.9, 0.8])
    cases = [
        (lambda: nms(good[:, :3], scores, 0.5), "shape (N, 4)"),
        (lambda: nms(good.numpy(), scores, 0.5), "torch tensor"),
        (lambda: nms(good, scores[:1], 0.5), "one per box"),
        (lambda: nms(good, scores, 1.5), "iou_threshold"),
        (lambda: nms(good, scores, float("nan")), "iou_threshold"),
        (lambda: nms(good, torch.tensor([float("nan"), 0.8]), 0.5), "finite"),
        (lambda: nms(good * float("inf"), scores, 0.5), "finite"),
        (lambda: batched_nms(good, scores, torch.zeros(3), 0.5), "classes"),
        (lambda: box_iou(good[0], good), "shape (N, 4)"),
        (lambda: wh_iou(good, good[:, 2:]), "shape (N, 2)"),
        (lambda: cxcywh_to_xyxy(torch.zeros(3, 5)), "(..., 4)"),
        (lambda: clip_boxes(good, 0, 10), "width"),
        (lambda: clip_boxes(good, 10, float("nan")), "height"),
    ]
    for call, words in cases:
        with pytest.raises(LeafkitError, match=words.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
            call()
    # The checks let good input through unchanged: two overlapping boxes at IoU 25/175.
    assert nms(good, scores, 0.1).tolist() == [0]
    assert nms(good, scores, 0.2).tolist() == [0, 1]
    assert clip_boxes(good, 12, 12).max().item() == 12.0


@pytest.mark.parametrize("box", [(600, 2, 639, 40), (0, 0, 30, 30), (300, 460, 330, 479), (-20, -20, 10, 10)])
def test_overlay_score_label_is_drawn_whole_at_the_image_edges(box):
    """A box at an edge or corner gets its whole 'leaf 0.72' label inside the image: the label's
    pixels span as many rows and (but for where the box's own lines cross it) columns as the label of
    the same box drawn in the middle of the frame."""
    from leafkit.detect.infer import draw_detections

    black = np.zeros((480, 640, 3), np.uint8)
    b = np.array([box], float)
    w, h = b[0, 2] - b[0, 0], b[0, 3] - b[0, 1]
    centre = np.array([[300, 200, 300 + w, 200 + h]], float)

    def label_extent(boxes):
        changed = np.any(draw_detections(black, boxes, np.array([0.72])) != draw_detections(black, boxes), axis=2)
        rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
        return rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1

    full_h, full_w = label_extent(centre)
    assert full_h >= 8 and full_w >= 50  # the label is there at all
    got_h, got_w = label_extent(b)
    assert got_h == full_h and abs(got_w - full_w) <= 2
