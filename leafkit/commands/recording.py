"""``leafkit recording info|extract``: RealSense .db3 and ROS .bag recordings."""

from __future__ import annotations

from leafkit.commands._args import positive_float, positive_int


def register(sub) -> None:
    p = sub.add_parser(
        "recording",
        help="inspect or extract RealSense (.db3), ROS 2 bag folders and ROS 1 (.bag) recordings",
        description="Read a RealSense SDK 2.5x .db3 recording, a ROS 2 bag folder or a ROS 1 .bag.",
    )
    s = p.add_subparsers(dest="recording_command", metavar="ACTION")
    i = s.add_parser("info", help="streams, frame counts, intrinsics and extrinsic of a recording")
    i.add_argument("file", help="recording (.db3, .bag or a ROS 2 bag folder)")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=run_info)
    e = s.add_parser(
        "extract",
        help="write paired colour/depth frames and the cameras into the dataset layout",
        description="Pair depth and colour frames by timestamp and write DIR/images/<split>/, DIR/depth/<split>/, "
        "DIR/camera/*.yaml, DIR/rig.yaml, DIR/frames.csv and DIR/data.yaml.",
    )
    e.add_argument("file", help="recording (.db3, .bag or a ROS 2 bag folder)")
    e.add_argument(
        "--out",
        required=True,
        help="output folder: new or empty (an earlier extraction of the same recording with the same options "
        "is reused; any other content is refused, never overwritten)",
    )
    e.add_argument("--split", default="test", choices=["train", "test"], help="split to write into (default test)")
    e.add_argument(
        "--max-dt-ms", type=positive_float, default=20.0, help="largest depth/colour time difference of a pair (ms)"
    )
    e.add_argument("--every", type=positive_int, default=1, help="keep every N-th pair (default 1)")
    e.add_argument("--limit", type=positive_int, default=None, help="at most this many pairs")
    e.add_argument("--json", action="store_true", help="print a JSON summary")
    e.set_defaults(func=run_extract)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_info(args) -> int:
    from leafkit.cli import print_json
    from leafkit.io.recordings import recording_info

    info = recording_info(args.file)
    if args.json:
        print_json(info)
        return 0
    print(f"{info['path']}  ({info['format']}, {info['duration_s']:.3f} s, {info['pairs']} depth/colour pairs)")
    for s in info["streams"]:
        cam = s.get("camera")
        intr = ""
        if cam:
            K = cam["K"]
            intr = f"  fx={K[0][0]:.2f} fy={K[1][1]:.2f} cx={K[0][2]:.2f} cy={K[1][2]:.2f} dist={[round(x, 5) for x in cam['dist']]}"
        elif s["kind"] in ("depth", "color") and s.get("camera_note"):
            intr = f"  no intrinsics: {s['camera_note']}"
        print(
            f"  {s['kind']:5s} {s['topic']}  {s['count']} frames  {s['width']}x{s['height']} {s['encoding']}  fps={s['fps']}{intr}"
        )
    if info["T_depth_to_color"] is not None:
        print(f"  T_depth_to_color ({info['extrinsic_source']}):")
        for row in info["T_depth_to_color"]:
            print("    " + "  ".join(f"{v: .6f}" for v in row))
    elif info["depth_topic"] and info["color_topic"]:
        print("  T_depth_to_color: none recorded (an extracted rig.yaml would hold the identity)")
    print(f"  depth unit: {info['depth_unit_m']} m")
    return 0


def run_extract(args) -> int:
    import sys

    from leafkit.cli import print_json
    from leafkit.io.recordings import extract

    # --every, --limit and --max-dt-ms are checked by their argparse types (a NaN or 0 is a usage error)
    summary = extract(
        args.file, args.out, split=args.split, max_dt=args.max_dt_ms / 1000.0, every=args.every, limit=args.limit
    )
    if args.json:
        print_json(summary)
        return 0
    if summary.get("reused"):
        print(
            f"{summary['out']} already holds this extraction of {args.file}: {summary['frames']} frames "
            f"(split {summary['split']}); nothing was written"
        )
    else:
        print(f"extracted {summary['frames']} frames from {args.file} into {summary['out']} (split {summary['split']})")
    if summary.get("rig") is None and summary.get("note"):
        # the frames are usable without cameras, but fusion needs them: say so where it is seen, not only in --json
        print(f"leafkit recording: warning: no rig.yaml or camera/ written: {summary['note']}", file=sys.stderr)
    if summary.get("warning"):
        print(f"leafkit recording: warning: {summary['warning']}", file=sys.stderr)
    return 0
