"""``leafkit calibrate``: camera intrinsics from chessboard images, LiDAR-camera extrinsics, synthetic boards."""

from __future__ import annotations

import re
from pathlib import Path

from leafkit.commands._args import nonneg_float, positive_float, positive_int, seed
from leafkit.fsutil import check_out_file

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}

#: Largest image ``synth`` renders: rendering takes about 220 bytes of memory per pixel,
#: so a camera file with a mistyped image size (100000 x 100000) would exhaust memory.
MAX_SYNTH_PIXELS = 40_000_000
#: Most views ``synth`` renders in one run: every view is rendered (and held in memory)
#: before anything is written, so that a failure leaves no half-written folder.
MAX_SYNTH_VIEWS = 1000


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate a camera (chessboard, Zhang) or a LiDAR-camera pair; render synthetic boards",
        description="Camera calibration as in thesis section 4.2.",
    )
    cs = p.add_subparsers(dest="calibrate_command", metavar="WHAT")

    pi = cs.add_parser(
        "intrinsics",
        help="camera matrix and distortion from chessboard images (cv2.calibrateCamera)",
        description=(
            "Detects the chessboard (inner corners COLSxROWS, as OpenCV counts them) in every image, refines "
            "the corners to sub-pixel accuracy and runs Zhang's calibration. Writes an OpenCV FileStorage YAML "
            "(or ROS camera_info YAML). Each view's reprojection RMS is listed, worst first; images where the "
            "board is not found are listed with the reason. An existing --out is kept unless --force."
        ),
    )
    pi.add_argument("images", nargs="+", metavar="IMAGE", help="chessboard images, or folders of images")
    pi.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x6")
    pi.add_argument("--square", required=True, type=float, metavar="METRES", help="square size in metres, e.g. 0.025")
    pi.add_argument("--out", required=True, help="calibration file to write, e.g. cam.yaml")
    pi.add_argument("--format", choices=("opencv", "ros"), default="opencv", help="file format (default opencv)")
    pi.add_argument("--rational", action="store_true", help="fit k4, k5, k6 too (8 coefficients)")
    pi.add_argument("--fix-k3", action="store_true", help="keep k3 = 0")
    pi.add_argument("--min-views", type=positive_int, default=3, help="fewest usable views (default 3)")
    pi.add_argument(
        "--max-view-rms",
        type=positive_float,
        default=None,
        metavar="PX",
        help="reject views whose reprojection RMS exceeds PX pixels and calibrate again",
    )
    pi.add_argument(
        "--outlier-factor",
        type=nonneg_float,
        default=3.0,
        metavar="F",
        help="reject views whose RMS exceeds F x the median view (and 0.5 px); 0 turns it off (default 3)",
    )
    pi.add_argument("--force", action="store_true", help="replace --out if it exists")
    pi.add_argument("--json", action="store_true", help="print the result as JSON")
    pi.set_defaults(func=run_intrinsics)

    pe = cs.add_parser(
        "extrinsic",
        help="LiDAR (or any 3-D sensor) to camera transform from board views seen by both",
        description=(
            "For each view give the camera image and the sensor's points on the board (already cut out, "
            "in the sensor frame; .npy, .txt/.xyz/.csv, .pcd or .ply), in the same order. The board pose in "
            "each image gives a plane; a plane is fitted to each cloud; rotation from the normals, translation "
            "from the plane distances, then a joint point-to-plane refinement. Writes T_sensor_to_camera "
            "(p_camera = R p_sensor + t) as OpenCV FileStorage YAML."
        ),
    )
    pe.add_argument("--camera", required=True, help="the camera's calibration file (OpenCV or ROS YAML)")
    pe.add_argument("--images", nargs="+", required=True, metavar="IMAGE", help="one image per view")
    pe.add_argument("--clouds", nargs="+", required=True, metavar="CLOUD", help="the board's points per view")
    pe.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, e.g. 7x5")
    pe.add_argument("--square", required=True, type=float, metavar="METRES", help="square size in metres")
    pe.add_argument("--out", required=True, help="transform file to write, e.g. T_lidar_to_camera.yaml")
    pe.add_argument("--no-refine", action="store_true", help="closed form only, no joint refinement")
    pe.add_argument("--force", action="store_true", help="replace --out if it exists")
    pe.add_argument("--json", action="store_true", help="print the result as JSON")
    pe.set_defaults(func=run_extrinsic)

    pr = cs.add_parser(
        "rig",
        help="a rig file (colour + depth camera and T_depth_to_color) for fuse --rig, from your own calibration",
        description=(
            "Joins two camera calibrations (OpenCV, ROS or leafkit YAML, e.g. from `calibrate intrinsics`) and "
            "the depth-to-colour transform (p_color = R p_depth + t, metres: a T_depth_to_color field, or the "
            "one T_... field of a transform file such as `calibrate extrinsic` writes) into one rig YAML, "
            "checked as fuse and batch read it. An existing --out is kept unless --force."
        ),
    )
    pr.add_argument("--color", required=True, metavar="YAML", help="the colour camera's calibration")
    pr.add_argument("--depth", required=True, metavar="YAML", help="the depth camera's calibration")
    g = pr.add_mutually_exclusive_group(required=True)
    g.add_argument("--T", dest="transform", metavar="YAML", help="the depth-to-colour transform file")
    g.add_argument("--identity", action="store_true",
                   help="depth already registered to colour (aligned streams): the identity transform")
    pr.add_argument("--out", required=True, help="rig file to write, e.g. my_rig.yaml")
    pr.add_argument("--force", action="store_true", help="replace --out if it exists")
    pr.add_argument("--json", action="store_true", help="print the rig as JSON")
    pr.set_defaults(func=run_rig)

    ps = cs.add_parser(
        "synth",
        help="render synthetic chessboard views (and VLP-16-like board scans) with known truth",
        description=(
            "Renders chessboard images through a camera model (default: the thesis's D435i colour camera "
            "P2/D2), exactly distorted, and writes them with a truth.json (marked synthetic). With --lidar "
            "also writes each view's simulated 16-ring LiDAR points on the board (.npy) and the true "
            "LiDAR-to-camera transform."
        ),
    )
    ps.add_argument("--out", required=True, help="folder to write into")
    ps.add_argument("--n", type=positive_int, default=15, help="number of views, at most 1000 (default 15)")
    ps.add_argument("--board", default=None, metavar="COLSxROWS", help="inner corners (default 9x6, 7x5 with --lidar)")
    ps.add_argument(
        "--square", type=float, default=None, help="square size in metres (default 0.025, 0.1 with --lidar)"
    )
    ps.add_argument("--camera", default=None, help="camera file to render through (default thesis P2/D2)")
    ps.add_argument("--lidar", action="store_true", help="also simulate the LiDAR scans for the extrinsic")
    ps.add_argument("--seed", type=seed, default=0, help="random seed, an integer >= 0 (default 0)")
    ps.add_argument("--json", action="store_true", help="print the summary as JSON")
    ps.set_defaults(func=run_synth)
    p.set_defaults(func=_usage(p))


