"""Choosing the leaf's cluster in a box (thesis 4.4, figures 4.9-4.10).

Among the DBSCAN clusters of a box's points, the thesis keeps the one whose
score is "proportional to the quantity of points and inversely proportional to
distance".  We score each cluster as

    score = size ** size_power / distance ** distance_power

with ``distance`` the distance from the viewpoint (camera origin) to the
cluster's centroid and both powers 1 by default (the thesis's proportionality).
Raise ``distance_power`` to favour the nearest leaf more strongly.

Our addition (``coverage_power``, default 0 here, 2 in the pipeline): the score
is also multiplied by ``coverage ** coverage_power``, where ``coverage`` is the
area of the cluster's pixel bounding box (in the image, clipped to the box) over
the box's area.  A detection box is drawn around its leaf, so the leaf's cluster
spans it, while a stalk or a neighbouring leaf crossing the box in front of it
covers only a strip.  On synthetic corn rows this is the difference between a
wrong cluster in about one box in three and one in ten (docs/fusion.md).

Also ours, in the pipeline (:func:`leafkit.fusion.pipeline.level_choice`,
``level_power``): the score times the share of the cluster's normals that are
level, since the detector's targets are nearly level leaves; it needs normals,
so it is applied after this choice, to as few clusters as can change it.

Also ours: :func:`stalk_like` finds clusters that are thin upright cylinders; the
pipeline never chooses them (``exclude``), since a stalk crossing the box in front
of a leaf seen at a grazing angle has more points than the leaf.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from leafkit.errors import InvalidParameter, number


@nb.njit(cache=True, nogil=True)
def _stats(P, lab, UV, k, with_uv):
    sizes = np.zeros(k, np.int64)
    cent = np.zeros((k, 3))
    lo = np.full((k, 2), np.inf)
    hi = np.full((k, 2), -np.inf)
    for i in range(lab.shape[0]):
        c = lab[i]
        if c < 0:
            continue
        sizes[c] += 1
        for d in range(3):
            cent[c, d] += P[i, d]
        if with_uv:
            for d in range(2):
                if UV[i, d] < lo[c, d]:
                    lo[c, d] = UV[i, d]
                if UV[i, d] > hi[c, d]:
                    hi[c, d] = UV[i, d]
    for c in range(k):
        if sizes[c] > 0:
            for d in range(3):
                cent[c, d] /= sizes[c]
    return sizes, cent, lo, hi


@dataclass(frozen=True)
class ClusterChoice:
    """The chosen cluster and every cluster's statistics (index = label)."""

    label: int  # -1 when there is no cluster
    sizes: np.ndarray  # (n_clusters,) points per cluster
    distances: np.ndarray  # (n_clusters,) m, viewpoint to centroid
    scores: np.ndarray  # (n_clusters,)
    coverage: np.ndarray | None = None  # (n_clusters,) bbox area / box area, when uv and box are given
    # (n_clusters,) share of the cluster's normals within level_max_deg of the reference axis, NaN where it was
    # not needed (the pipeline's level factor, :func:`leafkit.fusion.pipeline.level_choice`); None when off
    level_share: np.ndarray | None = None


