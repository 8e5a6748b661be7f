"""DBSCAN in the FDBSCAN form of the thesis's Algorithm 1 (Liu 2006), near-linear.

Algorithm 1 sorts the data, visits every point once, marks points with fewer
than MinPts neighbours within eps (the point itself included) as noise, and lets
each core point join the cluster of an already classified core neighbour
(``getfirstcoreId``) or open a new one.  That is a union of core points whose
distance is at most eps, which is what :func:`dbscan` computes:

1. sort the points into cells of side eps/sqrt(3) (:mod:`leafkit.fusion._cells`):
   two points of a cell are always within eps;
2. core points: every point of a cell with at least MinPts points, else those
   whose count of eps-neighbours (over the 5x5x5 cells around) reaches MinPts;
3. union-find: the core points of a cell together, and two neighbouring cells
   as soon as one core pair between them is within eps (skipped when already joined);
4. a border point (not core, but within eps of a core point) joins the cluster
   of its neighbouring core point with the lowest label; the rest is noise (-1).

Clusters are numbered by their lowest-indexed core point, as scikit-learn
numbers them, so the core points, the noise and the labels of core points are
exactly scikit-learn's.  A border point within eps of two clusters goes to the
one with the lower label; scikit-learn gives it to the cluster that reached it
first during its expansion, which is the same cluster in every case we tested,
but DBSCAN itself does not define it (Ester et al. 1996), so do not rely on it.

Why by hand: scikit-learn's DBSCAN keeps every neighbourhood in memory at once
(O(n k) integers) and open3d's cluster_dbscan does the same; this one keeps O(n)
state and, on a leaf cloud, skips nearly all distance tests (benchmarks/bench_fusion.py).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from sklearn.base import BaseEstimator, ClusterMixin

from leafkit.errors import InvalidParameter, positive
from leafkit.fusion._cells import dbscan_cells
from leafkit.fusion._grid import window_radius

NOISE = -1


def _as_points(X, name: str = "points") -> np.ndarray:
    try:
        arr = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be a numeric (N, 3) array, got {type(X).__name__}") from None
    if arr.ndim != 2 or not 1 <= arr.shape[1] <= 3:
        raise InvalidParameter(f"{name} must be an (N, D) array with D = 1, 2 or 3, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidParameter(f"{name} must be finite, found {int((~np.isfinite(arr)).any(axis=1).sum())} rows with NaN/inf")
    if arr.shape[1] < 3:
        arr = np.hstack([arr, np.zeros((arr.shape[0], 3 - arr.shape[1]))])
    return arr


def _check_params(eps, min_samples) -> tuple[float, int]:
    try:
        e = float(eps)
    except (TypeError, ValueError):
        raise InvalidParameter(f"eps must be a positive distance (m), got {eps!r}") from None
    if not np.isfinite(e) or e <= 0:
        raise InvalidParameter(f"eps must be a positive distance (m), got {eps!r}")
    if isinstance(min_samples, bool) or not isinstance(min_samples, int | np.integer) or min_samples < 1:
        raise InvalidParameter(f"min_samples must be an integer >= 1, got {min_samples!r}")
    return e, int(min_samples)


@nb.njit(cache=True, nogil=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@nb.njit(cache=True, nogil=True)
def _find32(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def dbscan(points, eps: float, min_samples: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Cluster ``points`` with DBSCAN (Algorithm 1).

    Parameters
    ----------
    points : (N, D) array, D <= 3
        Coordinates (m).
    eps : float
        Neighbourhood radius (m); a neighbour is at distance <= eps.
    min_samples : int
        MinPts: a point is core when its eps-neighbourhood, itself included,
        holds at least this many points.

    Returns
    -------
    labels : (N,) int64
        Cluster of each point, 0, 1, ... numbered by their lowest-indexed core
        point; -1 for noise.
    core : (N,) bool
        True for core points.
    """
    eps, min_samples = _check_params(eps, min_samples)
    pts = _as_points(points)
    n = pts.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    return dbscan_cells(pts, eps, min_samples)


class FDBSCAN(ClusterMixin, BaseEstimator):
    """DBSCAN estimator (scikit-learn API) over :func:`dbscan`.

    Parameters
    ----------
    eps : float, default 0.008
        Neighbourhood radius in the points' unit (m); the default is ``FusionParams.eps``.
    min_samples : int, default 10
        MinPts, the point itself included.

    Attributes
    ----------
    labels_ : (N,) int64
        Cluster per point, -1 for noise.
    core_sample_indices_ : (n_core,) int64
        Indices of the core points.
    components_ : (n_core, D)
        The core points.
    n_features_in_ : int
        D.
    """

    def __init__(self, eps: float = 0.008, min_samples: int = 10):
        self.eps = eps
        self.min_samples = min_samples

    def fit(self, X, y=None):
        _as_points(X)  # an InvalidParameter for text, NaN or a wrong shape
        X = np.asarray(X, dtype=float)
        labels, core = dbscan(X, self.eps, self.min_samples)
        self.labels_ = labels
        self.core_sample_indices_ = np.flatnonzero(core)
        self.components_ = X[core].copy()
        self.n_features_in_ = int(X.shape[1])
        return self


def cluster_sizes(labels: np.ndarray) -> np.ndarray:
    """Points per cluster label 0..max (noise excluded); (n_clusters,) int64."""
    labels = np.asarray(labels)
    good = labels[labels >= 0]
    return np.bincount(good) if good.size else np.zeros(0, np.int64)


def largest_cluster(labels: np.ndarray) -> int:
    """Label of the cluster with the most points (ties: lowest label), -1 when all is noise."""
    sizes = cluster_sizes(labels)
    return int(np.argmax(sizes)) if sizes.size else NOISE


