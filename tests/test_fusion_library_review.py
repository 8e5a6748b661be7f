"""leafkit.fusion as a library on a researcher's own clouds: units, point order, duplicates, NaN rows,
and the scikit-learn estimators (GaussianMixtureEM, GMeans, FDBSCAN) on awkward input."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.errors import InvalidParameter
from leafkit.fusion import FDBSCAN, GaussianMixtureEM, GMeans, estimate_leaf
from leafkit.fusion.normals import auto_radius
from leafkit.io.pointclouds import read_reference_leaf


def _soybean(reference_leaves):
    f = sorted((reference_leaves / "soybean").glob("*.txt"))[0]
    P = read_reference_leaf(f).points
    return P - P.mean(axis=0) + [0.0, 0.0, 0.4]


def _same(a, b):
    assert a.status == b.status == "ok"
    assert np.allclose(a.angles_deg, b.angles_deg, atol=1e-6), (a.angles_deg, b.angles_deg)
    assert np.allclose(a.weights, b.weights, atol=1e-6)
    assert np.allclose(a.grasp_points, b.grasp_points, atol=1e-9, equal_nan=True)
    assert a.best == b.best


def _patch(n=2000, seed=0):
    """A flat patch 0.4 m in front of the camera, facing it (rolling angle 90 deg)."""
    xy = np.random.default_rng(seed).uniform(-0.03, 0.03, (n, 2))
    return np.c_[xy, np.full(n, 0.4)]


def test_estimate_leaf_does_not_depend_on_point_order(reference_leaves):
    # G-means' k on a curved leaf hangs on which angles are subsampled: the same cloud shuffled
    # gave 1 component before (92.8 deg) and 6 after
    P = _soybean(reference_leaves)
    base = estimate_leaf(P)
    for seed in (1, 2):
        perm = np.random.default_rng(seed).permutation(len(P))
        shuffled = estimate_leaf(P[perm])
        _same(base, shuffled)
        # the per-point intermediate arrays follow the input's rows
        assert np.array_equal(shuffled.intermediate["points"], P[perm])
        assert np.allclose(shuffled.intermediate["angles_deg"], base.intermediate["angles_deg"][perm], atol=1e-9,
                           equal_nan=True)
        assert np.array_equal(shuffled.intermediate["component"], base.intermediate["component"][perm])


def test_estimate_leaf_nan_rows_and_lists_and_float32_give_the_same_estimate(reference_leaves):
    P = _soybean(reference_leaves)
    base = estimate_leaf(P)
    rng = np.random.default_rng(3)
    with_nan = np.insert(P, rng.choice(len(P), 40, replace=False), np.nan, axis=0)
    est = estimate_leaf(with_nan)
    _same(base, est)
    assert np.array_equal(est.intermediate["points"], P)  # the finite rows, in their order
    _same(base, estimate_leaf(P.tolist()))
    f32 = estimate_leaf(P.astype(np.float32))
    assert np.allclose(f32.angles_deg, base.angles_deg, atol=0.05)


def test_estimate_leaf_refuses_millimetres():
    P = _patch()
    assert estimate_leaf(P).best >= 0  # metres: a grasp point
    # millimetres used to give status "ok" with every grasp point NaN (eps 8 mm read as 0.008 mm)
    with pytest.raises(InvalidParameter, match="millimetres"):
        estimate_leaf(P * 1000.0)
    with pytest.raises(InvalidParameter, match="millimetres"):
        estimate_leaf((P * 1000.0).astype(int).tolist())


def test_estimate_leaf_refuses_complex_points():
    with pytest.raises(InvalidParameter, match="real numbers"):
        estimate_leaf(_patch().astype(complex))


def test_estimate_leaf_duplicated_points():
    P = _patch()
    base = estimate_leaf(P)
    assert np.allclose(base.angles_deg, [90.0], atol=0.01)
    # tripled: the auto radius held a few distinct points and gave 4 components (61, 90, 112, 173 deg)
    tripled = estimate_leaf(np.repeat(P, 3, axis=0))
    assert np.allclose(tripled.angles_deg, [90.0], atol=0.01)
    # each point 25 times: the auto radius was 0 ("radius must be a positive distance (m), got 0.0")
    many = estimate_leaf(np.repeat(P[:300], 25, axis=0))
    assert many.ok and np.allclose(many.angles_deg, [90.0], atol=0.01)


def test_auto_radius_ignores_duplicates():
    P = _patch(300)
    r = auto_radius(P)
    assert r > 0 and auto_radius(np.repeat(P, 25, axis=0)) == pytest.approx(r)
    with pytest.raises(InvalidParameter, match="distinct"):
        auto_radius(np.repeat(P[:2], 20, axis=0))


def test_estimate_leaf_horizontal_and_vertical_leaves_and_an_offset_viewpoint():
    P = _patch()
    horizontal = np.c_[P[:, 0], np.full(len(P), 0.1), P[:, 1] + 0.4]  # below the camera, y down
    assert np.allclose(estimate_leaf(horizontal).angles_deg, [180.0], atol=0.01)
    assert np.allclose(estimate_leaf(P).angles_deg, [90.0], atol=0.01)
    shift = np.array([1.0, 2.0, 3.0])
    moved = estimate_leaf(P + shift, viewpoint=shift)
    assert np.allclose(moved.angles_deg, [90.0], atol=0.01)
    assert np.allclose(moved.best_grasp_point, estimate_leaf(P).best_grasp_point + shift, atol=1e-9)


# --- GaussianMixtureEM -------------------------------------------------------------------------

def _two_bumps():
    rng = np.random.default_rng(0)
    return np.r_[rng.normal(30, 2, 300), rng.normal(70, 3, 200)][:, None]


def test_mixture_does_not_depend_on_an_offset():
    # EM's variance was E[x^2] - mean^2: at 1e9 it cancelled away and one mean came out as 0
    x = _two_bumps()
    ref = np.sort(GaussianMixtureEM(2).fit(x).means_.ravel())
    far = np.sort(GaussianMixtureEM(2).fit(x + 1e9).means_.ravel()) - 1e9
    assert np.allclose(far, ref, atol=1e-3)


@pytest.mark.parametrize("d", [1, 2])
def test_mixture_component_without_points_keeps_a_mean_in_the_data(d):
    # more components than distinct values: the empty one's mean was 0, far from every sample
    X = np.full((50, d), 5.0)
    assert np.allclose(GaussianMixtureEM(2).fit(X).means_, 5.0)
    two = np.r_[np.zeros(20), np.full(20, 10.0)][:, None] + 100.0
    means = GaussianMixtureEM(3).fit(two).means_.ravel()
    assert set(np.round(means, 6)) <= {100.0, 110.0}


def test_mixture_collapsed_component_with_reg_covar_0_is_a_clear_error():
    with pytest.raises(InvalidParameter, match="reg_covar"):  # was a ZeroDivisionError from numba
        GaussianMixtureEM(1, reg_covar=0.0).fit(np.full((50, 1), 5.0))
    with pytest.raises(InvalidParameter, match="reg_covar"):  # was numpy's LinAlgError
        GaussianMixtureEM(1, reg_covar=0.0).fit(np.full((50, 2), 5.0))


def test_mixture_means_init_of_the_wrong_size():
    with pytest.raises(InvalidParameter, match=r"means_init must be \(2, 1\)"):  # was numpy's reshape error
        GaussianMixtureEM(2, means_init=[1.0, 2.0, 3.0]).fit(_two_bumps())
    with pytest.raises(InvalidParameter, match="means_init"):
        GaussianMixtureEM(2, means_init=[1.0, np.nan]).fit(_two_bumps())


@pytest.mark.parametrize("est", [GaussianMixtureEM(2), GMeans()], ids=["GaussianMixtureEM", "GMeans"])
def test_estimators_refuse_1d_nan_and_empty_input_with_one_line(est):
    x = _two_bumps()
    for bad, needle in ((x.ravel(), "reshape"), (np.r_[x, [[np.nan]]], "NaN"), (np.zeros((0, 1)), "sample")):
        with pytest.raises(InvalidParameter, match=needle) as info:
            est.fit(bad)
        assert isinstance(info.value, ValueError) and "\n" not in str(info.value)
    est.fit(x)
    with pytest.raises(InvalidParameter, match="reshape"):
        est.predict(x.ravel())
    with pytest.raises(InvalidParameter, match="features"):
        est.predict(np.c_[x, x])


def test_fdbscan_bad_input_and_n_features_in():
    with pytest.raises(InvalidParameter, match="numeric"):  # was numpy's "could not convert string to float"
        FDBSCAN().fit("abc")
    est = FDBSCAN(eps=1.5, min_samples=2).fit([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    assert est.labels_.tolist() == [0, 0, -1] and est.n_features_in_ == 2
