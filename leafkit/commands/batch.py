"""``leafkit batch``: detection and fusion of many frames on dask.distributed, into Parquet.

Exit status: 0 when every frame of the inputs is in the output and none is recorded as failed;
1 (:data:`leafkit.cli.EXIT_FAILURE`) when a frame failed in this run or is still recorded as failed
by an earlier one (each is printed with the first line of its error); 2 for bad input.
"""

from __future__ import annotations

import sys

from leafkit.commands import _args

#: Failed frames printed with their reason (the rest are counted; the output's error column has all).
SHOW_FAILED = 10


def register(sub) -> None:
    p = sub.add_parser(
        "batch",
        help="detect + fuse every frame of datasets/recordings on a dask cluster; one Parquet row per leaf",
        description=(
            "Runs boxes (truth files, YOLO label files or a detector) and fusion on every frame of the inputs on dask.distributed "
            "(a LocalCluster unless --scheduler is given) and writes one row per leaf estimate to a Parquet "
            "folder. Re-running with the same --out skips frames already written. Exit status 1 when a frame "
            "failed (in this run, or recorded as failed by an earlier one), each printed with its reason."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="dataset folders (synthetic layout) or recording files")
    p.add_argument("--out", required=True, help="output Parquet folder, e.g. results.parquet")
    p.add_argument(
        "--boxes",
        default="truth",
        help="'truth' (the target leaves of each frame's truth file), 'labels' (its YOLO label file, "
             "labels/<split>/NAME.txt: hand-labelled boxes) or the path of detector weights (default truth)",
    )
    p.add_argument("--split", default=None, help="only this split of each dataset (default: every split)")
    p.add_argument("--scheduler", default=None, help="address of an existing dask scheduler, e.g. tcp://host:8786")
    p.add_argument(
        "--rig", default=None, metavar="YAML",
        help="camera rig file for every frame (default: a dataset's rig.yaml, else the thesis D435i; a recording's "
        "camera_info, and a recording without usable camera_info fails unless --rig is given)",
    )  # fmt: skip
    p.add_argument(
        "--workers", type=_args.positive_int, default=None, help="LocalCluster worker processes (default: CPU count)"
    )
    p.add_argument(
        "--score", type=_args.score_threshold, default=None,
        help="detector score threshold (default: the detector's operating point from training, else 0.5)",
    )  # fmt: skip
    p.add_argument("--no-resume", action="store_true", help="start over instead of skipping frames already written")
    p.add_argument("--retry-failed", action="store_true", help="process frames recorded as failed again")
    p.add_argument(
        "--func",
        dest="frame_func",
        default=None,
        metavar="MODULE:FUNCTION",
        help="a per-frame function func(FrameRef) -> rows to run instead of detection + fusion",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def _load_func(spec: str):
    import importlib

    from leafkit.errors import InvalidParameter

    mod, sep, name = spec.partition(":")
    if not sep or not mod or not name:
        raise InvalidParameter(f"--func must be MODULE:FUNCTION, got {spec!r}")
    try:
        fn = getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as exc:
        raise InvalidParameter(f"--func {spec!r}: cannot import it ({exc})") from None
    if not callable(fn):
        raise InvalidParameter(f"--func {spec!r}: expected a callable, found {type(fn).__name__}")
    return fn


def run(args) -> int:
    from pathlib import Path

    from leafkit import batch
    from leafkit.cli import EXIT_FAILURE, EXIT_OK, print_json
    from leafkit.errors import DataNotFound, InvalidParameter

    if args.scheduler:
        batch.check_scheduler_address(args.scheduler)
    if args.rig is not None and not Path(args.rig).is_file():
        raise DataNotFound(f"--rig {args.rig}: no such rig file")
    if args.rig is not None:  # read it now: a bad rig file is one line before the cluster starts
        from leafkit.camera import CameraRig

        CameraRig.from_file(args.rig)
    frames = batch.discover_frames(args.inputs, split=args.split)
    if args.frame_func:
        if args.rig is not None:
            raise InvalidParameter("--rig applies to detection + fusion; a --func function reads its own rig")
        func = _load_func(args.frame_func)
        config = {"function": args.frame_func}
    else:
        func = batch.FusionStep(boxes=args.boxes, score_threshold=args.score, rig=args.rig)
        config = None
        if args.rig is None:
            for warning in batch.extrinsic_warnings(frames):  # said once per input, before the cluster starts
                print(f"leafkit batch: warning: {warning}", file=sys.stderr)
    summary = batch.run_batch(
        frames,
        func,
        args.out,
        scheduler=args.scheduler,
        n_workers=args.workers,
        resume=not args.no_resume,
        retry_failed=args.retry_failed,
        config=config,
        progress=not args.json,
    )
    code = EXIT_FAILURE if summary.frames_failed_in_output else EXIT_OK
    if args.json:
        print_json(summary.to_dict())
        return code
    if summary.previous_run_unfinished:
        print(f"note: {summary.previous_run_unfinished}; its whole frames are kept, the others processed now")
    print(
        f"{summary.frames_total} frames: {summary.frames_processed} processed, {summary.frames_skipped} already "
        f"in {summary.out}, {summary.frames_failed} failed; {summary.rows_written} rows in {summary.seconds:.1f} s "
        f"on {summary.workers} worker(s)"
    )
    _print_failed("failed", summary.failed, summary.errors)
    if summary.failed_earlier:
        print(
            f"{len(summary.failed_earlier)} frame(s) recorded as failed by an earlier run are still failed in "
            f"{summary.out} (--retry-failed processes them again):"
        )
        _print_failed("failed earlier", summary.failed_earlier, summary.errors)
    if code:
        print(f"{summary.frames_failed_in_output} of {summary.frames_total} frames failed; exit status {code}")
    return code


def _print_failed(label: str, frames: list[str], errors: dict[str, str]) -> None:
    for f in frames[:SHOW_FAILED]:
        print(f"  {label}: {f}: {errors.get(f, '(no error recorded)')}")
    if len(frames) > SHOW_FAILED:
        print(f"  ... and {len(frames) - SHOW_FAILED} more (every reason is in the output's error column)")
