"""Scoring fusion on synthetic frames whose truth is known (leafkit.synth).

:func:`select_leaves` picks the target leaves a robot would sample (near and
mostly visible, the population of the accuracy checks); :func:`segment_errors`
matches each box's mixture means to its leaf's truth segments (minimum total
|difference|, leafkit.evaluate.match_angles) and tells whether the chosen DBSCAN
cluster is that leaf (from the renderer's per-pixel leaf ids), so that a wrong
cluster choice and an inaccurate angle are told apart.  All figures are
synthetic.

Which truth segments can be measured (:data:`MEASURABLE`, the accuracy
checks' definition; by default :func:`segment_errors` scores every segment of
at least ``min_segment_pixels`` colour pixels, as :mod:`leafkit.evaluate` does):

* parts of one leaf whose rolling angles lie within ``merge_within_deg`` (6 deg,
  G-means' ``min_separation_deg``) of each other are one part: a method that
  reads angles cannot tell them apart, and any angle between them is right for
  both; the part's truth is their pixel-weighted mean angle;
* the part must face the camera: the angle between its normal and the line of
  sight at most ``max_view_deg`` (75 deg, the renderer's own rule for a target
  leaf's main segment); beyond that the part is an edge-on sliver;
* the depth camera must see it: at least ``min_depth_points`` (200) of its
  depth pixels project into the box (``depth_segment`` needed).

Segments that fail a rule are kept as rows with ``measurable = False`` and the
``excluded`` reason; they are not matched and not scored.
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


#: The accuracy checks' definition of a measurable segment (see the module text).
MEASURABLE = {"merge_within_deg": 6.0, "max_view_deg": 75.0, "min_depth_points": 200}


def segment_errors(depth_leaf: np.ndarray, leaves: list[dict], estimates: list, min_segment_pixels: int = 400,
                   frame: Any = None, depth_segment: np.ndarray | None = None, merge_within_deg: float = 0.0,
                   max_view_deg: float | None = None, min_depth_points: int = 0, pairing: str = "all") -> list[dict]:
    """One row per truth segment (with at least ``min_segment_pixels`` colour pixels) of each leaf.

    Parameters
    ----------
    depth_leaf : (Hd, Wd) leaf id of each depth pixel (``Frame.depth_leaf``).
    leaves : truth leaves, in the order of ``estimates`` (their boxes were fused).
    estimates : LeafEstimate per leaf.
    depth_segment : (Hd, Wd) segment index of each depth pixel (``Frame.depth_segment``),
        needed by ``min_depth_points``.
    merge_within_deg, max_view_deg, min_depth_points : the measurability rules
        (module text); the defaults score every segment (``**MEASURABLE`` for the
        accuracy checks' rules).
    pairing : ``"all"`` (default): the parts are matched with all of the box's angles, so a
        part may take whichever is nearest; ``"heaviest"``: only with the box's k heaviest
        components (k its measurable parts), the angles a user who reads the main ones gets.

    Row keys: frame, leaf, distance_m, visible_fraction, segment, merged (segment
    indices of the part), truth_deg, estimate_deg (NaN when unmatched, empty or
    not measurable), error_deg, cluster_is_leaf (the chosen cluster's points are
    mostly this leaf), status, view_deg, depth_points (None without
    ``depth_segment``), measurable, excluded (the reason, "" when measurable), n_angles (the
    box's angles, all components).
    """
    from leafkit.errors import choice
    from leafkit.evaluate import match_angles, merge_parts

    choice("pairing", pairing, ("all", "heaviest"))

    if min_depth_points and depth_segment is None:
        from leafkit.errors import InvalidParameter

        raise InvalidParameter("min_depth_points needs depth_segment (Frame.depth_segment)")
    ids = np.asarray(depth_leaf).ravel()
    sids = None if depth_segment is None else np.asarray(depth_segment).ravel()
    rows = []
    for leaf, est in zip(leaves, estimates, strict=True):
        seen = [s for s in leaf["segments"] if s["n_pixels"] > 0]
        segs = [s for s in merge_parts(seen, merge_within_deg) if s["n_pixels"] >= min_segment_pixels]
        if not segs:
            continue
        inter = est.intermediate
        right = False
        if est.ok and "chosen" in inter:
            chosen_ids = ids[inter["box_depth_index"][inter["chosen"]]]
            right = bool(np.mean(chosen_ids == leaf["id"]) >= 0.5)
        box_idx = inter.get("box_depth_index")
        excluded = []
        for s in segs:
            why = []
            view = s.get("view_angle_deg")
            if max_view_deg is not None and view is not None and view > max_view_deg:
                why.append(f"seen edge-on (view {view:.0f} deg > {max_view_deg:g})")
            npts = None
            if sids is not None:
                idx = np.zeros(0, np.int64) if box_idx is None else np.asarray(box_idx)
                npts = int(np.sum((ids[idx] == leaf["id"]) & np.isin(sids[idx], s.get("merged", [s["index"]]))))
                if npts < min_depth_points:
                    why.append(f"{npts} depth points in the box < {min_depth_points}")
            excluded.append((npts, "; ".join(why)))
        keep = [i for i, (_, why) in enumerate(excluded) if not why]
        t = np.array([segs[i]["rolling_angle_deg"] for i in keep], dtype=float)
        matched = {}
        angles = np.asarray(est.angles_deg, dtype=float)
        if pairing == "heaviest" and np.size(est.weights) != angles.size:
            from leafkit.errors import InvalidParameter

            raise InvalidParameter(f"pairing='heaviest' needs one weight per angle: leaf {leaf['id']} has "
                                   f"{np.size(est.weights)} weights for {angles.size} angles_deg")
        if pairing == "heaviest" and angles.size > len(keep):
            angles = angles[np.sort(np.argsort(-np.asarray(est.weights), kind="stable")[:len(keep)])]
        if est.ok and angles.size and keep:
            am = match_angles(angles, t)
            matched = {keep[si]: float(angles[ai]) for ai, si in am.pairs}
        for si, s in enumerate(segs):
            e = matched.get(si, float("nan"))
            npts, why = excluded[si]
            rows.append({
                "frame": frame, "leaf": int(leaf["id"]), "distance_m": leaf.get("distance_m"),
                "visible_fraction": leaf.get("visible_fraction"), "segment": int(s["index"]),
                "merged": list(s.get("merged", [s["index"]])),
                "truth_deg": float(s["rolling_angle_deg"]), "estimate_deg": e, "error_deg": e - float(s["rolling_angle_deg"]),
                "cluster_is_leaf": right, "status": est.status, "view_deg": s.get("view_angle_deg"),
                "depth_points": npts, "measurable": not why, "excluded": why, "n_angles": int(est.angles_deg.size),
            })
    return rows


def summarize(rows: list[dict]) -> dict:
    """Counts, the cluster-choice rate and the angle errors of the measurable rows (all and right-cluster ones).

    ``unmatched``: measurable segments without an estimate (fewer mixture
    components than parts, or an empty estimate); ``excluded``: rows not measurable.
    """
    meas = [r for r in rows if r.get("measurable", True)]
    err = np.array([r["error_deg"] for r in meas], dtype=float)
    right = np.array([r["cluster_is_leaf"] for r in meas], dtype=bool)
    good = right & np.isfinite(err)

    def stats(e):
        if e.size == 0:
            return {"n": 0, "rmse_deg": None, "max_abs_deg": None, "median_abs_deg": None}
        return {"n": int(e.size), "rmse_deg": float(np.sqrt(np.mean(e**2))), "max_abs_deg": float(np.max(np.abs(e))),
                "median_abs_deg": float(np.median(np.abs(e)))}

    return {
        "synthetic": True,
        "segments": len(meas),
        "excluded": len(rows) - len(meas),
        "cluster_is_leaf_rate": float(right.mean()) if meas else None,
        "all": stats(err[np.isfinite(err)]),
        "right_cluster": stats(err[good]),
        "wrong_cluster": stats(err[~right & np.isfinite(err)]),
        "unmatched": int((~np.isfinite(err)).sum()),
        # angles (mixture components) per leaf beside its measurable parts: what "all" pairing chooses from
        "angles_per_leaf": _per_leaf(meas, "n_angles"),
        "parts_per_leaf": _per_leaf(meas, None),
    }


def _per_leaf(rows: list[dict], key: str | None) -> float | None:
    """Mean over the leaves of ``rows`` of ``key`` (one value per leaf), or of its row count (``key=None``)."""
    leaves: dict = {}
    for r in rows:
        k = (r.get("frame"), r.get("leaf"))
        leaves[k] = r.get(key, 0) if key else leaves.get(k, 0) + 1
    return float(np.mean(list(leaves.values()))) if leaves else None


def main(argv=None) -> int:
    """``python -m leafkit.fusion.synthetic --seeds 9301-9320 [--noise] [--set depth_stretch=1] [--rows CSV]
    [--pairing all|heaviest]``: summary JSON."""
    import argparse
    import json

    from leafkit.camera import CameraRig
    from leafkit.commands._args import setting
    from leafkit.fusion import FusionParams, fuse
    from leafkit.synth import render_frame

    ap = argparse.ArgumentParser(description="fusion against synthetic truth (measurable parts, truth boxes)")
    ap.add_argument("--seeds", default="9301-9320", help="first-last (inclusive)")
    ap.add_argument("--noise", action="store_true", help="D435i noise model (default: exact depth)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    type=setting(lambda: FusionParams), help="a FusionParams override")
    ap.add_argument("--rows", metavar="CSV", help="also write one row per truth part (frame, leaf, error, ...) here")
    ap.add_argument("--pairing", choices=("all", "heaviest"), default="all",
                    help="match the parts with all of a box's angles (default) or only with its k heaviest (k parts)")
    args = ap.parse_args(argv)
    a, _, b = args.seeds.partition("-")
    overrides = dict(args.set)
    rig = CameraRig.thesis_d435i()
    rows = []
    for seed in range(int(a), int(b or a) + 1):
        f = render_frame(seed, noise=args.noise)
        leaves = select_leaves(f.truth)
        if leaves:
            est = fuse(f.depth_mm, [lf["box"] for lf in leaves], rig, **overrides)
            rows += segment_errors(f.depth_leaf, leaves, est, frame=seed, depth_segment=f.depth_segment,
                                   pairing=args.pairing, **MEASURABLE)
    s = summarize(rows)
    e = np.abs([r["error_deg"] for r in rows if r["measurable"]])
    s.update(seeds=args.seeds, noise=args.noise, overrides=overrides, pairing=args.pairing, within_2_deg=float(np.mean(e <= 2.0)) if e.size else None)
    if args.rows:
        import pandas as pd

        from leafkit.fsutil import atomic_path

        with atomic_path(args.rows) as tmp:
            pd.DataFrame(rows).to_csv(tmp, index=False)
    print(json.dumps(s, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