def _usage(parser):
    def run(args) -> int:
        parser.print_help()
        return 2

    return run


def _board(args, default: str, default_square: float):
    from leafkit.calibration import SQUARE_RANGE_M, Chessboard, parse_board
    from leafkit.errors import InvalidParameter, positive

    cols, rows = parse_board(args.board or default)
    # --square keeps type=float and is checked here, so that a bad value is an error line
    # naming the option (exit 2) like a bad --board, whatever the value; Chessboard checks the
    # same range for library callers
    square = positive("--square", args.square if args.square is not None else default_square, "m")
    lo, hi = SQUARE_RANGE_M
    if not lo <= square <= hi:
        raise InvalidParameter(
            f"--square must be between {lo:g} and {hi:g} metres, got {args.square!r} (metres, not mm or cm?)"
        )
    return Chessboard(cols, rows, square)


def _check_out_dir(out: str, will_write) -> Path:
    """Refuse an output folder that is a file (or lies under one), or that holds a folder named
    like a file about to be written (``will_write(name)``), before anything is rendered or
    written: otherwise the run would fail half-way, with some files written.  Nothing is created."""
    from leafkit.errors import OutputError
    from leafkit.fsutil import check_dir_path

    p = check_dir_path(out)
    if p.is_dir():
        for q in p.iterdir():
            if q.is_dir() and will_write(q.name):
                raise OutputError(f"cannot write {q}: it is a folder")
    return p


