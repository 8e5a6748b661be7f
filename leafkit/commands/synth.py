"""``leafkit synth``: render a synthetic corn-row RGB-D dataset (always labelled synthetic)."""

from __future__ import annotations

from leafkit.commands._args import nonneg_int, positive_int, seed


def register(sub) -> None:
    p = sub.add_parser(
        "synth",
        help="render a synthetic corn-row RGB-D dataset (images, depth, YOLO labels, truth)",
        description="Render N synthetic corn-row frames into OUT in the leafkit dataset layout "
        "(images/, depth/, labels/, truth/, data.yaml). The thesis-sized set is --n 1100 --split 1000/100. "
        "An OUT that already holds the same dataset is reused; one that holds another synthetic dataset is "
        "regenerated (the old one is removed only once the new one is rendered); any other non-empty OUT is refused.",
    )
    p.add_argument("--n", type=positive_int, required=True, help="number of frames")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=seed, default=0, help="dataset seed, an integer >= 0 (default 0)")
    p.add_argument("--split", default=None, help="TRAIN/TEST counts, e.g. 1000/100 (default 90%%/10%%)")
    p.add_argument("--no-noise", action="store_true", help="exact depth (no D435i error model)")
    p.add_argument("--rig", default=None, help="camera rig YAML (default: the thesis's D435i)")
    p.add_argument("--workers", type=nonneg_int, default=0, help="processes (default 0 = CPU cores + 1, at most 4; one for fewer than 8 frames)")
    p.add_argument("--force", action="store_true", help="regenerate even if OUT holds a matching dataset")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


def run(args) -> int:
    import time
    from pathlib import Path

    from leafkit.cli import print_json
    from leafkit.io.dataset import dataset_summary
    from leafkit.synth.dataset import ensure_dataset

    # --n, --seed and --workers are checked by their argparse types; ensure_dataset checks the rest
    # (split, the output folder) before it changes anything on disk
    rig = None
    if args.rig:
        from leafkit.camera import CameraRig

        rig = CameraRig.from_file(args.rig)
    out = Path(args.out)
    t0 = time.perf_counter()
    ensure_dataset(
        out,
        n=args.n,
        seed=args.seed,
        split=args.split,
        noise=not args.no_noise,
        rig=rig,
        progress=True,
        workers=args.workers,
        force=args.force,  # not by deleting the manifest first: without it the folder would be refused
    )
    summary = {
        "out": str(out),
        "synthetic": True,
        "seconds": round(time.perf_counter() - t0, 2),
        **dataset_summary(out),
    }
    if args.json:
        print_json(summary)
    else:
        tr, te = summary["train"], summary["test"]
        print(
            f"synthetic dataset in {out}: train {tr['frames']} frames ({tr['boxes']} target boxes), "
            f"test {te['frames']} frames ({te['boxes']} target boxes), {summary['seconds']} s"
        )
    return 0
