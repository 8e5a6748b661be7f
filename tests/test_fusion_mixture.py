"""k-means, G-means (Algorithm 3) and the EM mixture (Algorithm 4) against scipy / scikit-learn."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats
from sklearn.cluster import KMeans
from sklearn.mixture import GaussianMixture
from sklearn.utils.estimator_checks import check_estimator

from leafkit.errors import InvalidParameter
from leafkit.fusion import GaussianMixtureEM, GMeans, kmeans
from leafkit.fusion.gmeans import anderson_darling_pvalue

# The thesis's EM result (section 4.5): means, variances and weights of its three components.
THESIS_MEANS = np.array([68.16245498, 92.82219438, 49.73753005])
THESIS_VARS = np.array([30.41397885, 66.67874526, 45.74359508])
THESIS_WEIGHTS = np.array([0.41315852, 0.0973933, 0.48944817])


def thesis_like_angles(n=6000, seed=0):
    """Angles drawn from the thesis's own mixture (its figure 4.14)."""
    rng = np.random.default_rng(seed)
    comp = rng.choice(3, n, p=THESIS_WEIGHTS / THESIS_WEIGHTS.sum())
    return rng.normal(THESIS_MEANS[comp], np.sqrt(THESIS_VARS[comp]))


def test_anderson_darling_statistic_equals_scipy():
    x = np.random.default_rng(0).normal(3, 2, 500)
    a_star, p = anderson_darling_pvalue(x)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a2 = stats.anderson(x, dist="norm").statistic
    assert np.isclose(a_star / (1 + 0.75 / 500 + 2.25 / 500**2), a2, rtol=1e-10)
    assert p > 0.01
    assert anderson_darling_pvalue(np.random.default_rng(1).uniform(0, 1, 500))[1] < 1e-4