def _old_synth_views(out: Path) -> set[str]:
    """The files an earlier ``calibrate synth`` wrote into ``out`` (from its truth.json; none otherwise)."""
    import json

    try:
        old = json.loads((out / "truth.json").read_text())
    except (OSError, ValueError):
        return set()
    if not isinstance(old, dict) or old.get("synthetic") is not True or not isinstance(old.get("views"), list):
        return set()
    names = set()
    for v in old["views"]:
        if isinstance(v, dict):
            for k in ("image", "cloud"):
                n = v.get(k)
                if isinstance(n, str) and re.fullmatch(r"board_\d{3,}(\.png|_lidar\.npy)", n):
                    names.add(n)
    return names


def _expand_images(items: list[str]) -> list[Path]:
    """The image files named or inside the folders named, in order, each file once.

    A file named twice (``imgs imgs/v01.png``, or a shell glob that overlaps a folder) would
    otherwise count as two views of the same pose and weigh that view double in the fit.
    """
    from leafkit.io.dataset import UNREADABLE_PHOTO_SUFFIXES

    for it in items:
        p = Path(it)
        if p.is_dir():
            # photos in formats OpenCV does not read (a phone's HEIC, a camera's raw files) are named, not
            # silently left out; other files (a truth.json, the clouds beside the images) are not photos
            unread = sorted(q.name for q in p.iterdir() if q.is_file() and not q.name.startswith(".")
                            and q.suffix.lower() in UNREADABLE_PHOTO_SUFFIXES)
            if unread:
                _warn(f"folder {p}: {len(unread)} photo(s) left out (e.g. {unread[0]}): OpenCV cannot read "
                      f"{', '.join(sorted({Path(n).suffix.lower() for n in unread}))} files; convert them to JPEG "
                      "or PNG (a phone can be set to save JPEG)")
    seen: set[Path] = set()
    unique = []
    for q in _expand_files(items, IMAGE_SUFFIXES, "images"):
        key = q.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(q)
    return unique


CLOUD_SUFFIXES = {".npy", ".txt", ".csv", ".xyz", ".pcd", ".ply"}


def _expand_files(items: list[str], suffixes, what: str) -> list[Path]:
    """The files named, or inside the folders named (by suffix, sorted), in order."""
    from leafkit.errors import DataNotFound

    out: list[Path] = []
    for it in items:
        p = Path(it)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in suffixes and q.is_file())
            if not found:
                raise DataNotFound(f"folder {p} holds no {what} ({', '.join(sorted(suffixes))})")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise DataNotFound(f"{what[:-1]} {p} does not exist")
    return out


def _number(name: str) -> int | None:
    """The last run of digits in a file's stem (``img_12.png`` -> 12), or None."""
    found = re.findall(r"\d+", Path(name).stem)
    return int(found[-1]) if found else None


def _pair_by_number(images: list[str], clouds: list[str]) -> tuple[list[str], list[str], str]:
    """Images and clouds pair by position; when both are numbered (``img_1 .. img_11``, ``scan_01 ..
    scan_11``) and the positions pair different numbers (a shell sorts ``img_10`` before ``img_2``),
    they are paired by number instead, and the note says so.  Numbers that cannot pair up one to one
    leave the order as given, with a note naming the first mismatch."""
    ni, nc = [_number(p) for p in images], [_number(p) for p in clouds]
    if None in ni or None in nc or ni == nc:
        return images, clouds, ""
    if sorted(ni) == sorted(nc) and len(set(ni)) == len(ni):
        by_num = dict(zip(nc, clouds, strict=True))
        order = sorted(range(len(images)), key=lambda i: ni[i])
        return ([images[i] for i in order], [by_num[ni[i]] for i in order],
                "images and clouds paired by the number in their names (the order given paired e.g. "
                f"{Path(images[next(i for i in range(len(ni)) if ni[i] != nc[i])]).name} with another number's cloud)")
    k = next(i for i in range(len(ni)) if ni[i] != nc[i])
    return images, clouds, (f"paired by position: {Path(images[k]).name} with {Path(clouds[k]).name}; if these are "
                            "not the same view, name the files so that they pair")


def _warn(message: str) -> None:
    import sys

    print(f"leafkit calibrate: warning: {message}", file=sys.stderr)


