"""Anchor k-means with the IoU distance."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.detect.anchors import kmeans_anchors, mean_best_iou, shape_iou
from leafkit.errors import InvalidParameter

CENTRES = np.array([[12.0, 8], [30, 14], [20, 60], [70, 40], [150, 90], [60, 160]])


def _clusters(rng, n_per=40, spread=0.05):
    wh = np.repeat(CENTRES, n_per, axis=0)
    return wh * np.exp(rng.normal(0, spread, wh.shape))


def test_recovers_known_cluster_shapes():
    wh = _clusters(np.random.default_rng(0))
    anchors = kmeans_anchors(wh, k=6, seed=0)
    order = np.argsort(CENTRES.prod(1))
    # Every true shape is matched by an anchor within a few percent, in area order.
    np.testing.assert_allclose(anchors, CENTRES[order], rtol=0.05)
    assert mean_best_iou(wh, anchors) > 0.9


def test_beats_random_subsets_and_is_deterministic():
    rng = np.random.default_rng(1)
    wh = rng.lognormal(3, 0.6, (300, 2))
    anchors = kmeans_anchors(wh, k=9, seed=5)
    np.testing.assert_array_equal(anchors, kmeans_anchors(wh, k=9, seed=5))
    assert np.all(np.diff(anchors.prod(1)) >= 0)  # sorted by area
    score = mean_best_iou(wh, anchors)
    for _ in range(20):
        pick = wh[rng.choice(len(wh), 9, replace=False)]
        assert score >= mean_best_iou(wh, pick)


def test_shape_iou_formula():
    assert shape_iou(np.array([[4.0, 2.0]]), np.array([[2.0, 4.0]]))[0, 0] == pytest.approx(4 / 12)


def test_bad_input():
    with pytest.raises(InvalidParameter, match="at least k=9"):
        kmeans_anchors(np.ones((3, 2)), k=9)
    with pytest.raises(InvalidParameter, match="> 0"):
        kmeans_anchors(np.array([[1.0, 0.0]] * 10), k=2)
    with pytest.raises(InvalidParameter, match=r"shape \(N, 2\)"):
        kmeans_anchors(np.ones((10, 3)), k=2)  # reshaped, these would be 15 made-up boxes
    for kw, words in (({"k": 2.5}, "number of anchors k"), ({"n_init": 0}, "n_init"),
                      ({"max_iter": -1}, "max_iter"), ({"seed": -3}, "seed")):
        with pytest.raises(InvalidParameter, match=words):
            kmeans_anchors(np.ones((10, 2)), **{"k": 2, **kw})
    assert kmeans_anchors(np.ones((10, 2)), k=2.0).shape == (2, 2)  # an integral float is an integer