@pytest.mark.parametrize("n, tol", [(25, 0.05), (50, 0.05), (400, 0.025)])
def test_anderson_darling_pvalue_equals_scipy_monte_carlo(n, tol):
    """The p-value against scipy's Monte Carlo p-value of the same statistic (normal samples with
    estimated mean and variance), on normal and two-component samples.  D'Agostino & Stephens's
    formulas are within 0.032 of it here; with Stephens 1974's correction 1 + 4/n - 25/n^2 in front
    of them (as G-means papers print it) they were 0.15 off at n = 25 and 0.09 at n = 50, always low:
    G-means split clusters of a few dozen angles too readily."""
    rng = np.random.default_rng(3)
    for k in range(12):
        x = rng.normal(0, 1, n) if k % 2 == 0 else np.r_[rng.normal(0, 1, n // 2), rng.normal(rng.uniform(0, 2.5), 1, n - n // 2)]
        ref = stats.anderson(x, "norm", method=stats.MonteCarloMethod(n_resamples=10000, rng=np.random.default_rng(k)))
        assert abs(anderson_darling_pvalue(x)[1] - ref.pvalue) <= tol, (n, k, anderson_darling_pvalue(x)[1], ref.pvalue)


def test_anderson_darling_pvalue_stays_near_zero_for_a_plainly_bimodal_cluster():
    """D'Agostino & Stephens's quadratic turns at A* = 153.5 and would climb back to p = 1: a cluster of
    3 000 angles in two tight blobs (A* ~ 500) must still be rejected, and G-means split it."""
    rng = np.random.default_rng(0)
    x = np.r_[rng.normal(0, 0.01, 1500), rng.normal(5, 0.01, 1500)]
    a_star, p = anderson_darling_pvalue(x)
    assert a_star > 300 and p < 1e-100
    assert GMeans(max_test_samples=3000, min_separation=0.0).fit(x[:, None]).n_clusters_ == 2


def test_kmeans_equals_sklearn_from_the_same_start():
    rng = np.random.default_rng(2)
    X = np.r_[rng.normal(0, 1, (300, 2)), rng.normal(5, 1, (300, 2)), rng.normal([0, 6], 1, (300, 2))]
    init = X[[0, 300, 600]]
    C, labels, _ = kmeans(X, init)
    ref = KMeans(3, init=init, n_init=1, tol=0, max_iter=300).fit(X)
    assert np.allclose(C, ref.cluster_centers_, atol=1e-9)
    assert np.array_equal(labels, ref.labels_)


def test_gmeans_finds_k():
    rng = np.random.default_rng(3)
    x = np.r_[rng.normal(30, 2, 3000), rng.normal(60, 2, 2000), rng.normal(90, 2, 2000)]
    g = GMeans().fit(x[:, None])
    assert g.n_clusters_ == 3
    assert np.allclose(g.cluster_centers_[:, 0], [30, 60, 90], atol=0.5)
    assert GMeans().fit(rng.normal(70, 3, (4000, 1))).n_clusters_ == 1
    # predict gives each centre its own cluster
    assert np.array_equal(g.predict(g.cluster_centers_), np.arange(3))
    # a larger significance never gives fewer clusters on the same data
    y = np.r_[rng.normal(30, 4, 2000), rng.normal(45, 4, 2000)][:, None]
    assert GMeans(alpha=1e-2).fit(y).n_clusters_ >= GMeans(alpha=1e-9).fit(y).n_clusters_


def test_em_means_equal_sklearn_within_a_tenth_of_a_degree():
    x = thesis_like_angles(seed=4)[:, None]
    init = np.array([[45.0], [70.0], [95.0]])
    ours = GaussianMixtureEM(3, means_init=init, tol=1e-6, max_iter=5000).fit(x)
    ref = GaussianMixture(3, means_init=init, tol=1e-10, max_iter=5000, reg_covar=1e-6).fit(x)
    assert ours.converged_
    assert np.max(np.abs(ours.means_ - ref.means_)) < 0.1
    assert np.max(np.abs(ours.weights_ - ref.weights_)) < 0.01
    assert np.max(np.abs(ours.covariances_ - ref.covariances_)) < 1.0
    assert np.isclose(ours.score(x), ref.score(x), atol=1e-4)
    assert np.isclose(ours.bic(x), ref.bic(x), rtol=1e-5)
    # the goal is 0.1 deg; what is reached is far closer (6.6e-4 deg, 7e-3 deg^2), and a change of 1 % in
    # a variance must not pass unseen
    assert np.max(np.abs(ours.means_ - ref.means_)) < 2e-3
    assert np.max(np.abs(ours.covariances_ - ref.covariances_)) < 2e-2
    assert np.max(np.abs(ours.weights_ - ref.weights_)) < 1e-4
    # and it recovers the thesis's moments from data drawn from them
    order = np.argsort(ours.means_[:, 0])
    t = np.argsort(THESIS_MEANS)
    assert np.allclose(ours.means_[order, 0], THESIS_MEANS[t], atol=1.5)
    assert np.allclose(ours.weights_[order], THESIS_WEIGHTS[t], atol=0.04)


def test_em_multivariate_equals_sklearn():
    rng = np.random.default_rng(5)
    X = np.r_[rng.multivariate_normal([0, 0], [[1, 0.5], [0.5, 1]], 400), rng.normal([4, 4], 0.7, (300, 2))]
    init = np.array([[0.5, 0.5], [3.5, 3.5]])
    ours = GaussianMixtureEM(2, means_init=init, tol=1e-9).fit(X)
    ref = GaussianMixture(2, means_init=init, tol=1e-12, max_iter=1000, covariance_type="full").fit(X)
    assert np.allclose(ours.means_, ref.means_, atol=1e-4)
    assert np.allclose(ours.covariances_, ref.covariances_, atol=1e-4)
    assert np.allclose(ours.predict_proba(X), ref.predict_proba(X), atol=1e-4)


@pytest.mark.parametrize("est", [GaussianMixtureEM(), GMeans()], ids=["GaussianMixtureEM", "GMeans"])
def test_check_estimator(est):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = check_estimator(est, on_fail=None)
    failed = [(r["check_name"], str(r["exception"])[:200]) for r in results if r["status"] == "failed"]
    assert failed == []
    skipped = {r["check_name"] for r in results if r["status"] == "skipped"}
    assert skipped <= {"check_array_api_input"}  # needs SCIPY_ARRAY_API; nothing else is skipped


def test_bad_parameters():
    with pytest.raises(InvalidParameter, match="n_components"):
        GaussianMixtureEM(0).fit(np.zeros((5, 1)))
    with pytest.raises(InvalidParameter, match="alpha"):
        GMeans(alpha=2).fit(np.zeros((5, 1)))
    with pytest.raises(InvalidParameter, match="means_init"):
        GaussianMixtureEM(2, means_init=[[0, 0], [1, 1]]).fit(np.zeros((5, 1)))


def test_values_whose_squares_overflow_are_refused_not_fitted_to_nan():
    """EM on [-1e160, 1e160, 0] "converged" to NaN means; k-means++ failed inside numpy on 1e300; G-means
    took two exact clusters at 0 and 1e200 for one."""
    for est, X in [(GaussianMixtureEM(1), [[-1e160], [1e160], [0.0]]),
                   (GaussianMixtureEM(2), np.r_[np.zeros(50), np.full(50, 1e300)][:, None]),
                   (GMeans(), np.r_[np.zeros(100), np.full(100, 1e200)][:, None])]:
        with pytest.raises(InvalidParameter, match="where squares overflow"):
            est.fit(X)
    # large but safe values are fitted: the two clusters at 0 and 1e100 are found
    rng = np.random.default_rng(3)
    g = GMeans().fit(np.r_[rng.normal(0, 1, 200), 1e100 * (1 + rng.normal(0, 0.01, 200))][:, None])
    lo, hi = np.sort(g.cluster_centers_.ravel())
    assert g.n_clusters_ == 2 and abs(lo) < 0.5 and hi == pytest.approx(1e100, rel=0.005)


@pytest.mark.parametrize("X, C", [
    (np.zeros(3), np.zeros((1, 1))),  # 1-D X was an IndexError
    (np.zeros((3, 1)), np.zeros((0, 1))),  # no centres: an argmin of nothing
    (np.zeros((3, 2)), np.zeros((1, 1))),  # dimensions that differ
    (np.array([[0.0], [np.nan]]), np.zeros((1, 1))),  # NaN gave NaN centres
    ([["a"]], [[0.0]]),
])
def test_kmeans_refuses_what_it_cannot_cluster(X, C):
    with pytest.raises(InvalidParameter, match="kmeans"):
        kmeans(X, C)


@pytest.mark.parametrize("seed", [-1, "a", 1.5])
def test_a_seed_the_generator_refuses_is_named(seed):
    X = np.r_[np.zeros(20), np.ones(20)][:, None]
    for est in (GaussianMixtureEM(2, random_state=seed), GMeans(random_state=seed)):
        with pytest.raises(InvalidParameter, match="random_state must be"):
            est.fit(X)
