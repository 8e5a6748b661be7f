"""``leafkit evaluate``: Table 5.1 of the thesis, and the end-to-end synthetic field test.

``evaluate synthetic`` prints how many frames failed for each box source, and why; it exits
with status 1 (:data:`leafkit.cli.EXIT_FAILURE`) when every frame of a box source failed,
since its figures then measure nothing.
"""

from __future__ import annotations

import argparse

from leafkit.commands import _args

#: Failed frames printed with their reason per box source (all of them are in --json's failed_frames).
SHOW_FAILED = 5


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="field evaluation: Table 5.1 metrics, synthetic end-to-end test")
    ev = p.add_subparsers(dest="what", metavar="WHAT")
    t = ev.add_parser("table-5-1", help="RMSE, MAE, bias, bootstrap CI and Bland-Altman of the thesis's Table 5.1")
    t.add_argument("--csv", default=None, help="table file (default: data/table_5_1.csv)")
    t.add_argument("--seed", type=_args.seed, default=0, help="bootstrap seed, an integer >= 0 (default 0)")
    t.add_argument(
        "--resamples", type=_args.resamples, default=9999, help="bootstrap resamples, 100..1000000 (default 9999)"
    )
    t.add_argument("--json", action="store_true", help="print JSON")
    t.set_defaults(func=run_table)

    s = ev.add_parser(
        "synthetic",
        help="synthetic field end to end: render, detect, fuse, match against truth (truth and detector boxes)",
    )
    s.add_argument(
        "--dataset", default=None, help="a synthetic dataset folder (default: render one under data/generated)"
    )
    s.add_argument("--split", default="test", help="split of --dataset to evaluate (default test)")
    s.add_argument(
        "--frames", type=_args.positive_int, default=8, help="frames to render when the dataset is made (default 8)"
    )
    s.add_argument("--seed", type=_args.seed, default=2021, help="scene seed, an integer >= 0 (default 2021)")
    s.add_argument("--detector", default=None, help="detector weights (default reports/detection/model.pt if present)")
    s.add_argument("--no-detector", action="store_true", help="evaluate with truth boxes only")
    s.add_argument("--iou", type=_args.unit_float, default=0.5, help="IoU threshold of a box match (default 0.5)")
    s.add_argument(
        "--score-threshold", type=_args.score_threshold, default=None,
        help="detector score threshold (default: the detector's operating point from training, else 0.5)",
    )  # fmt: skip
    s.add_argument(
        "--max-distance", type=_args.positive_float, default=0.8,
        help="score target leaves up to this distance, m (default 0.8); farther ones are counted, not scored",
    )  # fmt: skip
    s.add_argument(
        "--min-visible", type=_args.unit_float, default=0.8,
        help="score target leaves at least this visible, 0 to 1 (default 0.8); others are counted, not scored",
    )  # fmt: skip
    s.add_argument(
        "--min-segment-pixels", type=_args.nonneg_int, default=400,
        help="score leaf parts with at least this many colour pixels (default 400)",
    )  # fmt: skip
    s.add_argument(
        "--min-weight", type=_args.unit_float, default=0.0,
        help="match only mixture means with at least this weight, 0 to 1 (default 0: all)",
    )  # fmt: skip
    s.add_argument(
        "--pairing", choices=("all", "heaviest"), default="all",
        help="pair a leaf's parts with all its mixture means (default) or only its k heaviest (k = parts)",
    )  # fmt: skip
    s.add_argument(
        "--merge-within", type=_args.nonneg_float, default=None,
        help="a leaf's parts whose angles chain within this many degrees are one part (default %(default)s: the library's)",
    )  # fmt: skip
    s.add_argument(
        "--max-view", type=_args.angle_deg, default=None,
        help="do not score parts seen more edge-on than this, 0 to 180 deg (default: the library's)",
    )  # fmt: skip
    s.add_argument("--all-leaves", action="store_true", help="score every target leaf (no distance/visibility rule)")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=run_synthetic)
    p.set_defaults(func=_usage(p))


def _usage(p: argparse.ArgumentParser):
    def show(args) -> int:
        p.print_help()
        return 2

    return show


def run_table(args) -> int:
    from leafkit import evaluate
    from leafkit.cli import print_json

    out = evaluate.table_5_1_summary(args.csv, seed=args.seed, n_resamples=args.resamples)
    if args.json:
        print_json(out)
        return 0
    ci = out["ci95"]
    ba = out["bland_altman"]
    name = "Table 5.1" if "thesis" in out else out["source"]
    leaves = f"{out['n_leaves']} leaf" if out["n_leaves"] == 1 else f"{out['n_leaves']} leaves"
    angles = "rolling angle" if out["n"] == 1 else "rolling angles"
    print(f"{name}: {out['n']} {angles} of {leaves} (measured vs computed)")

    def interval(key: str) -> str:
        return f"95% CI [{ci[key][0]:.2f}, {ci[key][1]:.2f}]" if key in ci else "95% CI n/a (one pair)"

    print(f"  RMSE  {out['rmse_deg']:8.4f} deg   {interval('rmse_deg')}")
    print(f"  MAE   {out['mae_deg']:8.4f} deg   {interval('mae_deg')}")
    print(f"  bias  {out['bias_deg']:8.4f} deg   {interval('bias_deg')}")
    if ba:
        print(f"  Bland-Altman limits of agreement [{ba['loa_low_deg']:.2f}, {ba['loa_high_deg']:.2f}] deg")
    else:
        print("  Bland-Altman limits of agreement n/a (one pair)")
    print(f"  ({out['ci95_method']})")
    if not out["ci95_by_leaf"] and out["n"] >= 2:
        print(f"  (by leaf: {out['ci95_by_leaf_method']})")
    for d in out["discrepancies"]:
        print(f"  discrepancy: {d}")
    return 0


