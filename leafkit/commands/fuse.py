"""``leafkit fuse``: leaf rolling angles and grasp points of one RGB-D frame (thesis 4.3-4.5)."""

from __future__ import annotations

from pathlib import Path

from leafkit.commands._args import nonneg_int, positive_float, score_threshold, setting


def _max_depth(text: str) -> float:
    """--max-depth: a distance > 0 in metres, or ``inf`` for no limit (FusionParams' math.inf)."""
    if text.strip().lower() in ("inf", "infinity"):
        return float("inf")
    return positive_float(text)


def _fusion_params():
    from leafkit.fusion import FusionParams

    return FusionParams


def register(sub) -> None:
    p = sub.add_parser(
        "fuse",
        help="rolling angles and grasp points of the leaves in one RGB-D frame",
        description=(
            "Fuse one frame's depth with leaf boxes.  FRAME is a colour image in the dataset layout "
            "(DIR/images/SPLIT/NAME.png; its depth DIR/depth/SPLIT/NAME.png and truth DIR/truth/SPLIT/NAME.json "
            "are found beside it, and DIR/rig.yaml when present) or a RealSense/ROS recording (.bag, .db3) "
            "with --index.  --boxes truth takes the target leaves' boxes from the truth file, in its order; "
            "--boxes labels those of its YOLO label file (DIR/labels/SPLIT/NAME.txt: hand-labelled boxes); "
            "--boxes WEIGHTS runs the detector on the colour image."
        ),
    )
    p.add_argument("frame", metavar="FRAME", help="colour image in the dataset layout, or a recording file")
    p.add_argument("--boxes", required=True, metavar="truth|labels|WEIGHTS",
                   help="'truth', 'labels' (the frame's YOLO label file) or a detector weights file")
    p.add_argument("--index", type=nonneg_int, default=None, help="frame index in a recording (default 0)")
    p.add_argument("--rig", metavar="YAML", help="camera rig file (default: the dataset's rig.yaml, else the thesis D435i)")
    p.add_argument("--score-threshold", type=score_threshold, default=None,
                   help="detector boxes below this score are dropped (default: the detector's operating point "
                        "from training, else 0.5; as leafkit batch and evaluate synthetic)")
    p.add_argument("--max-depth", type=_max_depth, default=None,
                   help="drop points farther than this (m); default 1.0; inf keeps every point")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   type=setting(_fusion_params, exclude={"max_depth": "--max-depth"}),
                   help="any other FusionParams setting (repeatable), e.g. --set level_power=0 for a detector "
                        "whose targets are leaves at any tilt (docs/fusion.md)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def _dataset_frame(path: Path, rig_given: bool = False):
    """(rgb, depth_m, truth, rig_path, label) of a colour image in the dataset layout."""

    from leafkit.errors import DataNotFound
    from leafkit.io import dataset

    if path.parent.parent.name != "images":
        raise DataNotFound(f"FRAME {path}: expected DIR/images/SPLIT/NAME.png (the dataset layout) or a recording")
    root, split, name = path.parent.parent.parent, path.parent.name, path.stem
    paths = {
        "depth": dataset.find_depth(root, split, name),  # NAME.png, NAME.PNG or NAME.npy: what batch reads
        "truth": root / "truth" / split / f"{name}.json",
    }
    if paths["depth"] is None:
        raise DataNotFound(f"FRAME {path}: its depth image {root / 'depth' / split / (name + '.png')} does not exist")
    if paths["depth"].suffix.lower() == ".npy":
        depth_m = dataset.read_depth_npy(paths["depth"])
    else:
        depth_m = dataset.read_depth_png(paths["depth"])  # in the data.yaml's depth_units_m, else millimetres
    truth = dataset.read_truth(paths["truth"]) if paths["truth"].exists() else None
    rig_path = root / "rig.yaml"
    info = dataset.dataset_info(root)
    if info["rig_note"] and not rig_given:  # extracted from a recording without calibration: no guessing
        raise DataNotFound(f"FRAME {path}: its dataset was extracted from a recording without a usable rig "
                           f"({info['rig_note']}); fuse does not guess one: give --rig RIG.yaml")
    rig = rig_path if rig_path.exists() else None
    if info["extrinsic_warning"] and rig is not None and not rig_given:
        import sys

        print(f"leafkit fuse: warning: {root}: {info['extrinsic_warning']}", file=sys.stderr)
    return dataset.read_rgb(path), depth_m, truth, rig, str(path)


def _recording_frame(path: Path, index: int):
    from leafkit.errors import DataNotFound
    from leafkit.io.recordings import open_recording

    rec = open_recording(path)
    n = 0
    for fr in rec.frames():
        if fr.index == index:
            return fr.rgb, fr.depth_m, None, rec, f"{path}#{index}"  # the rig is read later: --rig wins
        n += 1
    raise DataNotFound(f"recording {path}: no frame with index {index}"
                       + (f" (it has {n} depth/colour pair(s), --index 0 to {n - 1})" if n else " (it has no depth/colour pair)"))