def run_intrinsics(args) -> int:
    import numpy as np

    from leafkit import calib_io
    from leafkit.calibration import calibrate_intrinsics
    from leafkit.cli import print_json

    board = _board(args, "9x6", 0.025)
    images = _expand_images(args.images)
    check_out_file(args.out, "cam.yaml", images, force=args.force)
    res = calibrate_intrinsics(
        [str(p) for p in images],
        board,
        rational=args.rational,
        fix_k3=args.fix_k3,
        min_views=args.min_views,
        max_view_rms_px=args.max_view_rms,
        outlier_factor=args.outlier_factor if args.outlier_factor > 0 else None,
        progress=not args.json,
    )
    import time

    extra = {
        "calibration_time": time.strftime("%a %b %d %H:%M:%S %Y"),
        "nframes": len(res.views_used),
        "board_width": board.cols,
        "board_height": board.rows,
        "square_size": board.square,
        "avg_reprojection_error": res.rms_px,
        "per_view_reprojection_errors": np.array([res.per_view_rms_px[v] for v in res.views_used]),
    }
    cam = res.camera.replace(name=res.camera.name)
    calib_io.write_camera(
        args.out,
        cam,
        format=args.format,
        extra=extra if args.format == "opencv" else None,
        comment=f"leafkit calibrate intrinsics: {len(res.views_used)} views, RMS {res.rms_px:.4f} px",
    )
    summary = res.summary() | {"out": str(args.out)}
    if args.json:
        print_json(summary)
    else:
        c = res.camera
        sd = res.std_px
        print(f"fx {c.fx:.3f}  fy {c.fy:.3f}  cx {c.cx:.3f}  cy {c.cy:.3f}  dist {np.round(c.dist, 6).tolist()}")
        print(f"std fx {sd['fx']:.3f}  fy {sd['fy']:.3f}  cx {sd['cx']:.3f}  cy {sd['cy']:.3f} px")
        print(f"RMS {res.rms_px:.4f} px over {len(res.views_used)} views -> {args.out}")
        # worst first, so that a view worth dropping is at the top
        for v, e in sorted(res.per_view_rms_px.items(), key=lambda kv: -kv[1]):
            print(f"view {v}: RMS {e:.4f} px")
        for v, why in res.views_rejected.items():
            print(f"rejected {v}: {why}")
    for w in res.warnings:
        _warn(w)
    return 0


def run_extrinsic(args) -> int:
    from leafkit import calib_io
    from leafkit.calibration import _read_image, board_pose, calibrate_extrinsic, detect_chessboard, load_points
    from leafkit.cli import print_json
    from leafkit.errors import CalibrationError, FileFormatError, InvalidParameter

    board = _board(args, "7x5", 0.1)
    cam = calib_io.read_camera(args.camera)
    # a folder stands for its files (as in `intrinsics`); a missing file is a typing error: said
    # before anything is detected
    images = [str(q) for q in _expand_images(args.images)]
    clouds_in = [str(q) for q in _expand_files(args.clouds, CLOUD_SUFFIXES, "point files")]
    if len(images) != len(clouds_in):
        raise InvalidParameter(
            f"--images and --clouds must pair up one per view, got {len(images)} images and {len(clouds_in)} clouds"
        )
    images, clouds_in, note = _pair_by_number(images, clouds_in)
    if note:
        _warn(note)
    check_out_file(args.out, "T_lidar_to_camera.yaml", [args.camera, *images, *clouds_in], force=args.force)
    planes, clouds, used, used_clouds, rejected = [], [], [], [], {}
    for img_path, cloud_path in zip(images, clouds_in, strict=True):
        try:
            img = _read_image(Path(img_path))
        except FileFormatError as exc:  # an unreadable image is a rejected view, as in `intrinsics`
            rejected[img_path] = str(exc)
            continue
        if img.shape[::-1] != cam.size:
            rejected[img_path] = f"image size {img.shape[::-1]} differs from the camera's {cam.size}"
            continue
        det = detect_chessboard(img, board, name=img_path)
        if not det.found:
            rejected[img_path] = det.reason
            continue
        planes.append(board_pose(cam, board, det.corners))
        clouds.append(load_points(cloud_path))
        used.append(img_path)
        used_clouds.append(cloud_path)
    if len(used) < 3:
        raise CalibrationError(
            f"too few views with the board found: {len(used)} of {len(images)}, need at least 3"
            + ("".join(f"; {k}: {v}" for k, v in list(rejected.items())[:3]))
        )
    res = calibrate_extrinsic(planes, clouds, refine=not args.no_refine, names=used_clouds)
    dropped = {c: k for c, k in zip(used_clouds, res.n_nonfinite_dropped, strict=True) if k}
    calib_io.write_transform(
        args.out,
        res.T_sensor_to_camera,
        name="T_sensor_to_camera",
        comment="leafkit calibrate extrinsic: p_camera = R p_sensor + t (metres)",
        extra={
            "rms_point_to_plane_m": res.rms_m,
            "n_views": res.n_views,
            "n_points": res.n_points,
            "std_rotation_deg": res.std_rotation_deg,
            "std_translation_m": res.std_translation_m,
        },
    )
    summary = res.summary() | {
        "views_used": used,
        "views_rejected": [{"view": k, "reason": v} for k, v in rejected.items()],
        "out": str(args.out),
    }
    if args.json:
        print_json(summary)
    else:
        print(f"rotation (roll, pitch, yaw) {[round(a, 3) for a in summary['rotation_rpy_deg']]} deg")
        print(f"translation {[round(a, 4) for a in summary['translation_m']]} m")
        print(f"point-to-plane RMS {res.rms_m * 100:.2f} cm over {res.n_views} views -> {args.out}")
        print(
            f"uncertainty (one sigma, worst axis) {res.std_rotation_deg:.3f} deg, "
            f"{res.std_translation_m * 100:.2f} cm"
        )
        # worst first, as `intrinsics` lists them: a view paired with the wrong cloud stands out
        for i in sorted(range(len(used)), key=lambda i: -res.per_view_rms_m[i]):
            print(f"view {used[i]} + {used_clouds[i]}: RMS {res.per_view_rms_m[i] * 100:.2f} cm")
        for v, why in rejected.items():
            print(f"rejected {v}: {why}")
        for c, k in dropped.items():
            print(f"dropped {k} NaN or infinite points from {c}")
    for w in res.warnings:
        _warn(w)
    return 0