def run_synthetic(args) -> int:
    from pathlib import Path

    from leafkit import evaluate
    from leafkit.cli import EXIT_FAILURE, EXIT_OK, print_json
    from leafkit.errors import DataNotFound, InvalidParameter

    if args.detector is not None:
        if args.no_detector:
            raise InvalidParameter("--detector and --no-detector: give one of them")
        if not Path(args.detector).is_file():
            found = "a folder" if Path(args.detector).is_dir() else "nothing"
            raise DataNotFound(f"--detector {args.detector}: expected a detector weights file, found {found}")
    res = evaluate.synthetic_field_evaluation(
        dataset_dir=Path(args.dataset) if args.dataset else None,
        split=args.split,
        n_frames=args.frames,
        seed=args.seed,
        detector=False if args.no_detector else args.detector,
        iou_threshold=args.iou,
        score_threshold=args.score_threshold,
        max_distance_m=None if args.all_leaves else args.max_distance,
        min_visible_fraction=None if args.all_leaves else args.min_visible,
        min_segment_pixels=args.min_segment_pixels,
        min_weight=args.min_weight,
        pairing=args.pairing,
        **({} if args.merge_within is None else {"merge_within_deg": args.merge_within}),
        **({} if args.max_view is None else {"max_view_deg": args.max_view}),
    )
    m = res.metrics
    all_failed = [src for src in m["box_sources"] if m["n_frames"] and len(res.failed[src]) >= m["n_frames"]]
    code = EXIT_FAILURE if all_failed else EXIT_OK
    if args.json:
        print_json(m)
        return code
    if m["synthetic"]:
        print(f"Synthetic field: {_count(m['n_frames'], 'frame')} of {m['dataset']} (SYNTHETIC DATA)")
    else:
        print(f"Field evaluation: {_count(m['n_frames'], 'frame')} of {m['dataset']} (its truth files; not synthetic)")
    rule = (
        "every target leaf"
        if m["max_distance_m"] is None and m["min_visible_fraction"] is None
        else f"target leaves <= {m['max_distance_m']} m, >= {m['min_visible_fraction']} visible"
    )
    print(
        f"  scored: {m['n_truth_leaves']} {rule}, their {m['n_truth_segments']} parts of >= "
        f"{m['min_segment_pixels']} px; not scored: {m['n_excluded_far']} far and "
        f"{m['n_excluded_occluded']} occluded target leaves, {m['n_hidden_segments']} smaller, "
        f"{m['n_edge_on_segments']} edge-on and {m['n_merged_segments']} merged parts"
    )
    missing = {k: v for k, v in m.get("unchecked", {}).items() if v}
    if missing:  # hand-written truth files: what the rule above could not check was scored
        what = {"distance_m": "target leaves without distance_m", "visible_fraction": "target leaves without "
                "visible_fraction", "n_pixels": "parts without n_pixels", "view_angle_deg": "parts without view_angle_deg"}
        print("  not checked (scored as passing): " + ", ".join(f"{v} {what[k]}" for k, v in missing.items()))

    def f(x, spec=".3f"):
        return "n/a" if x is None else format(x, spec)

    for src in ("truth_boxes", "detector_boxes"):
        name = src.replace("_", " ")
        if src not in m["box_sources"]:
            print(f"  {name:15s} missing: {m.get('detector_boxes_missing')}")
            continue
        sm = m[src]
        ci = sm.get("ci95", {}).get("rmse_deg")
        ci_text = f" (95% CI {ci[0]:.3f}-{ci[1]:.3f})" if ci else ""
        print(
            f"  {name:15s} RMSE {f(sm.get('rmse_deg'))} deg{ci_text}, MAE {f(sm.get('mae_deg'))}, bias {f(sm.get('bias_deg'))} "
            f"over {sm['n_segments']} segments; leaf recall {f(sm['recall'])}, segment recall {f(sm['segment_recall'])}"
        )
        failed = res.failed[src]
        if failed:
            print(f"  {'':15s} {len(failed)} of {_count(m['n_frames'], 'frame')} failed (not scored):")
            for line in failed[:SHOW_FAILED]:
                print(f"    {line}")
            if len(failed) > SHOW_FAILED:
                print(f"    ... and {len(failed) - SHOW_FAILED} more (--json: failed_frames)")
    if all_failed:
        print(f"every frame failed with {' and '.join(s.replace('_', ' ') for s in all_failed)}: nothing was measured")
    return code


def _count(n: int, noun: str) -> str:
    """``1 frame``, ``2 frames``."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"
