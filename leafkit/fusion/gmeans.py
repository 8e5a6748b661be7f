"""k-means (Algorithm 2) and G-means (Algorithm 3, Hamerly & Elkan 2003): choose k by testing for Gaussianity.

G-means starts with one centre at the mean of the data and repeats:

1. k-means with the current centres;
2. for each cluster, start two children at c +- m (m along the cluster's main
   axis, |m| = sqrt(2 lambda / pi), Hamerly & Elkan), refine them with 2-means,
   project the cluster's points on the line through the two children and test
   the projection for normality with the Anderson-Darling statistic;
3. a cluster whose test rejects normality at significance ``alpha`` is replaced
   by its two children;

until no cluster splits (or ``max_clusters`` is reached).

What the thesis leaves open, and what we decided:

* Algorithm 3 compares "ADstat" with alpha directly; we compare the
  Anderson-Darling p-value (statistic corrected for estimated mean and
  variance, A*^2 = A^2 (1 + 0.75/n + 2.25/n^2), and the p-value of that statistic, both
  from D'Agostino & Stephens 1986, table 4.9) with the significance ``alpha``.  (Hamerly
  & Elkan's G-means paper corrects with Stephens 1974's 1 + 4/n - 25/n^2, which goes
  with that paper's critical values, not with these p-values; tested against
  scipy's Monte Carlo p-value.)
* The children start from the main axis (deterministic) instead of two random
  points, so the same data give the same k.
* Anderson-Darling rejects any real distribution once n is large enough (tens of
  thousands of angles): each test uses at most ``max_test_samples`` points, drawn
  with ``random_state``, and clusters with fewer than ``min_cluster_size`` points
  are not split.

Why k-means by hand: G-means runs k-means dozens of times per leaf on a few
thousand 1-D values; scikit-learn's KMeans costs about a millisecond per call in
input checks and thread-pool set-up, more than the clustering itself.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from scipy import special
from sklearn.base import BaseEstimator, ClusterMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from leafkit.errors import InvalidParameter, is_real, number


@nb.njit(cache=True, nogil=True)
def _kmeans_1d(x, C, max_iter, tol):
    n = x.shape[0]
    k = C.shape[0]
    labels = np.zeros(n, np.int64)
    sums = np.zeros(k)
    counts = np.zeros(k, np.int64)
    it = 0
    while it < max_iter:
        it += 1
        for j in range(k):
            sums[j] = 0.0
            counts[j] = 0
        for i in range(n):
            best = 0
            bd = (x[i] - C[0]) ** 2
            for j in range(1, k):
                d = (x[i] - C[j]) ** 2
                if d < bd:
                    bd = d
                    best = j
            labels[i] = best
            sums[best] += x[i]
            counts[best] += 1
        shift = 0.0
        for j in range(k):
            if counts[j] > 0:
                c = sums[j] / counts[j]
                if abs(c - C[j]) > shift:
                    shift = abs(c - C[j])
                C[j] = c
        if shift <= tol:
            break
    for i in range(n):
        best = 0
        bd = (x[i] - C[0]) ** 2
        for j in range(1, k):
            d = (x[i] - C[j]) ** 2
            if d < bd:
                bd = d
                best = j
        labels[i] = best
    return C, labels, it


def kmeans(X, centers, max_iter: int = 100, tol: float = 1e-9):
    """Lloyd's k-means (Algorithm 2) from the given initial centres.

    Parameters
    ----------
    X : (n, d) float
    centers : (k, d) float
        Initial centres; an empty cluster keeps its previous centre.

    Returns
    -------
    centers : (k, d) float64
    labels : (n,) int64
    n_iter : int
    """
    try:
        X = np.asarray(X, dtype=np.float64)
        C = np.array(centers, dtype=np.float64, copy=True)
    except (TypeError, ValueError):
        raise InvalidParameter("kmeans: X and centers must be arrays of numbers") from None
    if X.ndim != 2 or C.ndim != 2 or C.shape[0] < 1 or C.shape[1] != X.shape[1]:
        raise InvalidParameter(f"kmeans: X must be (n, d) and centers (k >= 1, d), got {X.shape} and {C.shape}")
    if not (np.isfinite(X).all() and np.isfinite(C).all()):
        raise InvalidParameter("kmeans: X and centers must be finite (NaN gives NaN centres)")
    if X.shape[1] == 1 and X.shape[0] > 0:
        c1, labels, it = _kmeans_1d(np.ascontiguousarray(X[:, 0]), np.ascontiguousarray(C[:, 0]), int(max_iter), float(tol))
        return c1[:, None], labels, int(it)
    labels = np.zeros(X.shape[0], np.int64)
    n_iter = 0
    for _ in range(max_iter):
        n_iter += 1
        d2 = ((X[:, None, :] - C[None, :, :]) ** 2).sum(axis=2)
        labels = np.argmin(d2, axis=1)
        k = C.shape[0]
        counts = np.bincount(labels, minlength=k)
        sums = np.zeros_like(C)
        np.add.at(sums, labels, X)
        newC = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], C)
        shift = float(np.max(np.abs(newC - C))) if k else 0.0
        C = newC
        if shift <= tol:
            break
    if X.shape[0]:
        labels = np.argmin(((X[:, None, :] - C[None, :, :]) ** 2).sum(axis=2), axis=1)
    return C, labels, n_iter


def seeded_rng(est) -> np.random.Generator:
    """``np.random.default_rng(est.random_state)``, a seed it refuses named in one line."""
    try:
        return np.random.default_rng(est.random_state)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{type(est).__name__}: random_state must be None, an integer >= 0 or a numpy "
                               f"Generator, got {est.random_state!r}") from None


#: The largest |value| the estimators take: its square, times a few thousand samples, stays finite.
MAX_ABS_X = 1e150


def check_X(est, X, reset: bool, ensure_min_samples: int = 1) -> np.ndarray:
    """scikit-learn's ``validate_data`` (dtype float64), its refusals as one-line InvalidParameter.

    InvalidParameter is a ValueError, so scikit-learn's own checks still pass; a 1-D array is
    refused as scikit-learn refuses it (one feature: ``X.reshape(-1, 1)``), not read as a column.
    """
    name = type(est).__name__
    if np.ndim(X) == 1:
        raise InvalidParameter(f"{name}: X must be a 2-D (n_samples, n_features) array, got a 1-D array of "
                               f"{np.shape(X)[0]} values. Reshape your data with X.reshape(-1, 1) for one feature")
    try:
        X = validate_data(est, X, dtype=np.float64, reset=reset, ensure_min_samples=ensure_min_samples)
    except InvalidParameter:
        raise
    except ValueError as e:
        first = " ".join(str(e).split("\n")[0].split())
        raise InvalidParameter(f"{name}: {first}") from None
    if X.size and float(np.abs(X).max()) > MAX_ABS_X:
        # squared distances and variances overflow to inf, then NaN means "converge" or k-means++ fails
        raise InvalidParameter(f"{name}: X holds values up to {float(np.abs(X).max()):.3g}, beyond {MAX_ABS_X:g} "
                               "where squares overflow; rescale the data (angles are degrees)")
    return X


def anderson_darling_pvalue(x) -> tuple[float, float]:
    """Anderson-Darling normality test (mean and variance estimated).

    Returns (A*^2, p-value); A*^2 = A^2 (1 + 0.75/n + 2.25/n^2) and the p-value of
    D'Agostino & Stephens (1986, table 4.9), whose formulas are for that correction.
    A^2 equals scipy.stats.anderson's statistic, and the p-value scipy's Monte Carlo
    p-value (tested).
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    n = x.size
    if n < 8 or np.std(x) <= 0:
        return 0.0, 1.0
    # A^2 of the standardised sample, as scipy.stats.anderson(x, "norm") computes it
    z = np.sort((x - x.mean()) / x.std(ddof=1))
    i = np.arange(1, n + 1)
    # log Phi(z) and log(1 - Phi(z)) = log Phi(-z), by scipy.special.log_ndtr (what scipy.stats.norm uses)
    a2 = float(-n - np.sum((2 * i - 1) * (special.log_ndtr(z) + special.log_ndtr(-z[::-1]))) / n)
    a = a2 * (1.0 + 0.75 / n + 2.25 / n**2)
    if a >= 153.0:
        # the quadratic in the exponent turns at a = 153.5 and would climb back to p = 1 by a ~ 307
        # (tens of thousands of points of a plainly bimodal cluster); its value here is ~1e-190
        p = 0.0
    elif a >= 0.6:
        p = np.exp(1.2937 - 5.709 * a + 0.0186 * a * a)
    elif a >= 0.34:
        p = np.exp(0.9177 - 4.279 * a - 1.38 * a * a)
    elif a >= 0.2:
        p = 1.0 - np.exp(-8.318 + 42.796 * a - 59.938 * a * a)
    else:
        p = 1.0 - np.exp(-13.436 + 101.14 * a - 223.73 * a * a)
    return a, float(min(1.0, max(0.0, p)))


