"""``leafkit detect``: find leaves in images with a trained detector."""

from __future__ import annotations

from leafkit.commands._args import nms_iou, score_threshold


def register(sub) -> None:
    p = sub.add_parser("detect", help="detect leaves in images with a trained model")
    p.add_argument("images", nargs="+", help="image files (PNG/JPEG); for a detector trained with --input rgbh or rgbhv, "
                   "colour images in the dataset layout (DIR/images/SPLIT/NAME.png, their depth in "
                   "DIR/depth/SPLIT/NAME.png)")
    p.add_argument("--weights", required=True, help="checkpoint written by `leafkit train` (model.pt)")
    p.add_argument("--conf", type=score_threshold, default=0.25, help="minimum score of a reported box (default 0.25)")
    p.add_argument("--iou", type=nms_iou, default=None,
                   help="NMS IoU threshold (default: the one the model was trained with, else 0.45)")
    p.add_argument("--rig", metavar="YAML", help="camera rig of the depth cues of an rgbh or rgbhv detector (default: the "
                   "dataset's rig.yaml, else the thesis D435i)")
    p.add_argument("--device", help="torch device (default: the GPU when present, else the CPU)")
    p.add_argument("--save-overlays", metavar="DIR", help="write each image with its boxes drawn to DIR")
    p.add_argument("--json", action="store_true", help="print the boxes as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    from leafkit.detect.data import read_image
    from leafkit.detect.infer import Detector, draw_detections
    from leafkit.errors import DataNotFound

    det = Detector.load(args.weights, conf_threshold=args.conf, iou_threshold=args.iou, device=args.device)
    rig = _rig_file(args.rig)
    paths = [Path(p) for p in args.images]
    for p in paths:
        if p.is_dir():
            raise DataNotFound(f"image {p} is a folder; name the image files (e.g. {p}/*.png)")
        if not p.is_file():
            raise DataNotFound(f"image {p} does not exist")
    if det.input != "rgb":  # every image's depth is looked for before anything is written
        from leafkit.detect.cue import missing_depth

        missing = missing_depth(paths)
        if missing:
            raise DataNotFound(f"{args.weights} was trained with depth cues (input {det.input}) and needs each image's "
                               f"depth image: {len(missing)} of the {len(paths)} are missing (e.g. {missing[0]})")
    if args.save_overlays:
        # Decode (and check) every image before anything is written, so that a bad one among
        # many leaves no overlays of the others behind; one image at a time, so that thousands
        # of frames do not all sit in memory (each is decoded again below).
        from leafkit.fsutil import make_dir

        for p in paths:
            img = det.check_image(read_image(p), name=str(p))
            if det.input != "rgb":  # its depth too (size, unit, the rig's colour size)
                from leafkit.detect.cue import image_cue

                image_cue(p, img.shape, rig, det.input)
        make_dir(args.save_overlays, "overlay folder")
        overlays = overlay_names(paths)
    results = []
    for i, p in enumerate(paths):
        img = det.check_image(read_image(p), name=str(p))
        cue = None
        if det.input != "rgb":
            from leafkit.detect.cue import image_cue

            cue = image_cue(p, img.shape, rig, det.input)
        boxes, scores = det.predict(img, cue=cue)
        results.append({"path": str(p), "width": img.shape[1], "height": img.shape[0],
                        "boxes": np.asarray(boxes, np.float64).round(2).tolist(),
                        "scores": np.asarray(scores, np.float64).round(4).tolist()})
        if args.save_overlays:
            import cv2

            from leafkit.errors import OutputError
            from leafkit.fsutil import atomic_path

            out = Path(args.save_overlays) / overlays[i]
            with atomic_path(out) as tmp:
                if not cv2.imwrite(str(tmp), cv2.cvtColor(draw_detections(img, boxes, scores), cv2.COLOR_RGB2BGR)):
                    raise OutputError(f"cannot write {out}: OpenCV could not write the image")
            results[-1]["overlay"] = str(out)
    if args.json:
        from leafkit.cli import print_json

        print_json({"weights": str(args.weights), "synthetic_model": bool(det.meta.get("synthetic", False)),
                    "conf_threshold": args.conf, "images": results})
    else:
        for r in results:
            print(f"{r['path']}: {len(r['boxes'])} leaves")
            for b, s in zip(r["boxes"], r["scores"], strict=True):
                print(f"  {s:.3f}  x1 {b[0]:.1f}  y1 {b[1]:.1f}  x2 {b[2]:.1f}  y2 {b[3]:.1f}")
    return 0


def _rig_file(path):
    """The CameraRig of a --rig file, or None (then each image's dataset rig.yaml, else the thesis D435i)."""
    if path is None:
        return None
    from pathlib import Path

    from leafkit.camera import CameraRig
    from leafkit.errors import DataNotFound

    if not Path(path).is_file():
        raise DataNotFound(f"--rig {path} is not a file (a rig YAML, e.g. DIR/rig.yaml)")
    return CameraRig.from_file(path)


def overlay_names(paths) -> list[str]:
    """``NAME_detections.png`` per image, numbered (``NAME_2_detections.png``...) where two different
    images share a name (``a/x.png`` and ``b/x.png``), so that no overlay of a run overwrites another's
    (an image named twice keeps its one overlay)."""
    names, used, given = [], set(), {}
    for p in paths:
        key = p.resolve()
        if key not in given:
            name, k = f"{p.stem}_detections.png", 1
            while name.lower() in used:  # lower: case-insensitive file systems
                k += 1
                name = f"{p.stem}_{k}_detections.png"
            used.add(name.lower())
            given[key] = name
        names.append(given[key])
    return names
