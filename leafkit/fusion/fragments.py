"""Joining the pieces of a leaf that something nearer cuts apart (our addition to thesis 4.4).

A stalk or a leaf in front of the target leaf splits its depth points into
separate DBSCAN clusters; the thesis's cluster choice then sees each piece
alone, and the nearer occluder often outscores every piece.  Two clusters A and
B of a box (each of at least ``min_size`` points) are joined when, on the depth
image's pixel grid,

* they come within ``gap_px`` pixels of each other (``g``: the fewest pixels
  between them, 1 when they touch);
* their facing edges lie at about the same depth: the medians of the depths of
  A's pixels within g + 3 px of B and of B's within g + 3 px of A differ by at
  most ``depth_tol`` plus ``slope`` times the gap's width in metres (g pixels at
  their depth): the hidden part of a surface seen at a grazing angle recedes by
  tan(view) per unit of width, 3.7 at 75 deg (the steepest view the accuracy
  checks score), hence the default slope of 4, while a leaf far behind another
  one does not join it.  Steeper slopes join more (20 joins a leaf to one 20 cm
  behind it across a 1 cm gap filled by a nearer stalk): on synthetic seeds
  100-299 they lower the error of the best-matching mixture means but leave more
  stray components in each estimate (docs/fusion.md);
* no background shows between them: of the in-between pixels (the band where
  the distances to A and to B add up to at most g + 2, in neither, holding a
  point) at most ``max_behind_share`` lie more than ``behind_margin`` beyond
  both edges.  What is between two pieces
  of one leaf is the occluder in front of it (or the leaf itself, when DBSCAN
  cut it at sparse or noisy points); two leaves side by side show what is
  behind them.

Joins are transitive (connected components of the pair graph).  Stalk-like
clusters (:func:`leafkit.fusion.select.stalk_like`, passed as ``exclude``) are
never joined, so a stalk cannot bridge two leaves.  A joined group
is scored as one cluster (size, distance, box coverage) and, when chosen, all
its points go on to the normals and the mixture; DBSCAN per mixture component
still keeps one piece per grasp point.  Written here because no library does
occlusion-aware joining of clusters; OpenCV's distance transform measures the
gaps.
"""

from __future__ import annotations

import cv2
import numpy as np


def join_fragments(labels: np.ndarray, mask: np.ndarray, z: np.ndarray, pixel_size: float, gap_px: int = 30,
                   min_size: int = 50, max_behind_share: float = 0.2, behind_margin: float = 0.02,
                   depth_tol: float = 0.04, slope: float = 4.0, exclude=None) -> np.ndarray:
    """Labels with occlusion-split pieces joined (see the module text).

    Parameters
    ----------
    labels : (N,) DBSCAN labels of the box's points (-1 = noise), in the raster
        order of ``mask``'s True pixels.
    mask : (h, w) bool, the points' pixels on the depth grid (``BoxPoints.mask``).
    z : (N,) depth of each point along the camera axis (m).
    pixel_size : metres per pixel per metre of depth (1 / focal length in pixels).
    gap_px, min_size, max_behind_share, behind_margin, depth_tol, slope : the rules (module text).
    exclude : bool per label; those clusters are never joined (stalks), though they
        still count as what lies between two pieces.

    Returns new labels: a joined group takes its smallest member's label; the
    other labels are unchanged.
    """
    lab = np.asarray(labels)
    n_lab = int(lab.max()) + 1 if lab.size and lab.max() >= 0 else 0
    if n_lab < 2 or gap_px <= 0:
        return lab
    sizes = np.bincount(lab[lab >= 0], minlength=n_lab)
    ok = sizes >= min_size
    if exclude is not None:
        e = np.asarray(exclude, bool).ravel()[:n_lab]
        ok[:e.size] &= ~e
    cand = np.flatnonzero(ok)
    if cand.size < 2:
        return lab
    h, w = mask.shape
    rows, cols = np.nonzero(mask)
    L = np.full((h, w), -2, np.int64)  # -2: no point
    L[rows, cols] = lab
    Z = np.full((h, w), np.nan)
    Z[rows, cols] = z
    g = float(gap_px)
    masks, dist = {}, {}
    for c in cand:
        m = L == c
        masks[c] = m
        # pixels to the nearest pixel of c (OpenCV's 5x5 chamfer approximation of the Euclidean distance)
        dist[c] = cv2.distanceTransform((~m).view(np.uint8), cv2.DIST_L2, 5)
    parent = {int(c): int(c) for c in cand}

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, a in enumerate(cand):
        for b in cand[i + 1:]:
            db = dist[a][masks[b]]
            gmin = float(db.min())  # pixels between the two clusters (1 when they touch)
            if gmin > g:
                continue
            edge = gmin + 3.0  # the facing edges: pixels within 3 px of the nearest approach
            near_b = masks[b] & (dist[a] <= edge)
            near_a = masks[a] & (dist[b] <= edge)
            za, zb = float(np.median(Z[near_a])), float(np.median(Z[near_b]))
            lateral = gmin * pixel_size * 0.5 * (za + zb)  # metres across the gap
            if abs(za - zb) > depth_tol + slope * lateral:
                continue
            gap = (dist[a] + dist[b] <= gmin + 2.0) & ~masks[a] & ~masks[b]
            zg = Z[gap]
            zg = zg[np.isfinite(zg)]
            if zg.size and np.mean(zg > max(za, zb) + behind_margin) > max_behind_share:
                continue  # background shows between them: two objects
            ra_, rb_ = find(int(a)), find(int(b))
            if ra_ != rb_:
                parent[max(ra_, rb_)] = min(ra_, rb_)
    roots = {c: find(c) for c in parent}
    if all(r == c for c, r in roots.items()):
        return lab
    remap = np.arange(n_lab)
    for c, r in roots.items():
        remap[c] = r
    out = lab.copy()
    good = out >= 0
    out[good] = remap[out[good]]
    return out


__all__ = ["join_fragments"]
