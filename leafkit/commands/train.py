"""``leafkit train``: train the leaf detector on a YOLO-layout dataset."""

from __future__ import annotations

from leafkit.commands._args import _ranged, img_size, positive_int, seed, setting
from leafkit.detect.data import INPUTS


def _max_threads() -> int:
    from leafkit.detect.train import max_threads  # lazily: torch is heavy

    return max_threads()


def _train_config():
    from leafkit.detect.train import TrainConfig  # lazily: torch is heavy

    return TrainConfig


#: the options with a flag of their own (and the configuration's name) are not --set
_FLAGS = ("epochs", "img_size", "batch_size", "seed", "threads", "device", "amp", "input")

threads = _ranged(int, lambda v: 1 <= v <= _max_threads(), "an integer from 1 to 4x the CPUs",
                  "CPU threads for training: 1 to 4x the CPUs.")


def register(sub) -> None:
    p = sub.add_parser("train", help="train the leaf detector (YOLOv3 family) on a YOLO-layout dataset")
    p.add_argument("--data", required=True, help="dataset folder (DIR/images/train, DIR/labels/train, ...)")
    p.add_argument("--config", help="named configuration: quick (CPU minutes; the default), thesis (Table 3.1, GPU), "
                   "thesis-multistep, smoke; with --resume and no --config, the run's own settings")
    p.add_argument("--out", required=True, help="run folder for model.pt, last.pt, curves.csv, metrics.json")
    p.add_argument("--epochs", type=positive_int, help="override the number of epochs")
    p.add_argument("--img-size", type=img_size, help="override the network input size: S for a square or WIDTHxHEIGHT (e.g. 384x288 for 4:3 "
                   "images, no padding rows); each a multiple of 32, 64..2048")
    p.add_argument("--batch-size", type=positive_int, help="override the batch size")
    p.add_argument("--seed", type=seed, help="override the seed")
    p.add_argument("--threads", type=threads, help="override the CPU threads (1 is faster when other jobs share the cores; "
                   "at most 4x the CPUs)")
    p.add_argument("--input", choices=tuple(INPUTS),
                   help="network input: rgb (colour), rgbh (colour and the horizontality of the surface from the "
                        "frame's depth image, DIR/depth/SPLIT/NAME.png) or rgbhv (colour, horizontality and facing: "
                        "the cosine of the view angle); default the configuration's")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   type=setting(_train_config, {"name": "--config", **{k: "--" + k.replace("_", "-") for k in _FLAGS}}),
                   help="any other TrainConfig setting (repeatable), e.g. --set neighbour_cells=true --set scale_xy=2 "
                        "--set box_loss=giou; none for an optional one (--set ema_decay=none); docs/detection.md")
    p.add_argument("--device", help="torch device (default: the GPU when present, else the CPU)")
    p.add_argument("--amp", choices=("off", "bf16", "auto"),
                   help="bfloat16 autocast of the forward pass (auto: where the hardware has it; quick's default)")
    p.add_argument("--resume", action="store_true", help="continue from RUN/last.pt (to its own number of epochs "
                   "unless --epochs is given)")
    p.add_argument("--force", action="store_true", help="start a new run in RUN even if it holds a trained model "
                   "(its model.pt, last.pt, curves.csv and metrics.json are removed once the data has been read)")
    p.add_argument("--json", action="store_true", help="print the final metrics as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys

    from leafkit.detect.train import get_config, train

    overrides = dict(args.set)
    for key in _FLAGS:
        value = getattr(args, key)
        if value is not None:
            overrides[key] = value
    from pathlib import Path

    from leafkit.errors import OutputError

    held = [n for n in ("model.pt", "last.pt") if (Path(args.out) / n).is_file()]
    if args.resume and args.force:
        raise OutputError("--resume continues the run in --out and --force starts it over: give one of them")
    if held and not (args.resume or args.force):
        raise OutputError(f"--out {args.out} holds a trained run ({', '.join(held)}): --resume continues it, "
                          "--force starts over in it, or name another folder")
    if args.resume and held == ["model.pt"] and not args.force:
        # training would start a new run and replace the finished model.pt that --force protects
        raise OutputError(f"--out {args.out} holds model.pt but no last.pt to resume from: --force starts a new "
                          "run in it, or name another folder")
    saved_cfg = None
    if args.resume and "last.pt" in held:
        from leafkit.detect.infer import load_checkpoint

        saved_cfg = load_checkpoint(Path(args.out) / "last.pt").get("config") or None
    if saved_cfg and args.epochs is None:
        # continue the run to its own length, not to the named configuration's default
        saved = saved_cfg.get("epochs")
        if isinstance(saved, int) and not isinstance(saved, bool) and saved >= 1:
            overrides["epochs"] = saved
    if saved_cfg and args.config is None:
        # continue the run with the settings it was trained with, also when the named configuration
        # has changed since (quick was YOLOv3-tiny with input rgbh before the facing cue)
        # the run's own device where this machine has it (the same weights as an unbroken run); else what
        # this machine has: a run begun on cuda:1 resumes on a laptop (train() says the device moved)
        from leafkit.detect.infer import resolve_device
        from leafkit.detect.train import TrainConfig
        from leafkit.errors import LeafkitError

        try:
            resolve_device(saved_cfg.get("device", "auto"))
            here = {}
        except LeafkitError:
            here = {"device": "auto"}
        cfg = TrainConfig.from_dict({**saved_cfg, **here, **overrides})
    else:
        cfg = get_config(args.config or "quick", **overrides)
    # starting over: the old run's files go before the first epoch (not at the end, so that an interrupted
    # new run leaves no old model.pt beside its last.pt), but only once the data has been read, so that a
    # mistyped --data does not cost the trained model
    start_over = bool(held) and args.force and not args.resume
    result = train(args.data, cfg, args.out, resume=args.resume, progress=True,
                   log=lambda msg: print(msg, file=sys.stderr), start_over=start_over)
    if args.json:
        from leafkit.cli import print_json

        print_json({**result.metrics, "model": str(result.model_path), "curves": str(result.curves_path)})
    else:
        m = result.metrics
        print(f"AP@0.5 {m['ap50']:.3f}  precision {m['precision']:.3f}  recall {m['recall']:.3f}  "
              f"on {m['n_images']} test images; {result.seconds:.0f} s; model {result.model_path}")
    return 0
