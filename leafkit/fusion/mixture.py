"""Gaussian mixture fitted by EM (thesis Algorithm 4), initialised by k-means.

E-step: responsibilities R_ij = pi_j N(x_i | mu_j, Sigma_j) / sum_l pi_l N(x_i | mu_l, Sigma_l)
(computed in log space); M-step: pi_j = sum_i R_ij / n, mu_j = sum_i R_ij x_i / (n pi_j),
Sigma_j = sum_i R_ij (x_i - mu_j)(x_i - mu_j)^T / (n pi_j) + reg_covar I.
EM stops when the largest change of a mean is at most ``tol`` (Algorithm 4's
"change > eps" test) or after ``max_iter`` iterations.

Initialisation (what the thesis leaves open): the means come from k-means
(Algorithm 2; from ``means_init`` when given, else from ``n_components``
k-means++-style seeds drawn with ``random_state``).  Algorithm 4 starts every
covariance at the identity, which depends on the data's unit (1 deg^2 for
angles); we start weights and covariances from the k-means partition instead,
as scikit-learn does, which gives the same fixed point and is unit-free.

Why by hand: the model is small and the thesis's algorithm is the object of
study; the tests check it against scikit-learn's GaussianMixture (means within
0.1 degree on the same data and start).  On one leaf's angles this runs in well
under a millisecond, where GaussianMixture's per-fit checks cost several.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from sklearn.base import BaseEstimator, DensityMixin
from sklearn.utils.validation import check_is_fitted

from leafkit.errors import InvalidParameter, number
from leafkit.fusion.gmeans import check_X, kmeans, seeded_rng

_LOG_2PI = np.log(2.0 * np.pi)
_COLLAPSED = ("a mixture component collapsed onto identical values (variance 0, reg_covar = 0): "
              "use reg_covar > 0 or fewer components")


def logsumexp(a, axis=1):
    """log(sum(exp(a))) along ``axis``, stable (scipy's version costs more in checks than in work here)."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.log(np.sum(np.exp(a - m), axis=axis)) + np.squeeze(m, axis=axis)


@nb.njit(cache=True, nogil=True)
def _em_1d(x, w, mu, var, tol, max_iter, reg):
    """EM for a 1-D mixture, in place on (w, mu, var); returns (n_iter, converged, mean log-likelihood).

    The pipeline fits one per leaf; a compiled loop over n x k keeps each
    iteration in microseconds (the numpy version of fit() does the same steps).
    The sums are taken about each component's previous mean, so that the variance
    does not cancel away on data far from 0 (x + 1e9), and a component that holds
    no point keeps its mean instead of falling to 0.  n_iter = -1: a variance is 0
    (reg_covar = 0 and a component on identical values).
    """
    n = x.shape[0]
    k = mu.shape[0]
    logp = np.empty(k)
    rsum = np.empty(k)
    rx = np.empty(k)
    rxx = np.empty(k)
    ll = -np.inf
    c0 = np.empty(k)
    iv = np.empty(k)
    for it in range(1, max_iter + 1):
        for j in range(k):
            if not var[j] > 0.0:
                return -1, False, ll
            rsum[j] = 0.0
            rx[j] = 0.0
            rxx[j] = 0.0
            c0[j] = np.log(w[j]) - 0.5 * np.log(2.0 * np.pi * var[j])
            iv[j] = 0.5 / var[j]
        tot = 0.0
        for i in range(n):
            m = -np.inf
            for j in range(k):
                d = x[i] - mu[j]
                logp[j] = c0[j] - d * d * iv[j]
                if logp[j] > m:
                    m = logp[j]
            s = 0.0
            for j in range(k):
                logp[j] = np.exp(logp[j] - m)
                s += logp[j]
            tot += m + np.log(s)
            for j in range(k):
                r = logp[j] / s
                d = x[i] - mu[j]
                rsum[j] += r
                rx[j] += r * d
                rxx[j] += r * d * d
        ll = tot / n
        shift = 0.0
        for j in range(k):
            nk = rsum[j] + 10 * 2.220446049250313e-16
            step = rx[j] / nk
            new_mu = mu[j] + step
            v = rxx[j] / nk - step * step
            if v < 0.0:
                v = 0.0
            var[j] = v + reg
            w[j] = nk / n
            if abs(new_mu - mu[j]) > shift:
                shift = abs(new_mu - mu[j])
            mu[j] = new_mu
        if shift <= tol:
            return it, True, ll
    return max_iter, False, ll


def _kmeanspp(X, k, rng):
    """k-means++ seeds."""
    n = X.shape[0]
    C = [X[rng.integers(n)]]
    for _ in range(1, k):
        d2 = np.min(((X[:, None, :] - np.asarray(C)[None]) ** 2).sum(axis=2), axis=1)
        tot = d2.sum()
        C.append(X[rng.choice(n, p=d2 / tot)] if tot > 0 else X[rng.integers(n)])
    return np.asarray(C)


class GaussianMixtureEM(DensityMixin, BaseEstimator):
    """Full-covariance Gaussian mixture fitted by EM (scikit-learn API).

    Parameters
    ----------
    n_components : int, default 1
    tol : float, default 1e-6
        EM stops when no mean moves more than this (data units).
    max_iter : int, default 500
    reg_covar : float, default 1e-6
        Added to each covariance's diagonal, in the data's unit squared (as scikit-learn's):
        data spread over less than ~1e-3 (radians of one flat part, metres of a leaf) needs a
        smaller one, or the components merge.  0 is allowed; a component that collapses onto
        identical values then raises InvalidParameter.
    means_init : (n_components, d) array or None
        Start of k-means; None draws k-means++ seeds.  A component that k-means leaves
        without a point (more components than distinct values) keeps its start as its mean,
        with a weight of about 0.

    ``X`` is (n_samples, n_features): a 1-D array is refused (``X.reshape(-1, 1)`` for angles),
    and so are NaN/inf, as scikit-learn refuses them (InvalidParameter, a ValueError).
    random_state : int, Generator or None

    Attributes
    ----------
    weights_ : (k,)
    means_ : (k, d)
    covariances_ : (k, d, d)
    converged_ : bool
    n_iter_ : int
    lower_bound_ : float
        Mean log-likelihood per sample at the end.
    n_features_in_ : int
    """

    def __init__(self, n_components=1, tol=1e-6, max_iter=500, reg_covar=1e-6, means_init=None, random_state=0):
        self.n_components = n_components
        self.tol = tol
        self.max_iter = max_iter
        self.reg_covar = reg_covar
        self.means_init = means_init
        self.random_state = random_state

    # --- helpers -----------------------------------------------------------
    def _check_params(self, X):
        k = self.n_components
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise InvalidParameter(f"n_components must be an integer >= 1, got {k!r}")
        if k > X.shape[0]:
            raise InvalidParameter(f"n_components={k} must be at most the number of samples, got {X.shape[0]} samples")
        for name in ("tol", "reg_covar"):
            v = getattr(self, name)
            number(name, v, 0.0)  # finite: reg_covar nan or inf made every mean NaN
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int | np.integer) or self.max_iter < 1:
            raise InvalidParameter(f"max_iter must be an integer >= 1, got {self.max_iter!r}")

    def _log_gauss(self, X):
        """(n, k) log N(x_i | mu_j, Sigma_j)."""
        n, d = X.shape
        if d == 1:  # the pipeline's case (angles): no factorisation needed
            var = self.covariances_[:, 0, 0]
            return -0.5 * (_LOG_2PI + np.log(var) + (X - self.means_[:, 0]) ** 2 / var)
        out = np.empty((n, self.means_.shape[0]))
        for j, (mu, S) in enumerate(zip(self.means_, self.covariances_, strict=True)):
            L = np.linalg.cholesky(S)
            z = np.linalg.solve(L, (X - mu).T)
            out[:, j] = -0.5 * (d * _LOG_2PI + (z * z).sum(axis=0)) - np.log(np.diag(L)).sum()
        return out

    def _m_step(self, X, R, prev):
        """Weights, means and covariances from responsibilities R; means as ``prev`` + the mean offset
        from it, so that a component with no responsibility keeps ``prev`` instead of falling to 0."""
        n, d = X.shape
        nk = R.sum(axis=0) + 10 * np.finfo(float).eps
        self.weights_ = nk / n
        self.means_ = prev + np.stack([R[:, j] @ (X - prev[j]) for j in range(R.shape[1])]) / nk[:, None]
        if d == 1:
            var = (R * (X - self.means_[:, 0]) ** 2).sum(axis=0) / nk + self.reg_covar
            self.covariances_ = var[:, None, None]
            return
        cov = np.empty((R.shape[1], d, d))
        for j in range(R.shape[1]):
            D = X - self.means_[j]
            cov[j] = (R[:, j, None] * D).T @ D / nk[j]
            cov[j].flat[:: d + 1] += self.reg_covar
        self.covariances_ = cov

    # --- API -------------------------------------------------------------
    def fit(self, X, y=None):
        X = check_X(self, X, reset=True, ensure_min_samples=2)
        return self._fit(X)

    def _fit(self, X):
        """:meth:`fit` on a finite (n, d) float64 array (n >= 2), without scikit-learn's input checks."""
        self.n_features_in_ = int(X.shape[1])
        self._check_params(X)
        k = int(self.n_components)
        rng = seeded_rng(self)
        if self.means_init is not None:
            want = f"means_init must be ({k}, {X.shape[1]}) finite numbers, got {np.shape(self.means_init)}"
            try:
                M0 = np.asarray(self.means_init, dtype=np.float64)
            except (TypeError, ValueError):
                raise InvalidParameter(want) from None
            if M0.size != k * X.shape[1] or not np.isfinite(M0).all():
                raise InvalidParameter(want)
            M0 = M0.reshape(k, -1)
        else:
            M0 = _kmeanspp(X, k, rng)
        C, labels = kmeans(X, M0)[:2]  # an empty cluster keeps its start
        R = np.zeros((X.shape[0], k))
        R[np.arange(X.shape[0]), labels] = 1.0
        self._m_step(X, R, C)
        self.converged_ = False
        ll = -np.inf
        if X.shape[1] == 1:
            w = self.weights_.copy()
            mu = self.means_[:, 0].copy()
            var = self.covariances_[:, 0, 0].copy()
            n_iter, conv, ll = _em_1d(X[:, 0], w, mu, var, float(self.tol), int(self.max_iter), float(self.reg_covar))
            if n_iter < 0:
                raise InvalidParameter(_COLLAPSED)
            self.weights_, self.means_, self.covariances_ = w, mu[:, None], var[:, None, None]
            self.n_iter_, self.converged_, self.lower_bound_ = int(n_iter), bool(conv), float(ll)
            return self
        for it in range(1, int(self.max_iter) + 1):
            try:
                logp = self._log_gauss(X) + np.log(self.weights_)
            except np.linalg.LinAlgError:
                raise InvalidParameter(_COLLAPSED) from None
            norm = logsumexp(logp, axis=1)
            ll = float(norm.mean())
            R = np.exp(logp - norm[:, None])
            old = self.means_
            self._m_step(X, R, old)
            self.n_iter_ = it
            if float(np.max(np.linalg.norm(self.means_ - old, axis=1))) <= self.tol:
                self.converged_ = True
                break
        self.lower_bound_ = ll
        return self

    def score_samples(self, X):
        """(n,) log density of each sample."""
        check_is_fitted(self, "means_")
        X = check_X(self, X, reset=False)
        return logsumexp(self._log_gauss(X) + np.log(self.weights_), axis=1)

    def predict_proba(self, X):
        """(n, k) responsibilities."""
        check_is_fitted(self, "means_")
        X = check_X(self, X, reset=False)
        logp = self._log_gauss(X) + np.log(self.weights_)
        return np.exp(logp - logsumexp(logp, axis=1)[:, None])

    def predict(self, X):
        """(n,) most probable component."""
        return np.argmax(self.predict_proba(X), axis=1)

    def fit_predict(self, X, y=None):
        return self.fit(X).predict(X)

    def score(self, X, y=None):
        """Mean log-likelihood per sample."""
        return float(self.score_samples(X).mean())

    def _n_parameters(self):
        k, d = self.means_.shape
        return int(k * d * (d + 1) / 2 + k * d + k - 1)

    def bic(self, X):
        """Bayesian information criterion on X (lower is better)."""
        X = np.asarray(X, dtype=np.float64)
        return -2 * self.score(X) * X.shape[0] + self._n_parameters() * np.log(X.shape[0])

    def aic(self, X):
        X = np.asarray(X, dtype=np.float64)
        return -2 * self.score(X) * X.shape[0] + 2 * self._n_parameters()
