"""Anchor sizes fitted to the training boxes by k-means with the IoU distance (YOLOv2/v3).

Plain k-means on (w, h) with a Euclidean distance favours large boxes; YOLO
clusters with ``d(box, centre) = 1 - IoU(box, centre)`` where both boxes share
a centre, so a cluster centre is a shape that overlaps its members well
whatever their size.  scikit-learn's KMeans has no custom distance, so the few
lines of Lloyd iterations are written here.
"""

from __future__ import annotations

import numpy as np

from leafkit.errors import InvalidParameter, number


def shape_iou(wh: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """IoU of boxes sharing a centre: (N, 2) sizes and (K, 2) sizes -> (N, K)."""
    inter = np.minimum(wh[:, None, 0], centres[None, :, 0]) * np.minimum(wh[:, None, 1], centres[None, :, 1])
    return inter / (wh[:, 0:1] * wh[:, 1:2] + (centres[:, 0] * centres[:, 1])[None, :] - inter)


def mean_best_iou(wh: np.ndarray, anchors: np.ndarray) -> float:
    """Average over boxes of the IoU with their best anchor (the k-means objective, higher is better)."""
    return float(shape_iou(np.asarray(wh, float), np.asarray(anchors, float)).max(1).mean())


def kmeans_anchors(
    wh: np.ndarray,
    k: int = 9,
    seed: int | np.random.Generator = 0,
    n_init: int = 5,
    max_iter: int = 300,
) -> np.ndarray:
    """Fit ``k`` anchor shapes to box sizes.

    Parameters
    ----------
    wh : (N, 2) box widths and heights (pixels), N >= k, all > 0
    k : number of anchors (9 for YOLOv3, 6 for YOLOv3-tiny)
    seed : seed or Generator for the k-means++ initialisation
    n_init : restarts; the run with the highest mean best IoU is kept

    Returns
    -------
    (k, 2) anchors sorted by area, smallest first (the order the heads' masks expect).
    """
    try:
        wh = np.asarray(wh, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter("box sizes for k-means: expected an (N, 2) array of numbers") from None
    if wh.ndim != 2 or wh.shape[1] != 2:  # reshaping an (N, 3) array would pair the wrong numbers
        raise InvalidParameter(f"box sizes for k-means must have shape (N, 2) (width, height), got {wh.shape}")
    k = number("number of anchors k", k, 1, integer=True)
    n_init = number("n_init", n_init, 1, integer=True)
    max_iter = number("max_iter", max_iter, 1, integer=True)
    if not isinstance(seed, np.random.Generator):
        seed = number("seed", seed, 0, integer=True)
    if len(wh) < k:
        raise InvalidParameter(f"k-means needs at least k={k} boxes, got {len(wh)}")
    if not np.all(np.isfinite(wh)) or np.any(wh <= 0):
        raise InvalidParameter("box sizes for k-means must be finite and > 0")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    best, best_score = None, -1.0
    for _ in range(n_init):
        # k-means++ seeding with the 1 - IoU distance.
        centres = [wh[rng.integers(len(wh))]]
        for _ in range(1, k):
            d = 1.0 - shape_iou(wh, np.array(centres)).max(1)
            prob = d**2
            total = prob.sum()
            centres.append(wh[rng.choice(len(wh), p=prob / total)] if total > 0 else wh[rng.integers(len(wh))])
        centres = np.array(centres, dtype=float)
        labels = None
        for _ in range(max_iter):
            new = shape_iou(wh, centres).argmax(1)
            if labels is not None and np.array_equal(new, labels):
                break
            labels = new
            for j in range(k):
                members = wh[labels == j]
                if len(members):
                    centres[j] = members.mean(0)
        score = mean_best_iou(wh, centres)
        if score > best_score:
            best, best_score = centres.copy(), score
    return best[np.argsort(best.prod(1), kind="stable")]
