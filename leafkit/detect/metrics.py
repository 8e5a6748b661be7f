"""Average precision at an IoU threshold (AP@0.5), with all-point interpolation.

The thesis reports "average precision measured at .5 IOU threshold" (71.10 %).
We compute it the way PASCAL VOC has since 2010 and most YOLOv3 code bases do:

1. every detection of every image is sorted by decreasing score;
2. walking that list, a detection is a true positive when its best-overlapping
   ground-truth box (same image) has IoU >= 0.5 and was not matched before,
   otherwise a false positive (a duplicate of a matched box is a false positive);
3. precision and recall are accumulated along the list;
4. the precision curve is replaced by its monotone envelope
   ``p_interp(r) = max_{r' >= r} p(r')`` and AP is the area under that step
   function, summed at *every* point where recall changes ("all-point"
   interpolation, not the 11-point VOC2007 rule).

Precision and recall are also reported at one operating point (detections
with score >= ``score_threshold``), which is what a user of the detector sees.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """Area under the all-point interpolated precision/recall curve.

    Parameters
    ----------
    recall : (K,) non-decreasing recall after each ranked detection
    precision : (K,) precision after each ranked detection

    Returns
    -------
    AP in [0, 1].  With no detections (K == 0) AP is 0.
    """
    from leafkit.errors import InvalidParameter

    try:
        recall = np.asarray(recall, dtype=float).reshape(-1)
        precision = np.asarray(precision, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidParameter("recall and precision must be sequences of numbers") from None
    if recall.shape != precision.shape:
        raise InvalidParameter(f"recall and precision must have one value per ranked detection each, got "
                               f"{recall.size} and {precision.size}")
    for name, v in (("recall", recall), ("precision", precision)):
        if not (np.isfinite(v).all() and (v >= 0).all() and (v <= 1).all()):
            raise InvalidParameter(f"{name} must be fractions in [0, 1] (not percentages), got values from "
                                   f"{np.nanmin(v) if v.size else 0:g} to {np.nanmax(v) if v.size else 0:g}")
    if recall.size == 0:
        return 0.0
    # Sentinels: recall runs from 0 to the last value, precision envelope ends at 0.
    mrec = np.concatenate(([0.0], recall, [recall[-1]]))
    mpre = np.concatenate(([1.0], precision, [0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    idx = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def _iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-12)


@dataclass
class DetectionMetrics:
    """AP and the ranked precision/recall curve of a set of detections."""

    ap50: float
    precision: float
    recall: float
    f1: float
    n_images: int
    n_ground_truth: int
    n_detections: int
    iou_threshold: float
    score_threshold: float
    curve_recall: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    curve_precision: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    curve_scores: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def as_dict(self) -> dict:
        """Plain JSON-ready summary (curves left out)."""
        return {
            "ap50": self.ap50,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "n_images": self.n_images,
            "n_ground_truth": self.n_ground_truth,
            "n_detections": self.n_detections,
            "iou_threshold": self.iou_threshold,
            "score_threshold": self.score_threshold,
            "interpolation": "all-point",
        }


def xyxy_array(b, name: str, hint: str = "") -> np.ndarray:
    """Boxes as an (N, 4) finite float xyxy array (none: (0, 4)); InvalidParameter naming ``name`` otherwise,
    with ``hint`` after the shape."""
    from leafkit.errors import InvalidParameter

    try:
        a = np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be an (N, 4) array of xyxy boxes, got {b!r:.60}") from None
    if a.size == 0:
        return a.reshape(0, 4)
    if a.ndim != 2 or a.shape[1] != 4:
        raise InvalidParameter(f"{name} must be an (N, 4) array of xyxy boxes, got shape {a.shape}{hint}")
    if not np.isfinite(a).all():
        raise InvalidParameter(f"{name} holds NaN or inf")
    return a


def _boxes(b, name: str) -> np.ndarray:
    """One image's boxes (a flat array of 4 per row passed for a whole data set, without the per-image
    list, would read each row as an image)."""
    return xyxy_array(b, name, " (one array per image, in a list)")


def match_detections(
    pred_boxes: Sequence[np.ndarray],
    pred_scores: Sequence[np.ndarray],
    gt_boxes: Sequence[np.ndarray],
    iou_threshold: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Rank all detections and mark each as true or false positive.

    Parameters
    ----------
    pred_boxes : per image, (N_i, 4) xyxy
    pred_scores : per image, (N_i,)
    gt_boxes : per image, (M_i, 4) xyxy
    iou_threshold : minimum IoU for a match

    Returns
    -------
    scores (K,) sorted decreasing, tp (K,) bool, total number of ground-truth boxes.
    """
    from leafkit.errors import InvalidParameter, number

    iou_threshold = number("iou_threshold", iou_threshold, 0.0, 1.0, low_open=True)
    if not (len(pred_boxes) == len(pred_scores) == len(gt_boxes)):
        raise InvalidParameter(
            f"predictions and ground truth must cover the same images, got {len(pred_boxes)} box sets, "
            f"{len(pred_scores)} score sets and {len(gt_boxes)} ground-truth sets"
        )
    pbs = [_boxes(b, f"pred_boxes[{i}]") for i, b in enumerate(pred_boxes)]
    gbs = [_boxes(b, f"gt_boxes[{i}]") for i, b in enumerate(gt_boxes)]
    records = []  # (score, image index, detection index)
    for i, s in enumerate(pred_scores):
        try:
            s = np.asarray(s, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise InvalidParameter(f"pred_scores[{i}] must be numbers, one per box") from None
        if s.size != len(pbs[i]) or not np.isfinite(s).all():
            raise InvalidParameter(f"pred_scores[{i}] must be {len(pbs[i])} finite scores, one per box of pred_boxes[{i}], "
                                   f"got {s.size}{'' if np.isfinite(s).all() else ' with NaN or inf'}")
        records.extend((float(v), i, j) for j, v in enumerate(s))
    # Sort by score, ties by image then detection index, so the result never depends on hash order.
    records.sort(key=lambda r: (-r[0], r[1], r[2]))
    ious = [_iou_matrix(pb, gb) if len(pb) and len(gb) else np.zeros((len(pb), len(gb))) for pb, gb in zip(pbs, gbs)]
    matched = [np.zeros(len(g), dtype=bool) for g in gbs]
    tp = np.zeros(len(records), dtype=bool)
    for k, (_, i, j) in enumerate(records):
        row = ious[i][j] if ious[i].shape[1] else np.zeros(0)
        if row.size == 0:
            continue
        g = int(np.argmax(row))
        if row[g] >= iou_threshold and not matched[i][g]:
            matched[i][g] = True
            tp[k] = True
    scores = np.array([r[0] for r in records], dtype=float)
    n_gt = int(sum(m.size for m in matched))
    return scores, tp, n_gt


def evaluate_detections(
    pred_boxes: Sequence[np.ndarray],
    pred_scores: Sequence[np.ndarray],
    gt_boxes: Sequence[np.ndarray],
    iou_threshold: float = 0.5,
    score_threshold: float = 0.5,
) -> DetectionMetrics:
    """AP@``iou_threshold`` (all-point) plus precision/recall at ``score_threshold``.

    Inputs are per-image lists as in :func:`match_detections`.  Pass *all*
    detections (a low confidence cut such as 0.001) so the curve reaches its
    full recall; the operating point is applied here.
    """
    from leafkit.errors import number

    score_threshold = number("score_threshold", score_threshold, 0.0, 1.0)
    # any iterables (a generator of per-image arrays) as the lists they stand for
    pred_boxes, pred_scores, gt_boxes = (v if isinstance(v, Sequence) else list(v)
                                         for v in (pred_boxes, pred_scores, gt_boxes))
    scores, tp, n_gt = match_detections(pred_boxes, pred_scores, gt_boxes, iou_threshold)
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    recall = ctp / max(n_gt, 1)
    precision = ctp / np.maximum(ctp + cfp, 1)
    ap = average_precision(recall, precision) if n_gt else 0.0
    sel = scores >= score_threshold
    n_sel = int(sel.sum())
    tp_sel = int(tp[sel].sum())
    p = tp_sel / n_sel if n_sel else 0.0
    r = tp_sel / n_gt if n_gt else 0.0
    f1 = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return DetectionMetrics(
        ap50=float(ap),
        precision=float(p),
        recall=float(r),
        f1=float(f1),
        n_images=len(gt_boxes),
        n_ground_truth=n_gt,
        n_detections=int(scores.size),
        iou_threshold=float(iou_threshold),
        score_threshold=float(score_threshold),
        curve_recall=recall,
        curve_precision=precision,
        curve_scores=scores,
    )