def choose_cluster(points, labels, viewpoint=(0.0, 0.0, 0.0), size_power: float = 1.0,
                   distance_power: float = 1.0, min_size: int = 1, uv=None, box=None,
                   coverage_power: float = 0.0, exclude=None) -> ClusterChoice:
    """Score the clusters of ``points`` (N, 3) labelled ``labels`` (N,) (-1 = noise) and pick the best.

    Clusters with fewer than ``min_size`` points are never chosen.  With ``uv``
    (N, 2) image pixels of the points and the xyxy ``box``, ``coverage_power`` > 0
    adds the box-coverage factor (see the module text).  ``exclude`` (bool per
    label, e.g. :func:`stalk_like`) marks clusters that are never chosen.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(labels).ravel()
    if lab.shape[0] != P.shape[0]:
        raise InvalidParameter(f"labels must have one entry per point ({P.shape[0]}), got {lab.shape[0]}")
    for name, v in (("size_power", size_power), ("distance_power", distance_power),
                    ("coverage_power", coverage_power)):
        number(name, v, 0.0)
    try:
        vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        vp = np.full(3, np.nan)
    if not np.isfinite(vp).all():
        raise InvalidParameter(f"viewpoint must be 3 finite coordinates, got {viewpoint!r}")
    good = lab >= 0
    k = int(lab[good].max()) + 1 if good.any() else 0
    if k == 0:
        z = np.zeros(0)
        return ClusterChoice(-1, z.astype(np.int64), z, z)
    with_uv = uv is not None and box is not None
    UV = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 2)) if with_uv else np.zeros((1, 2))
    sizes, cent, lo, hi = _stats(np.ascontiguousarray(P), np.ascontiguousarray(lab, dtype=np.int64), UV, k, with_uv)
    dist = np.linalg.norm(cent - vp, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scores = sizes.astype(float) ** size_power / np.maximum(dist, 1e-9) ** distance_power
    coverage = None
    if with_uv:
        x1, y1, x2, y2 = np.asarray(box, dtype=np.float64).reshape(4)
        # pixel-centre coordinates throughout: a point is in the box when x1 - 0.5 <= u < x2 - 0.5
        # (fusion.points), and a cluster's pixels span lo - 0.5 .. hi + 0.5
        w = np.clip(np.minimum(hi[:, 0] + 0.5, x2 - 0.5) - np.maximum(lo[:, 0] - 0.5, x1 - 0.5), 0, None)
        h = np.clip(np.minimum(hi[:, 1] + 0.5, y2 - 0.5) - np.maximum(lo[:, 1] - 0.5, y1 - 0.5), 0, None)
        coverage = w * h / max((x2 - x1) * (y2 - y1), 1e-9)
        if coverage_power > 0:
            scores = scores * coverage**coverage_power
    ok = sizes >= max(1, int(min_size))
    if exclude is not None:
        e = np.asarray(exclude, bool).ravel()[:k]
        ok[:e.size] &= ~e
    scores = np.where(ok, scores, -np.inf)
    label = int(np.argmax(scores)) if np.isfinite(scores).any() else -1
    return ClusterChoice(label, sizes, dist, scores, coverage)


@nb.njit(cache=True, nogil=True)
def _moments(P, lab, k):
    """Points, mean and covariance (unnormalised scatter) of each cluster, one pass plus one."""
    n = np.zeros(k, np.int64)
    mean = np.zeros((k, 3))
    for i in range(lab.shape[0]):
        c = lab[i]
        if c < 0:
            continue
        n[c] += 1
        for d in range(3):
            mean[c, d] += P[i, d]
    for c in range(k):
        if n[c] > 0:
            for d in range(3):
                mean[c, d] /= n[c]
    cov = np.zeros((k, 3, 3))
    for i in range(lab.shape[0]):
        c = lab[i]
        if c < 0:
            continue
        x = P[i, 0] - mean[c, 0]
        y = P[i, 1] - mean[c, 1]
        z = P[i, 2] - mean[c, 2]
        cov[c, 0, 0] += x * x
        cov[c, 0, 1] += x * y
        cov[c, 0, 2] += x * z
        cov[c, 1, 1] += y * y
        cov[c, 1, 2] += y * z
        cov[c, 2, 2] += z * z
    for c in range(k):
        cov[c, 1, 0] = cov[c, 0, 1]
        cov[c, 2, 0] = cov[c, 0, 2]
        cov[c, 2, 1] = cov[c, 1, 2]
    return n, mean, cov


def stalk_like(points, labels, max_width: float = 0.035, axis=(0.0, 1.0, 0.0), max_axis_deg: float = 25.0,
               min_size: int = 1) -> np.ndarray:
    """(n_clusters,) bool: the cluster is a thin upright cylinder, i.e. a stalk, not a leaf (our addition).

    A cluster is stalk-like when the main axis of its points (PCA) lies within
    ``max_axis_deg`` of ``axis`` (the camera's y axis: stalks stand upright in
    front of a level camera), its width across that axis (the 2nd-98th
    percentile range along the second PCA axis) is at most ``max_width`` metres
    (corn stalks are 2-3 cm thick, leaves 5-10 cm wide), and it is at least
    twice as long as it is wide.  A cluster whose standard deviation across the
    axis exceeds ``max_width`` is wider than a stalk without computing the
    percentiles (the test is then False even if a narrow core holds 96 % of it).
    Clusters of fewer than ``min_size`` points are not tested (False).
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(labels).ravel()
    k = int(lab.max()) + 1 if lab.size and lab.max() >= 0 else 0
    out = np.zeros(k, bool)
    if k == 0 or max_width <= 0:
        return out
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    cos_max = np.cos(np.radians(max_axis_deg))
    n, mean, cov = _moments(np.ascontiguousarray(P), np.ascontiguousarray(lab, dtype=np.int64), k)
    for c in range(k):
        if n[c] < max(int(min_size), 10):
            continue
        lam, vec = np.linalg.eigh(cov[c])
        v1, v2 = vec[:, 2], vec[:, 1]
        if abs(v1 @ a) < cos_max or np.sqrt(max(lam[1], 0.0) / n[c]) > max_width:
            continue  # not upright, or far wider than a stalk (a standard deviation across > max_width)
        idx = np.flatnonzero(lab == c)
        q = P[idx[:: max(1, idx.size // 2000)]] - mean[c]  # percentiles from ~2000-4000 of its points
        lo1, hi1 = np.percentile(q @ v1, [2, 98])
        lo2, hi2 = np.percentile(q @ v2, [2, 98])
        width, length = hi2 - lo2, hi1 - lo1
        out[c] = width <= max_width and length >= 2 * width
    return out


def stalk_part(points, max_width: float = 0.035, axis=(0.0, 1.0, 0.0), max_axis_deg: float = 25.0,
               min_points: int = 50, trials: int = 200, max_fit_points: int = 2000, seed: int = 0) -> np.ndarray:
    """(N,) bool: the points of one cluster that belong to a stalk DBSCAN joined to it (our addition).

    A leaf grows out of its stalk and touches it, so DBSCAN often gives a leaf
    and a stretch of stalk one cluster, which :func:`stalk_like` (a whole
    cluster that is a stalk) does not catch.  Here a line within ``max_axis_deg``
    of ``axis`` is fitted by RANSAC (``trials`` pairs of points at least 3 cm
    apart along it, drawn with ``seed`` from at most ``max_fit_points`` points)
    to the most points within ``max_width / 2`` of it (the tube), then refitted
    (PCA) to those points.  Along the line, in 1 cm slices, the tube's points
    are a stalk where the cluster is thin: the shell around the tube (up to
    ``max_width`` from the line) holds at most a tenth as many points as the
    tube.  A leaf face-on that runs along the line is wider than the tube and
    fills the shell; a leaf crossing the stalk fills it only in a few slices.
    The thin slices must add up to at least twice ``max_width`` (the stalk test's
    length rule) and ``min_points`` points, else nothing is a stalk.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(P.shape[0], bool)
    if P.shape[0] < min_points or max_width <= 0:
        return out
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    cos_max = np.cos(np.radians(max_axis_deg))
    rng = np.random.default_rng(seed)
    Q = P[rng.choice(P.shape[0], max_fit_points, replace=False)] if P.shape[0] > max_fit_points else P
    i, j = rng.integers(0, Q.shape[0], (2, trials))
    d = Q[j] - Q[i]
    length = np.linalg.norm(d, axis=1)
    keep = (length >= 0.03) & (np.abs(d @ a) >= cos_max * length)
    if not keep.any():
        return out
    i, u = i[keep], d[keep] / length[keep, None]
    t = 0.5 * max_width
    best, best_n = -1, 0
    for k in range(i.size):  # tube counts of each candidate line (a few hundred lines, ~2000 points)
        r = Q - Q[i[k]]
        dist2 = np.einsum("ij,ij->i", r, r) - (r @ u[k]) ** 2
        n = int(np.count_nonzero(dist2 <= t * t))
        if n > best_n:
            best, best_n = k, n
    if best_n < min(min_points, Q.shape[0]) // 2:
        return out
    r = Q - Q[i[best]]
    tube = np.einsum("ij,ij->i", r, r) - (r @ u[best]) ** 2 <= t * t
    c = Q[tube].mean(axis=0)
    v = np.linalg.eigh(np.cov((Q[tube] - c).T))[1][:, 2]  # refitted axis
    if abs(v @ a) < cos_max:
        return out
    r = P - c
    s = r @ v
    dist = np.sqrt(np.maximum(np.einsum("ij,ij->i", r, r) - s**2, 0.0))
    in_tube, in_shell = dist <= t, (dist > t) & (dist <= max_width)
    bins = np.floor(s / 0.01).astype(np.int64)
    bins -= bins.min()
    n_tube = np.bincount(bins[in_tube], minlength=bins.max() + 1)
    n_shell = np.bincount(bins[in_shell], minlength=bins.max() + 1)
    thin = (n_tube >= 3) & (n_shell <= 0.1 * n_tube)
    if thin.sum() * 0.01 < 2 * max_width:
        return out
    first, last = np.flatnonzero(thin)[[0, -1]]
    thin[first:last + 1] = True  # the stalk runs on behind the leaves that cross it
    out = in_tube & thin[bins]
    return out if out.sum() >= min_points else np.zeros(P.shape[0], bool)
