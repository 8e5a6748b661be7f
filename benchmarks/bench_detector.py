"""Inference time per 640 x 480 frame: the quick detector beside the full YOLOv3, on 2 CPU threads.

    .venv/bin/python benchmarks/bench_detector.py --json [--weights reports/detection/model.pt]

Times the whole of :meth:`leafkit.detect.infer.Detector.predict` (letterbox, network,
decoding, NMS) on one 640 x 480 RGB frame, median of ``--repeat`` runs after warm-up, the
quick model and the YOLOv3 baseline alternating (one YOLOv3 call after every third quick call,
so that load from other programs on a shared machine falls on both); ``*_range_ms`` give the
fastest and slowest call.  ``--threads`` holds every thread pool the call uses, set before any
model is built: torch's (``torch.set_num_threads``), OpenCV's (the letterbox resize,
``cv2.setNumThreads``), numba's (the depth cues) and the BLAS's (threadpoolctl).
The quick model is the ``quick`` training configuration's network (trained weights when
``--weights`` is given; the time does not depend on the weight values); the baseline is
the full YOLOv3 (Darknet-53, three scales) at the same input size, and also at the
thesis's 736 px.  Goal: quick model <= 40 ms per frame.  The machine may be shared:
the load average is printed beside the times.

The ``quick`` configuration's network takes depth cues too (``input="rgbhv"``: horizontality and
facing, :mod:`leafkit.detect.cue`): its timed call is ``predict(rgb, depth=depth)``, the cues
computed from the frame's depth image inside it, and the baseline networks take the same input.  The
frame is a synthetic one (``leafkit.synth.render_frame(0)``, exact depth); ``cue_ms`` is the
cues alone (median), so ``quick_ms - cue_ms`` is the network's share.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time


def _time_ms(det, frame) -> float:
    t0 = time.perf_counter()
    _call(det, frame)
    return (time.perf_counter() - t0) * 1000


def _call(det, frame):
    """``frame``: (rgb, depth); the depth is read by a detector with depth cues only."""
    rgb, depth = frame
    return det.predict(rgb, depth=depth if det.input != "rgb" else None)


def _median_ms(det, frame, repeat: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        _call(det, frame)
    return statistics.median(_time_ms(det, frame) for _ in range(repeat))


def _interleaved_ms(quick, full, frame, repeat: int, full_repeat: int, warmup: int = 2) -> tuple[list[float], list[float]]:
    """Milliseconds of ``repeat`` quick calls and ``full_repeat`` baseline calls, interleaved, after warm-up."""
    for _ in range(warmup):
        _call(quick, frame)
        _call(full, frame)
    tq: list[float] = []
    tf: list[float] = []
    every = max(1, repeat // full_repeat)
    while len(tq) < repeat or len(tf) < full_repeat:
        if len(tq) < repeat:
            tq.append(_time_ms(quick, frame))
        if len(tf) < full_repeat and (len(tq) % every == 0 or len(tq) >= repeat):
            tf.append(_time_ms(full, frame))
    return tq, tf


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="trained quick model (default: the quick network, freshly initialised)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--no-thesis-size", action="store_true", help="skip YOLOv3 at 736 px (slow on a CPU)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import cv2
    import numba
    import torch
    from threadpoolctl import threadpool_limits

    from leafkit.detect.data import INPUTS
    from leafkit.detect.infer import Detector
    from leafkit.detect.model import build_model, count_parameters
    from leafkit.detect.train import get_config
    from leafkit.errors import LeafkitError

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    threadpool_limits(args.threads)  # kept for the whole run (the BLAS under numpy)
    torch.manual_seed(0)
    from leafkit.synth import render_frame

    rendered = render_frame(0, noise=False)
    frame = (rendered.rgb, rendered.depth_mm)
    quick = get_config("quick")
    arch, width, depth = quick.arch, quick.width, quick.depth
    if args.weights:
        try:
            q = Detector.load(args.weights, device="cpu")
        except LeafkitError as exc:
            print(f"bench_detector: {exc} (train the quick model first: notebook 04 or `leafkit train --config quick --data DIR --out RUN`, "
                  "or leave out --weights to time the freshly initialised quick network)", file=sys.stderr)
            return 2
        saved = torch.load(args.weights, map_location="cpu", weights_only=True).get("config") or {}
        # what the file holds, not quick's
        arch, width, depth = saved.get("arch", "?"), saved.get("width", "?"), saved.get("depth", "?")
    else:
        q = Detector(build_model(quick.arch, 1, None, quick.width, quick.depth, quick.img_size,
                                 channels=INPUTS[quick.input]), quick.img_size, device="cpu")
    size = q.img_size  # the baseline runs at the same input size, on the same input
    channels = q.model.in_channels
    full = Detector(build_model("yolov3", 1, None, 1.0, 1.0, size, channels=channels), size, device="cpu")
    res = {
        "benchmark": "detector inference per 640x480 frame (letterbox + network + NMS), median",
        "threads": args.threads,
        "repeat": args.repeat,
        "load_average_1min": os.getloadavg()[0],
        "quick": {"arch": arch, "width": width, "depth": depth, "img_size": size, "input": q.input,
                  "parameters": count_parameters(q.model), "weights": args.weights or "initialised"},
        "baseline": {"arch": "yolov3", "width": 1.0, "img_size": size, "parameters": count_parameters(full.model)},
    }
    with torch.inference_mode():
        tq, tf = _interleaved_ms(q, full, frame, args.repeat, max(3, args.repeat // 3))
        res["quick_ms"] = statistics.median(tq)
        res["yolov3_ms"] = statistics.median(tf)
        res["quick_range_ms"] = [min(tq), max(tq)]
        res["yolov3_range_ms"] = [min(tf), max(tf)]
        res["yolov3_repeat"] = len(tf)
        # NMS work grows with the boxes that pass conf_threshold: a freshly initialised network passes none
        res["quick_boxes_on_frame"] = int(len(_call(q, frame)[0]))
        if q.input != "rgb":
            def cue_ms() -> float:
                t0 = time.perf_counter()
                q.cue(frame[1])
                return (time.perf_counter() - t0) * 1000

            cue_ms()
            res["cue_ms"] = statistics.median(cue_ms() for _ in range(args.repeat))
        if not args.no_thesis_size:
            thesis = Detector(build_model("yolov3", 1, None, 1.0, 1.0, 736, channels=channels), 736, device="cpu")
            res["yolov3_736_ms"] = _median_ms(thesis, frame, 3, warmup=1)
    res["speedup_vs_yolov3"] = res["yolov3_ms"] / res["quick_ms"]
    res["goal_ms"] = 40.0
    res["meets_goal"] = res["quick_ms"] <= 40.0
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        cue = f" (the depth cues {res['cue_ms']:.1f} ms of it)" if "cue_ms" in res else ""
        print(f"quick {res['quick_ms']:.1f} ms{cue}, YOLOv3 at {size} px {res['yolov3_ms']:.1f} ms "
              f"(x{res['speedup_vs_yolov3']:.1f}), goal <= 40 ms: {'met' if res['meets_goal'] else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
