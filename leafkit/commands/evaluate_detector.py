"""``leafkit evaluate-detector``: AP@0.5 of a trained detector on a dataset's test split."""

from __future__ import annotations

from leafkit.commands._args import unit_float


def register(sub) -> None:
    p = sub.add_parser("evaluate-detector", help="AP@0.5 (all-point), precision and recall on a dataset's test split")
    p.add_argument("--weights", required=True, help="checkpoint written by `leafkit train` (model.pt)")
    p.add_argument("--data", required=True, help="dataset folder in the YOLO layout")
    p.add_argument("--split", default="test", help="split to evaluate (default test)")
    p.add_argument("--score-threshold", type=unit_float,
                   help="operating point for precision/recall (default: the training configuration's, else 0.5)")
    p.add_argument("--rig", metavar="YAML", help="camera rig of the depth cues of an rgbh or rgbhv detector (default: the "
                   "dataset's rig.yaml, else the thesis D435i)")
    p.add_argument("--device", help="torch device (default: the GPU when present, else the CPU)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from leafkit.detect.data import YoloDataset, is_synthetic, read_data_yaml
    from leafkit.detect.infer import Detector, evaluate_dataset, operating_point

    det = Detector.load(args.weights, device=args.device)
    from leafkit.commands.detect import _rig_file

    ds = YoloDataset(args.data, args.split, det.img_size, cache=False, input=det.input, rig=_rig_file(args.rig))
    threshold = operating_point(det.meta) if args.score_threshold is None else args.score_threshold
    m = evaluate_dataset(det, ds, score_threshold=threshold, progress=not args.json)
    # "images": the folder actually read (a dataset without a "val" split serves its test split for it)
    out = {**m.as_dict(), "split": args.split, "images": str(ds.images_dir), "data": str(args.data),
           "weights": str(args.weights), "synthetic": is_synthetic(read_data_yaml(ds.root), ds.root / "data.yaml")}
    if m.n_ground_truth == 0:  # AP has nothing to measure against: say so rather than print a bare 0
        import sys

        print(f"leafkit evaluate-detector: warning: the {args.split} split ({ds.images_dir}) has no labelled box: "
              "AP@0.5 is not defined and is reported as 0 (its label files missing from the export?)", file=sys.stderr)
    if args.json:
        from leafkit.cli import print_json

        print_json(out)
    else:
        print(f"AP@0.5 {m.ap50:.4f}  precision {m.precision:.3f}  recall {m.recall:.3f}  "
              f"({m.n_images} images, {m.n_ground_truth} boxes, from {ds.images_dir})")
    return 0
