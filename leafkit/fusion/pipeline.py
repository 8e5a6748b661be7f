"""The fusion pipeline (thesis figure 4.1): depth + boxes + rig -> one LeafEstimate per box.

Per box: points in the box (:mod:`~leafkit.fusion.points`), DBSCAN
(:mod:`~leafkit.fusion.dbscan`), the cluster choice
(:mod:`~leafkit.fusion.select`, then :func:`level_choice`), then :func:`estimate_leaf`'s steps on the
chosen cluster: PCA normals oriented to the viewpoint, rolling angles, G-means
for k, EM for the mixture, classification, DBSCAN again per component and the
grasp points (:mod:`~leafkit.fusion.grasp`).

Frames of reference: points, normals and grasp points are in the colour
camera's frame (the boxes' camera); the viewpoint is its origin.  The normals
run on the depth camera's organized pixel grid (7x7 windows of the chosen
cluster's pixels, summed-area tables), which with the cell-based DBSCAN is what
makes a frame take milliseconds.

Depth stretch (``depth_stretch``, default 2): both DBSCANs of :func:`fuse`
run on (x, y, z / 2), i.e. two points are neighbours when their lateral
distance is within eps and their depth difference within 2 eps.  A leaf part
seen at a grazing angle has its depth pixels spread along the line of sight
(75 deg from face-on at 0.5 m: ~5 mm between neighbouring pixels), and the
D435i's error is along the line of sight too; with the plain metric such a
part, or the edge-on fold between two parts, falls apart into its own cluster
and the box keeps only one part of the leaf.  ``depth_stretch=1`` is the
plain metric (:func:`estimate_leaf` on a bare cloud always uses it).

Subsampling: G-means and EM are fitted on at most ``fit_samples`` angles drawn
with ``random_state`` (a leaf gives up to ~15k); every point is then classified
by the fitted mixture.  The mixture's moments change by a fraction of a degree
(tested against the full fit).

Nothing here raises for an empty box: no depth in the box, only DBSCAN noise,
or too few points with a normal give a LeafEstimate with ``status="empty"``
and the ``reason``.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from dataclasses import replace as dc_replace
from typing import Any

import numba as nb
import numpy as np

from leafkit.camera import check_rig
from leafkit.errors import InvalidParameter, number
from leafkit.fusion._cells import dbscan_cells
from leafkit.fusion.angles import Y_AXIS, rolling_angles
from leafkit.fusion.fragments import join_fragments
from leafkit.fusion.gmeans import GMeans
from leafkit.fusion.grasp import grasp_points
from leafkit.fusion.mixture import GaussianMixtureEM
from leafkit.fusion.normals import _cluster_window_normals, auto_radius, estimate_normals
from leafkit.fusion.points import BoxPoints, check_boxes, depth_in_metres, select_points
from leafkit.fusion.select import choose_cluster, stalk_like, stalk_part


@dataclass(frozen=True)
class FusionParams:
    """Every setting of the pipeline (SI units), with the defaults we use.

    The thesis gives none of these values; they are chosen for a D435i at
    0.3-1 m (point spacing 1-3 mm, depth noise 1-4 mm) and documented in
    docs/fusion.md.
    """

    max_depth: float = 1.0  # m, farther points are dropped (thesis 4.3); math.inf keeps every point
    eps: float = 0.008  # m, DBSCAN radius (grazing views of horizontal leaves space rows several mm apart)
    min_samples: int = 10  # DBSCAN MinPts (the point included)
    size_power: float = 1.0  # cluster score = size**a / distance**b
    distance_power: float = 1.0
    coverage_power: float = 2.0  # our addition: x (cluster bbox area / box area)**c; 0 = the thesis's score
    level_power: float = 1.0  # our addition: x (share of level normals)**l (level_choice); 0 = off
    level_max_deg: float = 45.0  # a normal within this of the reference axis is level (a target's 30 deg + pitch)
    min_cluster_points: int = 50  # a chosen cluster needs this many points
    normal_radius: float | None = None  # m, PCA ball of estimate_leaf; None = auto (normal_neighbours)
    normal_neighbours: int = 20  # auto radius: median distance to this many nearest neighbours
    normal_window: int = 7  # px, PCA neighbourhood of fuse (organized pixels)
    normals: str = "window"  # fuse: "window" (pixel windows, real time) or "radius" (3-D ball, as estimate_leaf)
    gmeans_alpha: float = 1e-6  # significance of the Anderson-Darling tests
    max_components: int = 8  # G-means cap; 6 left small parts without a component (docs/fusion.md, Accuracy)
    min_component_size: int = 25
    test_samples: int = 400  # points per Anderson-Darling test
    min_separation_deg: float = 6.0  # G-means does not split a cluster into children closer than this
    em_tol_deg: float = 0.01  # EM stops when no mean moves more than this
    em_max_iter: int = 200
    component_angle: str = "median"  # reported angle of a component: "median" of its points (ours) or mixture "mean" (thesis)
    fit_samples: int = 2000  # angles G-means and EM are fitted on (at most)
    component_eps: float | None = None  # DBSCAN radius per component; None = eps
    component_min_samples: int | None = None  # None = min_samples
    fragment_gap_px: int = 30  # depth px: join pieces of a leaf cut apart by a nearer occluder (fusion.fragments); 0 = off
    fragment_depth_tol: float = 0.04  # m
    fragment_slope: float = 4.0  # depth difference allowed per metre of gap between the pieces (fragments.py)
    fragment_max_behind_share: float = 0.2
    stalk_max_width: float = 0.035  # m: thin upright clusters (stalks, select.stalk_like) are never chosen or joined; 0 = off
    stalk_part_points: int = 50  # a stretch of stalk DBSCAN joined to a leaf (select.stalk_part, this many points) is dropped; 0 = kept
    depth_stretch: float = 2.0  # first DBSCAN on (x, y, z / this): eps along the depth axis x this (docs/fusion.md)
    random_state: int = 0
    reference: tuple[float, float, float] = (0.0, 1.0, 0.0)  # rolling-angle reference direction

    def __post_init__(self):
        # every setting is checked here (the dataclass is frozen), so fuse and estimate_leaf need not
        def num(name, low=0.0, high=math.inf, **kw):
            v = number(f"fusion parameter {name}", getattr(self, name), low, high, **kw)
            if kw.get("integer") and v is not None:  # 2000.0 is kept as 2000: numpy wants an int as a count
                object.__setattr__(self, name, v)

        if self.max_depth != math.inf:  # inf: no depth limit
            num("max_depth", low_open=True)
        for name in ("eps", "fragment_depth_tol", "depth_stretch"):
            num(name, low_open=True)
        num("level_max_deg", 0.0, 90.0, low_open=True)
        for name in ("size_power", "distance_power", "coverage_power", "level_power", "fragment_slope", "stalk_max_width",
                     "min_separation_deg", "em_tol_deg"):
            num(name)
        num("fragment_gap_px", integer=True)  # 0: no joining of pieces
        num("stalk_part_points", integer=True)  # 0: stalks joined to a leaf are kept
        for name in ("min_samples", "min_cluster_points", "normal_neighbours", "max_components",
                     "min_component_size", "test_samples", "em_max_iter", "fit_samples"):
            num(name, 1, integer=True)
        w = self.normal_window
        if isinstance(w, bool) or not isinstance(w, int | np.integer) or w < 3 or w % 2 == 0:
            raise InvalidParameter(f"fusion parameter normal_window must be an odd integer >= 3 (pixels), got {w!r}")
        num("gmeans_alpha", 0.0, 1.0, low_open=True)
        num("fragment_max_behind_share", 0.0, 1.0)
        # 0 means "the default" here, as None does (the pipeline reads them with `or`)
        num("normal_radius", none=True)
        num("component_eps", none=True)
        num("component_min_samples", integer=True, none=True)
        if self.normals not in ("window", "radius"):
            raise InvalidParameter(f"fusion parameter normals must be 'window' or 'radius', got {self.normals!r}")
        if self.component_angle not in ("median", "mean"):
            raise InvalidParameter(f"fusion parameter component_angle must be 'median' or 'mean', got {self.component_angle!r}")
        num("random_state", 0, 2**32 - 1, integer=True)
        ref = self.reference
        try:
            r = np.asarray(ref, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            r = np.zeros(0)
        if isinstance(ref, str | bytes) or r.size != 3 or not np.isfinite(r).all() or not np.linalg.norm(r) > 0:
            raise InvalidParameter(f"fusion parameter reference must be a direction of 3 finite numbers, not all 0 "
                                   f"(e.g. (0, 1, 0)), got {ref!r}")
        object.__setattr__(self, "reference", tuple(float(v) for v in r))

    def replace(self, **kw: Any) -> FusionParams:
        d = asdict(self)
        unknown = set(kw) - set(d)
        if unknown:
            raise InvalidParameter(f"unknown fusion parameter(s) {sorted(unknown)}; known: {sorted(d)}")
        d.update(kw)
        return FusionParams(**d)


@dataclass
class LeafEstimate:
    """What fusion found for one leaf (one box).

    Attributes
    ----------
    status : "ok" or "empty".
    reason : why the estimate is empty ("" when ok).
    angles_deg : (k,) rolling angle of each component (degrees), ascending: the median of the points
        the mixture gives it (``component_angle="median"``, the default) or its mixture mean ("mean").
    variances : (k,) mixture variances (deg^2).
    weights : (k,) mixture weights (sum 1).
    grasp_points : (k, 3) grasp point of each component (m, colour camera frame); NaN if none.
    cluster_sizes : (k,) points in each component's kept DBSCAN cluster.
    best : index of the best component (biggest kept cluster), -1 when none.
    best_grasp_point : (3,) or None.
    best_angle_deg : (property) the angle of component ``best``; NaN when there is none.
    mixture_means_deg : (k,) the mixture's means, in the order of ``angles_deg``.
    n_points : points the estimate used (the chosen cluster).
    box : (4,) or None.
    intermediate : dict of arrays for plots (see :func:`fuse`); not serialised.
    """

    status: str = "empty"
    reason: str = ""
    angles_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    variances: np.ndarray = field(default_factory=lambda: np.zeros(0))
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    grasp_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cluster_sizes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    best: int = -1
    best_grasp_point: np.ndarray | None = None
    n_points: int = 0
    box: np.ndarray | None = None
    mixture_means_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    intermediate: dict = field(default_factory=dict, repr=False)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def mean_angle_deg(self) -> float:
        """Mixture-weighted mean rolling angle: sum of weight x mixture mean (NaN when empty).

        At EM's fixed point this is the mean angle of the fitted points, whatever
        ``component_angle`` reports per component (the medians do not add up to it).
        """
        means = self.mixture_means_deg if self.mixture_means_deg.size == self.weights.size else self.angles_deg
        if means.size == 0:
            return float("nan")
        return float(np.sum(self.weights * means))

    @property
    def best_angle_deg(self) -> float:
        """Rolling angle of the best component (the one of ``best_grasp_point``); NaN when there is none."""
        return float(self.angles_deg[self.best]) if 0 <= self.best < self.angles_deg.size else float("nan")

    def to_dict(self) -> dict:
        """JSON-ready fields (no intermediate arrays)."""

        def lst(a):
            return None if a is None else np.asarray(a, dtype=float).tolist()

        return {
            "box": lst(self.box),
            "status": self.status,
            "reason": self.reason,
            "angles_deg": lst(self.angles_deg),
            "variances": lst(self.variances),
            "weights": lst(self.weights),
            "mixture_means_deg": lst(self.mixture_means_deg),
            "grasp_points": [[None if not np.isfinite(v) else float(v) for v in p] for p in np.asarray(self.grasp_points)],
            "best_grasp_point": lst(self.best_grasp_point),
            "best": int(self.best),
            "best_angle_deg": None if not np.isfinite(self.best_angle_deg) else self.best_angle_deg,
            "cluster_sizes": [int(s) for s in self.cluster_sizes],
            "n_points": int(self.n_points),
        }


def _empty(reason: str, box=None, n_points: int = 0, **inter) -> LeafEstimate:
    return LeafEstimate(status="empty", reason=reason, box=box, n_points=n_points, intermediate=inter)


def _params(params: FusionParams | None, overrides: dict) -> FusionParams:
    if isinstance(params, dict):  # the fields as a mapping, like the keyword overrides
        params = FusionParams().replace(**params)
    elif params is not None and not isinstance(params, FusionParams):
        raise InvalidParameter(f"params must be a FusionParams (or a dict of its fields), got {type(params).__name__}")
    p = params or FusionParams()
    if overrides:
        p = p.replace(**overrides)
    return p


def _component_dbscan(eps: float, min_samples: int, depth_stretch: float = 1.0):
    """DBSCAN of each mixture component's points, all components in one pass.

    Returns ``f(points, component) -> labels`` (-1 = noise or unclassified).
    Each component's points are moved along x, apart from the others by more
    than eps, so no neighbourhood spans two components: core points, noise and
    clusters are those of one DBSCAN per component (tested), with one sort and
    one cell index instead of k.  ``depth_stretch`` divides z first, as for the
    first DBSCAN of :func:`fuse`.
    """

    def run(points, component):
        lab = np.full(points.shape[0], -1, np.int64)
        m = component >= 0
        if not m.any():
            return lab
        Q = points[m] * np.array([1.0, 1.0, 1.0 / depth_stretch])
        c = component[m]
        lo, hi = Q[:, 0].min(), Q[:, 0].max()
        Q[:, 0] += c * (hi - lo + 3.0 * eps)
        lab[m] = dbscan_cells(Q, eps, min_samples)[0]
        return lab

    return run


@nb.njit(cache=True, nogil=True)
def _classify(angles, means, var, weights):
    """Most probable mixture component of each angle (-1 for NaN): argmax of log w - log(var) / 2 - (a - m)^2 / 2 var."""
    k = means.shape[0]
    c0 = np.log(weights) - 0.5 * np.log(var)
    out = np.full(angles.shape[0], -1, np.int64)
    for i in range(angles.shape[0]):
        a = angles[i]
        if not np.isfinite(a):
            continue
        best, arg = -np.inf, 0
        for j in range(k):
            v = c0[j] - 0.5 * (a - means[j]) ** 2 / var[j]
            if v > best:
                best, arg = v, j
        out[i] = arg
    return out


def _component_medians(angles, comp, means, var, weights, order, min_points):
    """Each component's angle as the median of the points the mixture gives it (``component_angle="median"``).

    Why not the mixture mean: where two flat parts meet, the normals of the points on the fold
    lie between the two angles, and EM gives most of them to the smaller part's wider Gaussian,
    whose mean they pull 3-7 deg towards the larger part (seen on the tuning frames, noise-free
    depth; docs/fusion.md).  The median of the classified points stays on the part.  A component
    with fewer than ``min_points`` points keeps its mixture mean.  Components are re-sorted
    ascending (classes and ``order`` follow).
    """
    out = means.copy()
    for c in range(means.size):
        ac = angles[comp == c]
        if ac.size >= min_points:
            out[c] = float(np.median(ac))
    resort = np.argsort(out, kind="stable")
    if np.array_equal(resort, np.arange(out.size)):
        return out, var, weights, comp, order
    rank = np.empty_like(resort)
    rank[resort] = np.arange(resort.size)
    comp = np.where(comp >= 0, rank[np.maximum(comp, 0)], -1)
    return out[resort], var[resort], weights[resort], comp, order[resort]


def _estimate_from_normals(points, normals, p: FusionParams, component_dbscan, box=None, inter=None,
                           sort_angles: bool = False) -> LeafEstimate:
    """Angles -> G-means -> EM -> classes -> per-component DBSCAN -> grasp points.

    ``sort_angles`` (estimate_leaf): G-means and EM see the angles sorted by value before the
    subsample is drawn, so that their fit depends on the angles alone, not on the order of the
    points (G-means' k can jump between 1 and 6 with the subsample on a curved leaf).
    """
    inter = {} if inter is None else inter
    angles = rolling_angles(normals, p.reference)
    good = np.isfinite(angles)
    inter.update(points=points, normals=normals, angles_deg=angles)
    n_good = int(good.sum())
    if n_good < max(p.min_component_size, 10):
        return _empty(f"only {n_good} points have a normal (need {max(p.min_component_size, 10)}): a normal needs "
                      "3 neighbours within the normal radius that do not lie on one line", box,
                      points.shape[0], **inter)
    a = np.sort(angles[good]) if sort_angles else angles[good]
    rng = np.random.default_rng(p.random_state)
    fit = a if a.size <= p.fit_samples else a[rng.choice(a.size, p.fit_samples, replace=False)]
    gm = GMeans(alpha=p.gmeans_alpha, max_clusters=p.max_components, min_cluster_size=p.min_component_size,
                max_test_samples=p.test_samples, min_separation=p.min_separation_deg,
                random_state=p.random_state)._fit(fit[:, None])  # finite float64 angles: no input checks
    em = GaussianMixtureEM(n_components=gm.n_clusters_, means_init=gm.cluster_centers_, tol=p.em_tol_deg,
                           max_iter=p.em_max_iter, random_state=p.random_state)._fit(fit[:, None])
    order = np.argsort(em.means_[:, 0])
    means = em.means_[order, 0]
    var = em.covariances_[order, 0, 0]
    weights = em.weights_[order]
    # classification: the most probable component (GaussianMixtureEM.predict without its input checks)
    comp = _classify(angles, means, var, weights)
    if p.component_angle == "median":
        means, var, weights, comp, order = _component_medians(angles, comp, means, var, weights, order, p.min_component_size)
    lab_all = component_dbscan(points, comp)
    grasp, sizes, kept, best = grasp_points(points, comp, means.size, lambda mask: lab_all[mask])
    inter.update(component=comp, kept=kept, gmeans_centers_deg=np.sort(gm.cluster_centers_[:, 0]),
                 mixture=em, mixture_order=order, mixture_means_deg=em.means_[order, 0])
    return LeafEstimate(
        status="ok", angles_deg=means, variances=var, weights=weights, grasp_points=grasp, cluster_sizes=sizes,
        best=best, best_grasp_point=None if best < 0 else grasp[best].copy(), n_points=int(points.shape[0]),
        box=box, mixture_means_deg=em.means_[order, 0], intermediate=inter,
    )


# One leaf spans well under this (metres); a cloud wider than this is in another unit (millimetres).
MAX_LEAF_EXTENT = 5.0


def estimate_leaf(points, viewpoint=(0.0, 0.0, 0.0), params: FusionParams | None = None, normals=None,
                  **overrides: Any) -> LeafEstimate:
    """Everything after the cluster choice, on one leaf's points.

    Parameters
    ----------
    points : (N, 3) float, one leaf's points in metres, any frame (an array or nested lists;
        float32 is fine).  Rows with a NaN or inf are dropped.  A cloud whose bounding box is
        wider than ``MAX_LEAF_EXTENT`` = 5 m is refused as a unit mistake (millimetres: pass
        ``points / 1000``): ``eps``, ``normal_radius`` and the grasp points are metres.
    viewpoint : (3,) the camera's position in that frame (metres); normals point towards it.
    params : FusionParams (keyword overrides allowed, e.g. ``normal_radius=0.008``).
    normals : (N, 3) optional precomputed normals (then only oriented to the viewpoint).

    The result depends on the set of points, not on their order: the points are put in a
    canonical (sorted) order first, and the intermediate arrays are returned in the order of
    the input's finite rows.  Exact duplicate points get one normal, computed from the distinct
    points (a duplicated cloud would otherwise shrink the auto radius to a few distinct
    neighbours, or to zero).  The grasp points need DBSCAN clusters of ``min_samples`` points
    within ``eps`` (8 mm): on a sparser cloud every component is noise, ``best`` is -1 and the
    grasp points are NaN (pass a larger ``eps``).

    Returns a LeafEstimate (status "empty" with a reason for too few points).
    """
    p = _params(params, overrides)
    def array(name, value):
        if np.iscomplexobj(value):
            raise InvalidParameter(f"{name} must be an (N, 3) array of real numbers, got complex values")
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidParameter(f"{name} must be an (N, 3) array of numbers, got {value!r:.60}") from None
        if a.shape == (0,):  # [] (no points at all, as a list) is the empty (0, 3)
            a = a.reshape(0, 3)
        if a.ndim != 2 or a.shape[1] != 3:  # a (3, N) array is not silently read as (N, 3)
            raise InvalidParameter(f"{name} must be an (N, 3) array, got shape {a.shape}")
        return a

    P = array("points", points)
    try:
        vp = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        vp = np.zeros(0)
    if vp.shape != (3,) or not np.isfinite(vp).all():
        raise InvalidParameter(f"viewpoint must be 3 finite coordinates, got {viewpoint!r}")
    if normals is not None:
        normals = array("normals", normals)
        if normals.shape != P.shape:
            raise InvalidParameter(f"normals must have one row per point ({P.shape[0]}), got {normals.shape[0]}")
    finite = np.isfinite(P).all(axis=1)
    P = P[finite] + 0.0  # + 0.0: -0.0 becomes 0.0, so that equal points sort and compare as equal
    if P.shape[0] == 0:
        return _empty("no points (or only NaN points)")
    extent = float(np.ptp(P, axis=0).max())
    if extent > MAX_LEAF_EXTENT:
        raise InvalidParameter(
            f"points span {extent:.4g} along one axis, but estimate_leaf takes metres and one leaf spans well "
            f"under {MAX_LEAF_EXTENT:g} m: millimetres? pass points / 1000 (and the viewpoint in metres)")
    # canonical order (sorted rows, duplicates side by side): the result is a function of the point set
    uniq, inv = np.unique(P, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(inv, kind="stable")
    Ps = uniq[inv[order]]
    if normals is None:
        if extent == 0.0:
            return _empty(f"all {P.shape[0]} points lie at one place: no surface", n_points=P.shape[0])
        if uniq.shape[0] < 4:
            return _empty(f"only {uniq.shape[0]} distinct points", n_points=P.shape[0])
        # every point up to 20k (the radius then does not depend on the points' order or a rigid move)
        radius = p.normal_radius or auto_radius(uniq, p.normal_neighbours, sample=20000, seed=p.random_state)
        Ns = estimate_normals(uniq, radius, vp)[inv[order]]
    else:
        Ns = normals[finite][order]
        flip = np.einsum("ij,ij->i", Ns, vp - Ps) < 0
        Ns = np.where(flip[:, None], -Ns, Ns)
    ceps = p.component_eps or p.eps
    cmin = p.component_min_samples or p.min_samples

    est = _estimate_from_normals(Ps, Ns, p, _component_dbscan(ceps, cmin), sort_angles=True)
    # per-point intermediate arrays back in the order of the input's finite rows
    back = np.empty_like(order)
    back[order] = np.arange(order.size)
    for key in ("points", "normals", "angles_deg", "component", "kept"):
        a = est.intermediate.get(key)
        if isinstance(a, np.ndarray) and a.shape[:1] == (order.size,):
            est.intermediate[key] = a[back]
    return est


def fuse(depth, boxes, rig, params: FusionParams | None = None, depth_scale: float | None = None,
         workers: int = 1, **overrides: Any) -> list[LeafEstimate]:
    """One LeafEstimate per box, in box order.

    Parameters
    ----------
    depth : (H, W) depth image of ``rig.depth`` (uint16 mm, or float m; 0/NaN = missing).
    boxes : (N, 4) xyxy boxes in the colour image.
    rig : :class:`leafkit.camera.CameraRig`.
    params : FusionParams, or keyword overrides (``eps=0.005``...).
    workers : threads that fuse boxes in parallel (the compiled kernels release
        the GIL); default 1.  ``None`` = one per box up to the CPU count; keep 1
        when frames are already spread over processes (leafkit.batch).  The
        result does not depend on it.

    Each estimate's ``intermediate`` holds, for plots: ``box_points`` (in-box
    points, colour frame), ``box_uv`` (their colour pixels), ``dbscan_labels``
    (per in-box point, after the joining of pieces: a joined group carries its
    smallest member's label), ``stalk_like`` (bool per label, None when off),
    ``choice`` (:class:`~leafkit.fusion.select.ClusterChoice`; with the level factor its ``scores``
    are after the factor for the clusters :func:`level_choice` visited, NaN ``level_share``
    and the score before the factor for the others),
    ``box_depth_index`` (flat depth-image index per in-box point), ``chosen``
    (bool per in-box point: in the chosen cluster),
    ``points`` / ``normals`` / ``angles_deg`` of the chosen cluster,
    ``component`` (mixture class per chosen point), ``kept`` (component whose
    grasp cluster holds the point, -1 otherwise) and ``mixture`` (the fitted
    :class:`~leafkit.fusion.mixture.GaussianMixtureEM`).
    """
    p = _params(params, overrides)  # FusionParams checks every setting
    check_rig(rig)
    boxes = check_boxes(boxes)
    d = depth_in_metres(depth, depth_scale)
    selections = select_points(d, boxes, rig, p.max_depth)
    organized = p.normals == "window"  # pixel windows of the depth image's grid (any depth camera)
    T = np.asarray(rig.T_depth_to_color, dtype=np.float64)
    R = np.ascontiguousarray(T[:3, :3])
    vp_d = np.ascontiguousarray(-R.T @ T[:3, 3])  # colour camera origin in the depth frame
    rays = None
    if organized:
        from leafkit.fusion.points import _depth_rays

        rays = _depth_rays(rig.depth)
    n_workers = (min(len(selections), os.cpu_count() or 1) if workers is None
                 else number("workers", workers, 1, integer=True))
    if n_workers == 1 or len(selections) < 2:
        return [_fuse_box(bp, d, rig, p, organized, rays, R, vp_d) for bp in selections]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=n_workers) as pool:
        return list(pool.map(lambda bp: _fuse_box(bp, d, rig, p, organized, rays, R, vp_d), selections))


def _drop_stalk_parts(points, labels, stalks, p: FusionParams) -> np.ndarray:
    """Labels with the stretch of stalk that DBSCAN joined to each leaf cluster made noise (-1).

    Every cluster of at least ``min_cluster_points`` that is not itself stalk-like
    is searched for a stalk part (:func:`~leafkit.fusion.select.stalk_part`); those
    points then count neither in the cluster's score (size, distance, coverage)
    nor among the points whose normals give the angles.
    """
    sizes = np.bincount(labels[labels >= 0], minlength=stalks.size)
    out = labels
    for c in np.flatnonzero((sizes >= p.min_cluster_points) & ~stalks[:sizes.size]):
        idx = np.flatnonzero(labels == c)
        part = stalk_part(points[idx], p.stalk_max_width, min_points=p.stalk_part_points, seed=p.random_state)
        if part.any():
            if out is labels:
                out = labels.copy()
            out[idx[part]] = -1
    return out


#: The level factor of a cluster none of whose normals is level: the search of
#: :func:`level_choice` ends once no cluster's score before the factor can beat
#: the best score after it, and this floor bounds how far down the ranking that is.
LEVEL_FLOOR = 0.05


def level_choice(choice, labels, normals_of, p: FusionParams):
    """The cluster choice with the level factor (our addition): score x share ** ``level_power``.

    ``share`` is the part of a cluster's normals (those that could be estimated)
    within ``level_max_deg`` of the reference axis (``reference``: the camera's
    y axis, or the vertical when it is gravity), at least :data:`LEVEL_FLOOR`.
    The detector's targets are nearly level leaves (the synthetic scenes' rule:
    the main part tilted at most 30 degrees; the camera pitches 10-15 degrees,
    hence 45), while the clusters that take a box from its leaf are most often a
    nearer leaf, or touching leaves, standing across it (docs/fusion.md).

    The clusters are visited by their score before the factor, highest first,
    and the visit ends when the next one cannot win: the factor is at most 1, so
    normals are estimated beyond the first cluster (whose normals the angles
    need anyway) only when it is not level.  ``normals_of(sel)`` gives the points
    and normals of the in-box points ``sel``.  Returns the new
    :class:`~leafkit.fusion.select.ClusterChoice` (``scores`` after the factor
    where it was needed, before it elsewhere; ``level_share`` NaN there) and the
    chosen cluster's (selection, points, normals).
    """
    ref = np.asarray(p.reference, dtype=np.float64)
    ref = ref / np.linalg.norm(ref)
    # 90 deg: every normal is level (cos 90 deg is 6e-17, which would leave out a normal at right angles)
    cos_max = 0.0 if p.level_max_deg >= 90.0 else math.cos(math.radians(p.level_max_deg))
    scores = np.array(choice.scores, dtype=np.float64)
    share = np.full(scores.size, np.nan)
    best, label, data = -math.inf, -1, None
    for c in np.argsort(-scores, kind="stable"):
        # -inf: never chosen (too small, stalk-like); NaN sorts last; an equal score is still visited, so that
        # ties go to the lower label as np.argmax gives them (+inf, from extreme powers, included)
        if np.isnan(scores[c]) or scores[c] == -math.inf or scores[c] < best:
            break
        sel = labels == c
        P, N = normals_of(sel)
        n_ok = np.count_nonzero(np.isfinite(N[:, 0]))
        # by columns: N[ok] @ ref copied the rows first, 0.6 ms a box; a NaN normal compares False
        cosine = np.abs(N[:, 0] * ref[0] + N[:, 1] * ref[1] + N[:, 2] * ref[2])
        share[c] = np.count_nonzero(cosine >= cos_max) / n_ok if n_ok else 0.0
        scores[c] *= max(share[c], LEVEL_FLOOR) ** p.level_power
        if scores[c] > best or (scores[c] == best and c < label):
            best, label, data = scores[c], int(c), (sel, P, N)
    if data is None:  # only NaN scores (0 x inf from extreme powers): the choice before the factor stands
        sel = labels == choice.label
        return dc_replace(choice, level_share=share), (sel, *normals_of(sel))
    return dc_replace(choice, label=label, scores=scores, level_share=share), data


def _fuse_box(bp: BoxPoints, d, rig, p: FusionParams, organized, rays, R, vp_d) -> LeafEstimate:
    inter: dict[str, Any] = {"box_points": bp.points, "box_uv": bp.uv, "box_depth_index": bp.index}
    w, h = rig.color.size
    x1, y1, x2, y2 = (float(v) for v in bp.box)
    if x2 <= 0 or y2 <= 0 or x1 >= w or y1 >= h:  # no leaf of the colour image is there (the depth camera
        # sees wider, so depth points may project there): say so rather than fuse what no image shows
        return _empty(f"the box lies outside the colour image ({w}x{h} pixels)", bp.box, **inter)
    if bp.n == 0:
        return _empty(f"no depth points inside the box nearer than max_depth = {p.max_depth} m", bp.box, **inter)
    Q = bp.points if p.depth_stretch == 1.0 else bp.points * np.array([1.0, 1.0, 1.0 / p.depth_stretch])
    labels = dbscan_cells(Q, p.eps, p.min_samples)[0]  # finite by construction: no input checks
    stalks = stalk_like(bp.points, labels, p.stalk_max_width, min_size=p.min_cluster_points) \
        if p.stalk_max_width > 0 else None
    if stalks is not None and p.stalk_part_points > 0:
        labels = _drop_stalk_parts(bp.points, labels, stalks, p)
    if p.fragment_gap_px > 0:
        labels = join_fragments(labels, bp.mask, bp.points[:, 2], 1.0 / rig.depth.fx, int(p.fragment_gap_px),
                                p.min_cluster_points, p.fragment_max_behind_share, depth_tol=p.fragment_depth_tol,
                                slope=p.fragment_slope, exclude=stalks)
    inter["dbscan_labels"] = labels
    if not (labels >= 0).any():
        return _empty(f"DBSCAN found only noise among {bp.n} points (eps = {p.eps} m, min_samples = {p.min_samples})",
                      bp.box, bp.n, **inter)
    choice = choose_cluster(bp.points, labels, (0.0, 0.0, 0.0), p.size_power, p.distance_power, p.min_cluster_points,
                            uv=bp.uv, box=bp.box, coverage_power=p.coverage_power, exclude=stalks)
    inter["choice"] = choice
    inter["stalk_like"] = stalks
    if choice.label < 0 and stalks is not None and stalks.any() and \
            not np.any((choice.sizes >= p.min_cluster_points) & ~stalks[:choice.sizes.size]):
        return _empty(f"every DBSCAN cluster of min_cluster_points = {p.min_cluster_points} points is stalk-like "
                      f"(thin and upright, stalk_max_width = {p.stalk_max_width} m)", bp.box, bp.n, **inter)
    if choice.label < 0:
        return _empty(f"no DBSCAN cluster has min_cluster_points = {p.min_cluster_points} points "
                      f"(largest {int(choice.sizes.max())})", bp.box, bp.n, **inter)
    ceps = p.component_eps or p.eps
    cmin = p.component_min_samples or p.min_samples
    if organized:
        v0, v1, u0, u1 = bp.region
        flat = d.reshape(-1)

    def normals_of(sel):
        """The points of the in-box points ``sel`` and their normals (colour frame)."""
        P = bp.points[sel]
        if organized:  # estimate_normals_window on the cluster's pixels, straight from the depth image
            return P, _cluster_window_normals(flat, rays, rig.depth.width, v0, v1, u0, u1, bp.index[sel],
                                              int(p.normal_window) // 2, 6, vp_d, R)
        radius = p.normal_radius or auto_radius(P, p.normal_neighbours, seed=p.random_state)
        return P, estimate_normals(P, radius, (0.0, 0.0, 0.0))

    if p.level_power > 0:
        choice, (sel, P, N) = level_choice(choice, labels, normals_of, p)
        inter["choice"] = choice
    else:
        sel = labels == choice.label
        P, N = normals_of(sel)
    inter["chosen"] = sel

    return _estimate_from_normals(P, N, p, _component_dbscan(ceps, cmin, p.depth_stretch), bp.box, inter)


__all__ = ["MAX_LEAF_EXTENT", "FusionParams", "LeafEstimate", "estimate_leaf", "fuse", "Y_AXIS"]
