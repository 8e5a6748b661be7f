"""Scoring fusion on synthetic frames whose truth is known (leafkit.synth).

:func:`select_leaves` picks the target leaves a robot would sample (near and
mostly visible, the population of the accuracy checks); :func:`segment_errors`
matches each box's mixture means to its leaf's truth segments (minimum total
|difference|, leafkit.evaluate.match_angles) and tells whether the chosen DBSCAN
cluster is that leaf (from the renderer's per-pixel leaf ids), so that a wrong
cluster choice and an inaccurate angle are told apart.  All figures are
synthetic.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def select_leaves(truth: dict, max_distance: float = 0.8, min_visible: float = 0.8) -> list[dict]:
    """Target leaves of a truth dict nearer than ``max_distance`` (m) and at least ``min_visible`` visible."""
    out = []
    for leaf in truth["leaves"]:
        d = leaf.get("distance_m")
        if leaf.get("target") and d is not None and d <= max_distance and leaf.get("visible_fraction", 1) >= min_visible:
            out.append(leaf)
    return out


def segment_errors(depth_leaf: np.ndarray, leaves: list[dict], estimates: list, min_segment_pixels: int = 400,
                   frame: Any = None) -> list[dict]:
    """One row per truth segment (with at least ``min_segment_pixels`` colour pixels) of each leaf.

    Parameters
    ----------
    depth_leaf : (Hd, Wd) leaf id of each depth pixel (``Frame.depth_leaf``).
    leaves : truth leaves, in the order of ``estimates`` (their boxes were fused).
    estimates : LeafEstimate per leaf.

    Row keys: frame, leaf, distance_m, visible_fraction, segment, truth_deg,
    estimate_deg (NaN when unmatched or empty), error_deg, cluster_is_leaf
    (the chosen cluster's points are mostly this leaf), status.
    """
    from leafkit.evaluate import match_angles

    ids = np.asarray(depth_leaf).ravel()
    rows = []
    for leaf, est in zip(leaves, estimates, strict=True):
        segs = [s for s in leaf["segments"] if s["n_pixels"] >= min_segment_pixels]
        if not segs:
            continue
        inter = est.intermediate
        right = False
        if est.ok and "chosen" in inter:
            chosen_ids = ids[inter["box_depth_index"][inter["chosen"]]]
            right = bool(np.mean(chosen_ids == leaf["id"]) >= 0.5)
        t = np.array([s["rolling_angle_deg"] for s in segs], dtype=float)
        matched = {}
        if est.ok and est.angles_deg.size:
            am = match_angles(est.angles_deg, t)
            matched = {si: float(est.angles_deg[ai]) for ai, si in am.pairs}
        for si, s in enumerate(segs):
            e = matched.get(si, float("nan"))
            rows.append({
                "frame": frame, "leaf": int(leaf["id"]), "distance_m": leaf.get("distance_m"),
                "visible_fraction": leaf.get("visible_fraction"), "segment": int(s["index"]),
                "truth_deg": float(s["rolling_angle_deg"]), "estimate_deg": e, "error_deg": e - float(s["rolling_angle_deg"]),
                "cluster_is_leaf": right, "status": est.status,
            })
    return rows


def summarize(rows: list[dict]) -> dict:
    """Counts, the cluster-choice rate and the angle errors (all rows and right-cluster rows)."""
    err = np.array([r["error_deg"] for r in rows], dtype=float)
    right = np.array([r["cluster_is_leaf"] for r in rows], dtype=bool)
    good = right & np.isfinite(err)

    def stats(e):
        if e.size == 0:
            return {"n": 0, "rmse_deg": None, "max_abs_deg": None, "median_abs_deg": None}
        return {"n": int(e.size), "rmse_deg": float(np.sqrt(np.mean(e**2))), "max_abs_deg": float(np.max(np.abs(e))),
                "median_abs_deg": float(np.median(np.abs(e)))}

    return {
        "synthetic": True,
        "segments": len(rows),
        "cluster_is_leaf_rate": float(right.mean()) if rows else None,
        "all": stats(err[np.isfinite(err)]),
        "right_cluster": stats(err[good]),
        "unmatched": int((~np.isfinite(err)).sum()),
    }
