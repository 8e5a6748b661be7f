"""DBSCAN (Algorithm 1): core points, noise and labels against scikit-learn; the organized form."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

from leafkit.errors import InvalidParameter
from leafkit.fusion import FDBSCAN, dbscan, dbscan_organized, estimate_normals, estimate_normals_organized
from leafkit.fusion.dbscan import cluster_sizes, largest_cluster


def _blobs(rng, n=1500, noise=200):
    return np.r_[
        rng.normal(0, 0.01, (n // 2, 3)),
        rng.normal([0.04, 0.0, 0.01], 0.008, (n // 2, 3)),
        rng.uniform(-0.05, 0.09, (noise, 3)),
    ]


def _compare(P, eps, m):
    labels, core = dbscan(P, eps, m)
    ref = DBSCAN(eps=eps, min_samples=m).fit(P)
    ref_core = np.zeros(len(P), bool)
    ref_core[ref.core_sample_indices_] = True
    assert np.array_equal(core, ref_core)
    assert np.array_equal(labels == -1, ref.labels_ == -1)  # the same noise
    assert np.array_equal(labels[core], ref.labels_[core])  # the same clusters, numbered alike
    return labels, ref.labels_


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_sklearn_on_blobs_with_noise(seed):
    P = _blobs(np.random.default_rng(seed))
    labels, ref = _compare(P, 0.004, 8)
    assert labels.max() >= 1  # several clusters, so the numbering is exercised
    # border points: the lowest neighbouring cluster, which is also sklearn's choice here
    assert np.array_equal(labels, ref)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 300),
    eps=st.floats(0.02, 0.3),
    m=st.integers(1, 12),
    dim=st.sampled_from([1, 2, 3]),
)
def test_property_core_and_noise_equal_sklearn(seed, n, eps, m, dim):
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 1, (n, dim))
    if n > 5:
        P[: n // 3] = P[0] + rng.normal(0, eps / 3, (n // 3, dim))  # a dense part
    _compare(P, eps, m)


def test_duplicates_and_points_exactly_eps_apart():
    P = np.array([[0, 0, 0], [0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [3, 0, 0]], float)
    labels, core = dbscan(P, 0.5, 2)  # distance <= eps counts, as in sklearn
    assert labels.tolist() == [0, 0, 0, 0, -1]
    _compare(P, 0.5, 3)


def test_organized_equals_unorganized_and_sklearn():
    rng = np.random.default_rng(3)
    fx = fy = 385.0
    H, W = 60, 80
    u, v = np.meshgrid(np.arange(W) + 250, np.arange(H) + 200)
    z = 0.45 + 0.0008 * (u - 250) + rng.normal(0, 0.001, u.shape)
    z[:, 40:44] += 0.05  # a step: two surfaces
    P = np.dstack([(u - 320) * z / fx, (v - 240) * z / fy, z])
    valid = rng.random(z.shape) < 0.85
    lab_img, core_img = dbscan_organized(P, valid, 0.006, 10, fx, fy)
    pts = P[valid]  # raster order
    labels, core = _compare(pts, 0.006, 10)
    assert np.array_equal(lab_img[valid], dbscan(pts, 0.006, 10)[0])
    assert np.array_equal(core_img[valid], dbscan(pts, 0.006, 10)[1])
    assert (lab_img[~valid] == -1).all()
    assert lab_img.max() >= 1


def test_estimator_api_and_helpers():
    P = _blobs(np.random.default_rng(5), 600, 50)
    est = FDBSCAN(eps=0.004, min_samples=8).fit(P)
    ref = DBSCAN(eps=0.004, min_samples=8).fit(P)
    assert np.array_equal(est.core_sample_indices_, ref.core_sample_indices_)
    assert np.allclose(est.components_, ref.components_)
    assert np.array_equal(est.fit_predict(P), est.labels_)
    sizes = cluster_sizes(est.labels_)
    assert sizes.sum() == (est.labels_ >= 0).sum()
    assert largest_cluster(est.labels_) == int(np.argmax(sizes))
    assert largest_cluster(np.full(4, -1)) == -1


def test_empty_and_all_noise():
    labels, core = dbscan(np.zeros((0, 3)), 0.01, 5)
    assert labels.shape == (0,) and core.shape == (0,)
    labels, core = dbscan(np.eye(3), 0.01, 2)
    assert (labels == -1).all() and not core.any()


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"eps": 0}, "eps"),
        ({"eps": float("nan")}, "eps"),
        ({"min_samples": 0}, "min_samples"),
        ({"min_samples": 2.5}, "min_samples"),
    ],
)
def test_bad_parameters_name_the_input(kwargs, word):
    args = {"eps": 0.01, "min_samples": 5} | kwargs
    with pytest.raises(InvalidParameter, match=word):
        dbscan(np.zeros((3, 3)), **args)


def test_bad_points_name_the_input():
    with pytest.raises(InvalidParameter, match="points"):
        dbscan(np.zeros((3, 4)), 0.01, 5)
    with pytest.raises(InvalidParameter, match="NaN"):
        dbscan(np.array([[0, 0, np.nan]]), 0.01, 5)
    with pytest.raises(InvalidParameter, match="too small"):
        dbscan(np.array([[0, 0, 0], [1e9, 1e9, 1e9]]), 1e-9, 2)
    # one, two or three axes whose cell count passes int64: the count is checked before the cast
    # (a wrapped count could come out negative and pass)
    for far in ([10.0, 0, 0], [10.0, 10.0, 0], [10.0, 10.0, 10.0]):
        with pytest.raises(InvalidParameter, match="too small"):
            dbscan(np.array([[0.0, 0, 0], far]), 1e-18, 2)
        with pytest.raises(InvalidParameter, match="too small"):
            estimate_normals(np.array([[0.0, 0, 0], far, [0, 1e-3, 0]]), 1e-300)


@pytest.mark.parametrize("f", [0.0, -500.0, np.nan, np.inf])
def test_organized_searches_refuse_a_focal_length_that_is_not_positive(f):
    """fx = 0 or NaN made every pixel window empty: all noise and all-NaN normals, without a word."""
    v, u = np.mgrid[0:20, 0:20]
    P = np.dstack([(u - 10) * 0.001, (v - 10) * 0.001, np.full((20, 20), 0.5)])
    valid = np.ones((20, 20), bool)
    labels, _ = dbscan_organized(P, valid, 0.008, 5, 500.0, 500.0)
    assert (labels == 0).all()  # one 1 mm grid, one cluster
    with pytest.raises(InvalidParameter, match="fx"):
        dbscan_organized(P, valid, 0.008, 5, f, 500.0)
    with pytest.raises(InvalidParameter, match="fy"):
        estimate_normals_organized(P, valid, 0.005, 500.0, f)
