"""``leafkit batch``: detection and fusion of many frames on dask.distributed, into Parquet."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "batch",
        help="detect + fuse every frame of datasets/recordings on a dask cluster; one Parquet row per leaf",
        description=(
            "Runs boxes (truth labels or a detector) and fusion on every frame of the inputs on dask.distributed "
            "(a LocalCluster unless --scheduler is given) and writes one row per leaf estimate to a Parquet "
            "folder. Re-running with the same --out skips frames already written."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="dataset folders (synthetic layout) or recording files")
    p.add_argument("--out", required=True, help="output Parquet folder, e.g. results.parquet")
    p.add_argument(
        "--boxes",
        default="truth",
        help="'truth' (the dataset's labelled boxes) or the path of detector weights (default truth)",
    )
    p.add_argument("--split", default=None, help="only this split of each dataset (default: every split)")
    p.add_argument("--scheduler", default=None, help="address of an existing dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: CPU count)")
    p.add_argument(
        "--score", type=float, default=None,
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
    from leafkit import batch
    from leafkit.cli import print_json
    from leafkit.errors import InvalidParameter

    if args.workers is not None and args.workers < 1:
        raise InvalidParameter(f"--workers must be >= 1, got {args.workers}")
    frames = batch.discover_frames(args.inputs, split=args.split)
    if args.frame_func:
        func = _load_func(args.frame_func)
        config = {"function": args.frame_func}
    else:
        func = batch.FusionStep(boxes=args.boxes, score_threshold=args.score)
        config = None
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
    if args.json:
        print_json(summary.to_dict())
        return 0
    print(
        f"{summary.frames_total} frames: {summary.frames_processed} processed, {summary.frames_skipped} already "
        f"in {summary.out}, {summary.frames_failed} failed; {summary.rows_written} rows in {summary.seconds:.1f} s "
        f"on {summary.workers} worker(s)"
    )
    for f in summary.failed[:10]:
        print(f"  failed: {f}")
    return 0