def _rig_transform(path: str):
    """The depth-to-colour transform of a file: its ``T_depth_to_color``, else its only ``T_...`` field."""
    from leafkit import calib_io
    from leafkit.errors import FileFormatError

    data, _ = calib_io._load_yaml(Path(path))
    names = [k for k in data if isinstance(k, str) and k.startswith("T_")] if isinstance(data, dict) else []
    if "T_depth_to_color" in names:
        return calib_io.read_transform(path, "T_depth_to_color")
    if len(names) == 1:
        T = calib_io.read_transform(path, names[0])
        calib_io._check_baseline(Path(path), names[0], T)  # a depth-to-colour baseline is centimetres
        return T
    raise FileFormatError(f"{path}: expected one transform field T_depth_to_color (or a single T_... field), "
                          f"found {names or 'none'}")


def run_rig(args) -> int:
    import numpy as np

    from leafkit import calib_io
    from leafkit.camera import CameraRig
    from leafkit.cli import print_json

    inputs = [args.color, args.depth] + ([args.transform] if args.transform else [])
    check_out_file(args.out, "my_rig.yaml", inputs, force=args.force)
    color, depth = calib_io.read_camera(args.color), calib_io.read_camera(args.depth)
    T = np.eye(4) if args.identity else _rig_transform(args.transform)
    rig = CameraRig(color=color, depth=depth, T_depth_to_color=T)
    from leafkit.fsutil import atomic_path

    src = "identity (aligned streams)" if args.identity else args.transform
    with atomic_path(args.out) as tmp:  # what fuse --rig will read, checked before it replaces --out
        calib_io.write_rig(tmp, rig, comment=f"leafkit calibrate rig: colour {args.color}, depth {args.depth}, "
                                             f"T_depth_to_color {src}")
        calib_io.read_rig(tmp)
    if args.json:
        print_json({"out": str(args.out), "color": color.to_dict(), "depth": depth.to_dict(),
                    "T_depth_to_color": np.asarray(T).tolist()})
    else:
        t = np.asarray(T)[:3, 3]
        print(f"rig: colour {color.width}x{color.height} fx {color.fx:.2f}, depth {depth.width}x{depth.height} "
              f"fx {depth.fx:.2f}, baseline {np.linalg.norm(t) * 100:.2f} cm -> {args.out}")
    return 0


