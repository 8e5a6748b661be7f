"""Grasp points (thesis 4.5, figure 4.15).

The mixture classifies the leaf's points by rolling angle; points of one
component can lie on several parts of the leaf (similar angles elsewhere), so
each component's points are clustered again with DBSCAN and only the biggest
cluster is kept.  Its mean is the component's grasp point.  The best grasp
point is that of the biggest kept cluster ("the manipulation of end effector is
easier for larger clusters"), which need not be the component with the largest
mixture weight: in the thesis's own example the 68 deg component (weight 0.41)
wins over the 49.7 deg one (weight 0.49).
"""

from __future__ import annotations

import numpy as np


def grasp_points(points, component, n_components: int, cluster_fn):
    """Grasp point of each mixture component.

    Parameters
    ----------
    points : (N, 3) float
    component : (N,) int, the mixture component of each point (-1 = unclassified)
    n_components : int
    cluster_fn : callable(mask (N,) bool) -> (M,) int labels of ``points[mask]`` (-1 noise),
        DBSCAN over those points (organized or not).

    Returns
    -------
    grasp : (k, 3) float, NaN rows for a component with no cluster
    sizes : (k,) int, points in each component's kept cluster
    keep : (N,) int, the component whose kept cluster holds the point, else -1
    best : int, the component with the biggest kept cluster (-1 when none)
    """
    P = np.asarray(points, dtype=np.float64)
    comp = np.asarray(component)
    k = int(n_components)
    grasp = np.full((k, 3), np.nan)
    sizes = np.zeros(k, np.int64)
    keep = np.full(P.shape[0], -1, np.int64)
    for j in range(k):
        mask = comp == j
        if not mask.any():
            continue
        lab = np.asarray(cluster_fn(mask))
        good = lab[lab >= 0]
        if good.size == 0:
            continue
        big = int(np.argmax(np.bincount(good)))
        idx = np.flatnonzero(mask)[lab == big]
        sizes[j] = idx.size
        grasp[j] = P[idx].mean(axis=0)
        keep[idx] = j
    best = int(np.argmax(sizes)) if sizes.size and sizes.max() > 0 else -1
    return grasp, sizes, keep, best
