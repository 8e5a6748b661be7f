"""RGB-D sensor fusion (thesis 4.3-4.5): leaf rolling angles and grasp points from depth and boxes.

Main entry points: :func:`fuse` (depth image + boxes + rig -> one
:class:`LeafEstimate` per box) and :func:`estimate_leaf` (one leaf's points ->
LeafEstimate).  The steps are importable on their own: :func:`points_in_boxes`,
:func:`dbscan` / :class:`FDBSCAN`, :func:`choose_cluster`,
:func:`estimate_normals`, :func:`rolling_angles`, :class:`GMeans`,
:class:`GaussianMixtureEM`, :func:`grasp_points`.  See docs/fusion.md.
"""

from leafkit.fusion.angles import gravity_reference, rolling_angles
from leafkit.fusion.dbscan import FDBSCAN, dbscan, dbscan_organized
from leafkit.fusion.gmeans import GMeans, kmeans
from leafkit.fusion.grasp import grasp_points
from leafkit.fusion.mixture import GaussianMixtureEM
from leafkit.fusion.normals import estimate_normals, estimate_normals_organized, estimate_normals_window
from leafkit.fusion.pipeline import FusionParams, LeafEstimate, estimate_leaf, fuse
from leafkit.fusion.points import BoxPoints, points_in_boxes
from leafkit.fusion.select import choose_cluster

__all__ = [
    "FDBSCAN", "BoxPoints", "FusionParams", "GMeans", "GaussianMixtureEM", "LeafEstimate", "choose_cluster",
    "dbscan", "dbscan_organized", "estimate_leaf", "estimate_normals", "estimate_normals_organized",
    "estimate_normals_window", "fuse", "grasp_points", "gravity_reference", "kmeans", "points_in_boxes",
    "rolling_angles",
]