def run_synth(args) -> int:
    import cv2
    import numpy as np

    from leafkit import calib_io
    from leafkit.calibration import random_board_poses, render_chessboard
    from leafkit.cli import print_json
    from leafkit.errors import InvalidParameter, OutputError
    from leafkit.fsutil import replace_entries, staging_dir, write_json

    if not 1 <= args.n <= MAX_SYNTH_VIEWS:
        raise InvalidParameter(f"--n must be from 1 to {MAX_SYNTH_VIEWS} views, got {args.n}")
    cam = calib_io.read_camera(args.camera) if args.camera else calib_io.thesis_p2_d2()
    if cam.width * cam.height > MAX_SYNTH_PIXELS:
        raise InvalidParameter(
            f"camera {args.camera}: {cam.width}x{cam.height} px is too large to render "
            f"(at most {MAX_SYNTH_PIXELS / 1e6:g} megapixels)"
        )
    board = _board(args, "7x5" if args.lidar else "9x6", 0.1 if args.lidar else 0.025)

    def will_write(name: str) -> bool:
        m = re.fullmatch(r"board_(\d{3,})(\.png|_lidar\.npy)", name)
        return name == "truth.json" or (m is not None and int(m.group(1)) < args.n)

    out = _check_out_dir(args.out, will_write)
    if out.is_dir():
        # only an earlier synthetic set is replaced: a truth.json or board_NNN.png of one's own (real
        # photographs of the board) is refused before anything is rendered
        earlier = _old_synth_views(out)
        truth_is_ours = bool(earlier) or not (out / "truth.json").exists()
        mine = sorted(q.name for q in out.iterdir() if q.is_file() and will_write(q.name)
                      and q.name not in earlier and (q.name != "truth.json" or not truth_is_ours))
        if mine:
            raise OutputError(
                f"--out {out} holds {', '.join(mine[:3])}{', ...' if len(mine) > 3 else ''}, which are not an earlier "
                "'calibrate synth' set's: they would be replaced; name another folder"
            )
    rng = np.random.default_rng(args.seed)
    truth = {
        "synthetic": True,
        "camera": cam.to_dict(),
        "board": {"cols": board.cols, "rows": board.rows, "square": board.square},
        "seed": args.seed,
        "views": [],
    }
    if args.lidar:
        from leafkit import lidar

        T = lidar.default_T_lidar_to_camera()
        views = lidar.simulate_board_views(cam, board, args.n, T_lidar_to_cam=T, rng=rng)
        truth["T_lidar_to_camera"] = T.tolist()
        items = [(v.image, v.T_board_to_cam, v.board_points) for v in views]
    else:
        poses = random_board_poses(cam, board, args.n, rng=rng)
        items = [(render_chessboard(cam, board, T, rng=rng), T, None) for T in poses]
    # the folder is created only now, so that a run that fails above (no pose fits, bad camera) leaves
    # none; the views are written into a temporary folder inside it and moved in together with
    # truth.json, so a failed run (a full disk) leaves the previous views and their truth as they were
    with staging_dir(out) as tmp:
        names = []
        for i, (img, T, pts) in enumerate(items):
            name = f"board_{i:03d}.png"
            # imwrite reports failure (disk full...) by returning False
            if not cv2.imwrite(str(tmp / name), img):
                raise OutputError(f"cannot write {out / name}: OpenCV could not write the image")
            names.append(name)
            entry = {"image": name, "T_board_to_camera": np.asarray(T).tolist()}
            if pts is not None:
                cname = f"board_{i:03d}_lidar.npy"
                try:
                    np.save(tmp / cname, pts)
                except OSError as exc:
                    raise OutputError(f"cannot write {out / cname}: {exc.strerror or exc}") from None
                names.append(cname)
                entry["cloud"] = cname
            truth["views"].append(entry)
        write_json(tmp / "truth.json", truth)
        stale = _old_synth_views(out) - set(names)
        replace_entries(tmp, out, [*names, "truth.json"])
    for name in sorted(stale):  # the earlier set's views beyond this one's: calibrate would read them too
        (out / name).unlink(missing_ok=True)
    summary = {"out": str(out), "n": len(items), "synthetic": True, "lidar": bool(args.lidar)}
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {len(items)} synthetic views to {out} (truth in truth.json)")
    return 0