# ---------------------------------------------------------------------------
# The same algorithm on an organized depth image.
#
# When the points come from one depth image (P[v, u] = Z K^-1 [u, v, 1]), the
# eps-neighbours of a pixel's point lie in a small pixel window whose size
# follows from its depth (leafkit.fusion._grid.window_radius); walking that
# window needs no sorting and no grid, about 5x fewer distance tests than the
# 27 grid cells.  The result is the same as dbscan() on the valid pixels'
# points taken in raster order (tested).
# ---------------------------------------------------------------------------


@nb.njit(cache=True, nogil=True)
def _org_count(P, valid, eps, fx, fy, cap):
    h, w = valid.shape
    e2 = eps * eps
    cnt = np.zeros((h, w), np.int64)
    for v in range(h):
        for u in range(w):
            if not valid[v, u]:
                continue
            x = P[v, u, 0]
            y = P[v, u, 1]
            z = P[v, u, 2]
            ru, rv = window_radius(x, y, z, eps, fx, fy)
            if ru < 0:
                ru, rv = w, h
            c = 0
            for vv in range(max(0, v - rv), min(h, v + rv + 1)):
                for uu in range(max(0, u - ru), min(w, u + ru + 1)):
                    if valid[vv, uu]:
                        dx = P[vv, uu, 0] - x
                        dy = P[vv, uu, 1] - y
                        dz = P[vv, uu, 2] - z
                        if dx * dx + dy * dy + dz * dz <= e2:
                            c += 1
                            if c >= cap:
                                break
                if c >= cap:
                    break
            cnt[v, u] = c
    return cnt


@nb.njit(cache=True, nogil=True)
def _org_label(P, valid, core, eps, fx, fy):
    h, w = valid.shape
    n = h * w
    e2 = eps * eps
    parent = np.arange(n).astype(np.int32)
    # union of core pairs: each pair is seen from its earlier (raster) pixel
    for v in range(h):
        for u in range(w):
            if not core[v, u]:
                continue
            i = v * w + u
            a = _find32(parent, i)
            x = P[v, u, 0]
            y = P[v, u, 1]
            z = P[v, u, 2]
            ru, rv = window_radius(x, y, z, eps, fx, fy)
            if ru < 0:
                ru, rv = w, h
            for vv in range(v, min(h, v + rv + 1)):
                u0 = u + 1 if vv == v else max(0, u - ru)
                for uu in range(u0, min(w, u + ru + 1)):
                    if core[vv, uu] and parent[vv * w + uu] != a:
                        dx = P[vv, uu, 0] - x
                        dy = P[vv, uu, 1] - y
                        dz = P[vv, uu, 2] - z
                        if dx * dx + dy * dy + dz * dz <= e2:
                            b = _find32(parent, vv * w + uu)
                            if a != b:
                                if a < b:
                                    parent[b] = a
                                else:
                                    parent[a] = b
                                    a = b
    # clusters numbered by their first core pixel in raster order
    lab = np.full((h, w), -1, np.int64)
    root_label = np.full(n, -1, np.int64)
    nxt = 0
    for v in range(h):
        for u in range(w):
            if core[v, u]:
                r = _find32(parent, v * w + u)
                if root_label[r] < 0:
                    root_label[r] = nxt
                    nxt += 1
                lab[v, u] = root_label[r]
    # border points: the lowest label among core neighbours
    out = lab.copy()
    for v in range(h):
        for u in range(w):
            if not valid[v, u] or core[v, u]:
                continue
            x = P[v, u, 0]
            y = P[v, u, 1]
            z = P[v, u, 2]
            ru, rv = window_radius(x, y, z, eps, fx, fy)
            if ru < 0:
                ru, rv = w, h
            best = -1
            for vv in range(max(0, v - rv), min(h, v + rv + 1)):
                for uu in range(max(0, u - ru), min(w, u + ru + 1)):
                    if core[vv, uu]:
                        dx = P[vv, uu, 0] - x
                        dy = P[vv, uu, 1] - y
                        dz = P[vv, uu, 2] - z
                        if dx * dx + dy * dy + dz * dz <= e2:
                            if best < 0 or lab[vv, uu] < best:
                                best = lab[vv, uu]
            out[v, u] = best
    return out


def dbscan_organized(points_image, valid, eps: float, min_samples: int, fx: float, fy: float):
    """DBSCAN over the valid pixels of an organized point image.

    Parameters
    ----------
    points_image : (H, W, 3) float
        Point of each pixel in the camera frame (m), as ``depth_to_points`` of a
        pinhole depth camera with focal lengths ``fx``, ``fy`` (pixels) makes it.
    valid : (H, W) bool
        Pixels that take part (finite, in the box, nearer than the threshold).
    eps, min_samples : as :func:`dbscan`.

    Returns
    -------
    labels : (H, W) int64
        -1 for noise and for pixels not valid.  Equal to ``dbscan(points_image[valid])``
        (raster order) for core points and noise.
    core : (H, W) bool
    """
    eps, min_samples = _check_params(eps, min_samples)
    P = np.ascontiguousarray(points_image, dtype=np.float64)
    valid = np.ascontiguousarray(valid, dtype=bool)
    if P.ndim != 3 or P.shape[2] != 3 or valid.shape != P.shape[:2]:
        raise InvalidParameter(
            f"points_image must be (H, W, 3) with valid (H, W), got {P.shape} and {valid.shape}"
        )
    valid = valid & np.isfinite(P).all(axis=2)
    fx, fy = positive("fx (pixels)", fx), positive("fy (pixels)", fy)  # 0 or NaN made every window empty
    cnt = _org_count(P, valid, eps, float(fx), float(fy), min_samples)
    core = valid & (cnt >= min_samples)
    labels = _org_label(P, valid, core, eps, float(fx), float(fy))
    return labels, core