class GMeans(ClusterMixin, BaseEstimator):
    """G-means clustering: k-means with k chosen by Anderson-Darling tests.

    Parameters
    ----------
    alpha : float, default 1e-6
        Significance of each normality test; smaller gives fewer clusters.
    max_clusters : int, default 8
    min_cluster_size : int, default 25
        Clusters smaller than this are never split.
    max_test_samples : int, default 400
        Points (at most) used by each normality test.
    max_iter : int, default 100
        k-means iterations per call.
    min_separation : float, default 0
        A cluster is not split when its two children's centres are closer than
        this (data units; the pipeline uses a few degrees, so that one flat leaf
        part is not cut into near-identical components).
    random_state : int, Generator or None
        Seeds the subsampling of the tests.

    Attributes
    ----------
    cluster_centers_ : (k, d)
    labels_ : (n,)
    n_clusters_ : int
    n_iter_ : int
        k-means iterations run in all.
    n_features_in_ : int
    """

    def __init__(self, alpha=1e-6, max_clusters=8, min_cluster_size=25, max_test_samples=400, max_iter=100,
                 min_separation=0.0, random_state=0):
        self.alpha = alpha
        self.min_separation = min_separation
        self.max_clusters = max_clusters
        self.min_cluster_size = min_cluster_size
        self.max_test_samples = max_test_samples
        self.max_iter = max_iter
        self.random_state = random_state

    def _check_params(self):
        a = self.alpha
        if not is_real(a) or not 0 < a < 1:
            raise InvalidParameter(f"alpha must be a significance level in (0, 1), got {a!r}")
        number("min_separation", self.min_separation, 0.0)
        for name in ("max_clusters", "min_cluster_size", "max_test_samples", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise InvalidParameter(f"{name} must be an integer >= 1, got {v!r}")

    def _split(self, Xj, rng):
        """Two child centres for cluster Xj if it is not Gaussian, else None."""
        n = Xj.shape[0]
        if n < max(self.min_cluster_size, 8):
            return None
        c = Xj.mean(axis=0)
        if Xj.shape[1] == 1:
            lam = float(Xj.var())
            axis = np.ones(1)
        else:
            cov = np.atleast_2d(np.cov(Xj, rowvar=False))
            w, V = np.linalg.eigh(cov)
            lam, axis = float(w[-1]), V[:, -1]
        if lam <= 0:
            return None
        m = axis * np.sqrt(2.0 * lam / np.pi)
        kids, lab, _ = kmeans(Xj, np.stack([c + m, c - m]), self.max_iter)
        v = kids[0] - kids[1]
        vv = float(v @ v)
        if vv <= 0 or np.bincount(lab, minlength=2).min() == 0 or np.sqrt(vv) < self.min_separation:
            return None
        sample = Xj
        if n > self.max_test_samples:
            sample = Xj[rng.choice(n, self.max_test_samples, replace=False)]
        proj = sample @ v / vv
        _, p = anderson_darling_pvalue(proj)
        return kids if p < self.alpha else None

    def fit(self, X, y=None):
        self._check_params()
        X = check_X(self, X, reset=True)
        return self._fit(X)

    def _fit(self, X):
        """:meth:`fit` on a finite (n, d) float64 array, without scikit-learn's input checks.

        The pipeline fits one G-means per leaf on angles it made itself; the
        checks cost more than the clustering there.
        """
        self._check_params()
        self.n_features_in_ = int(X.shape[1])
        rng = seeded_rng(self)
        C = X.mean(axis=0, keepdims=True)
        C, labels, n_iter = kmeans(X, C, self.max_iter)
        while True:
            new = []
            changed = False
            k = C.shape[0]
            for j in range(k):
                kids = None
                # splitting adds one cluster: only while that stays within max_clusters
                if len(new) + (k - j) < self.max_clusters:
                    Xj = X[labels == j]
                    kids = self._split(Xj, rng) if len(Xj) else None
                if kids is None:
                    new.append(C[j])
                else:
                    new.extend(kids)
                    changed = True
            C, labels, it = kmeans(X, np.asarray(new), self.max_iter)
            n_iter += it
            if not changed or C.shape[0] >= self.max_clusters:
                break
        order = np.lexsort(C.T[::-1])  # centres sorted (by first coordinate) for a stable output
        C = C[order]
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        self.cluster_centers_ = C
        self.labels_ = inv[labels]
        self.n_clusters_ = int(C.shape[0])
        self.n_iter_ = int(n_iter)
        return self

    def predict(self, X):
        check_is_fitted(self, "cluster_centers_")
        X = check_X(self, X, reset=False)
        return np.argmin(((X[:, None, :] - self.cluster_centers_[None]) ** 2).sum(axis=2), axis=1)