def _check_frame(rgb, depth_m, rig, label: str, rig_label: str):
    """The frame's depth in metres, once its images agree with the rig (sizes, depth unit)."""
    from leafkit.camera import check_frame_sizes
    from leafkit.errors import InvalidParameter
    from leafkit.fusion.points import depth_in_metres

    check_frame_sizes(rig, rgb, depth_m, where=f"FRAME {label}", rig_name=rig_label)
    try:
        return depth_in_metres(depth_m)
    except InvalidParameter as exc:
        raise InvalidParameter(f"FRAME {label}: its depth image: {exc}") from None


def run(args) -> int:
    import numpy as np

    from leafkit.camera import CameraRig
    from leafkit.errors import DataNotFound, InvalidParameter
    from leafkit.fusion import FusionParams, fuse

    settings = dict(args.set)
    if args.max_depth is not None:
        settings["max_depth"] = args.max_depth
    params = FusionParams(**settings)  # checked first: a bad value is said before any frame is read
    path = Path(args.frame)
    if not path.exists():
        raise DataNotFound(f"FRAME {path} does not exist")
    from_recording = path.suffix.lower() in (".bag", ".db3") or path.is_dir()
    if from_recording:
        rgb, depth_m, truth, rig, label = _recording_frame(path, args.index or 0)
    else:
        if args.index is not None:
            raise InvalidParameter(f"--index picks a frame of a recording; FRAME {path} is one image of a dataset")
        rgb, depth_m, truth, rig, label = _dataset_frame(path, rig_given=bool(args.rig))
    rig_label = "the thesis D435i rig"
    if args.rig:
        rig_label = f"--rig {args.rig}"
        if Path(args.rig).is_dir():
            raise DataNotFound(f"--rig {args.rig} is a folder; name the rig YAML file")
        if not Path(args.rig).is_file():
            raise DataNotFound(f"--rig {args.rig} does not exist")
        rig = CameraRig.from_file(args.rig)
    elif rig is None:
        rig = CameraRig.thesis_d435i()
    elif isinstance(rig, Path):
        rig_label = str(rig)
        rig = CameraRig.from_file(rig)
    else:  # a recording: its camera_info (and extrinsic, when recorded)
        from leafkit.io.recordings import NO_EXTRINSIC

        rec, rig = rig, rig.rig()
        rig_label = f"the camera_info of {path}"
        if rec.T_depth_to_color is None:
            import sys

            print(f"leafkit fuse: warning: {NO_EXTRINSIC}", file=sys.stderr)

    depth_m = _check_frame(rgb, depth_m, rig, label, rig_label)

    scores = None
    if args.boxes == "truth":
        if truth is None:
            raise DataNotFound(f"--boxes truth: FRAME {label} has no truth file beside it")
        from leafkit.io.dataset import target_boxes

        boxes = target_boxes(truth, f"truth of {label}")
    elif args.boxes == "labels":
        if from_recording:
            raise DataNotFound(f"--boxes labels: FRAME {label} is a recording frame; labels are read from a dataset's "
                               "labels/<split>/NAME.txt")
        from leafkit.io.dataset import label_boxes

        root, split, name = path.parent.parent.parent, path.parent.name, path.stem
        boxes = label_boxes(root, split, name, (rgb.shape[1], rgb.shape[0]))
    else:
        weights = Path(args.boxes)
        if weights.is_dir():
            raise DataNotFound(f"--boxes {args.boxes!r} is a folder; name the detector weights file in it (model.pt)")
        if not weights.is_file():
            raise DataNotFound(f"--boxes {args.boxes!r}: expected 'truth' or a detector weights file, found neither")
        from leafkit.detect.infer import Detector, operating_point  # lazily: torch is heavy

        det = Detector.load(weights)
        threshold = operating_point(det.meta) if args.score_threshold is None else args.score_threshold
        from leafkit.detect.cue import up_from_truth

        # a detector with depth cues reads the frame's depth too (the vertical from a synthetic frame's pose)
        cue = det.cue(depth_m, rig, up_from_truth(truth)) if det.input != "rgb" else None
        boxes, scores = det.predict(rgb, conf_threshold=threshold, cue=cue)
        boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        scores = np.asarray(scores, dtype=float).ravel()
    estimates = fuse(depth_m, boxes, rig, params) if len(boxes) else []
    leaves_out = []
    for i, est in enumerate(estimates):
        d = est.to_dict()
        d["box"] = boxes[i].tolist()
        if scores is not None:
            d["score"] = float(scores[i])
        leaves_out.append(d)
    result = {"frame": label, "boxes": args.boxes if args.boxes in ("truth", "labels") else "detector",
              "synthetic": bool(truth.get("synthetic", False)) if truth else False, "leaves": leaves_out}
    if args.json:
        from leafkit.cli import print_json

        print_json(result)
        return 0
    print(f"{label}: {len(leaves_out)} box(es) from {result['boxes']}" + (" (synthetic)" if result["synthetic"] else ""))
    for i, d in enumerate(leaves_out):
        if d["status"] != "ok":
            print(f"  [{i}] empty: {d['reason']}")
            continue
        angles = ", ".join(f"{a:.1f}" for a in d["angles_deg"])
        weights_ = ", ".join(f"{w:.2f}" for w in d["weights"])
        g = d["best_grasp_point"]
        print(f"  [{i}] angles {angles} deg, weights {weights_}, best grasp point "
              f"({g[0]:.3f}, {g[1]:.3f}, {g[2]:.3f}) m")
    return 0
