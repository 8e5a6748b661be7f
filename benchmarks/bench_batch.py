"""Frames per second of ``leafkit.batch.run_batch`` with 1 and 2 dask worker processes.

Baseline: the same batch on a LocalCluster of 1 worker process (1 thread), measured
in the same run on the same synthetic frames.  Each setting is timed ``--repeats``
times, alternating 1 and 2 workers so that load from other programs on a shared
machine falls on both; the medians are compared.  Cluster start-up and the
first frames (imports, detector load) are excluded by a warm-up pass.

Workloads (``--work``):

* ``fusion`` (default): truth boxes + :func:`leafkit.fusion.fuse` on frames of
  ``leafkit.synth.ensure_dataset`` (SYNTHETIC DATA), i.e. ``leafkit batch --boxes truth``;
  the frames are rendered once into ``data/generated/bench_batch`` (kept: later runs reuse
  them; ``LEAFKIT_GENERATED`` moves it) unless ``--dataset`` names a set;
* ``detector``: the same with detector boxes (``--weights``, default reports/detection/model.pt);
* ``cpu``: a stand-in per-frame function (per-box PCA plane fit of the depth
  points, numpy, about the cost of fusion) for when fusion is not available.

Usage: ``python benchmarks/bench_batch.py --json [--frames 24] [--repeats 3] [--work fusion]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _warm(func, ref) -> bool:
    """Run one frame on this worker (``Client.run`` calls it on every worker), for the warm-up."""
    func(ref)
    return True


def cpu_frame(ref):
    """Stand-in per-frame work: unproject each truth box's depth and fit planes by PCA, repeatedly."""
    from leafkit import batch

    frame = batch.load_frame(ref)
    depth = frame["depth_m"].astype(float)
    rows = []
    for i, leaf in enumerate(frame["truth"]["leaves"]):
        x1, y1, x2, y2 = (int(v) for v in leaf["box"])
        v, u = np.mgrid[y1:y2, x1:x2]
        z = depth[y1:y2, x1:x2]
        pts = np.stack([(u - 320) * z / 612.0, (v - 240) * z / 611.0, z], -1).reshape(-1, 3)
        pts = pts[pts[:, 2] > 0]
        angles = []
        for _ in range(30):
            c = pts - pts.mean(0)
            w, vec = np.linalg.eigh(c.T @ c)
            n = vec[:, 0] * (-1 if vec[2, 0] > 0 else 1)
            angles.append(float(np.degrees(np.arccos(np.clip(n[1], -1, 1)))))
        rows.append(
            batch.estimate_row(ref, i, leaf["box"], {"angles_deg": [float(np.mean(angles))]}, boxes_source="truth")
        )
    return rows


def _cpu_seconds() -> float:
    """CPU seconds (user + system) this worker process has used so far."""
    import psutil

    t = psutil.Process().cpu_times()
    return t.user + t.system


def make_cpu_dataset(root: Path, n: int) -> Path:
    """Depth frames (float32 metres .npy) with 4 tilted planar 'leaves' each, and truth boxes."""
    rng = np.random.default_rng(0)
    for sub in ("depth", "truth"):
        (root / sub / "field").mkdir(parents=True, exist_ok=True)
    for k in range(n):
        v, u = np.mgrid[0:480, 0:640]
        depth = 800 + 0.3 * (u - 320) + rng.normal(0, 2, (480, 640))
        leaves = [{"box": [40 + 140 * j, 120, 180 + 140 * j, 360], "target": True, "segments": []} for j in range(4)]
        np.save(root / "depth" / "field" / f"f{k:04d}.npy", (depth / 1000.0).astype(np.float32))
        (root / "truth" / "field" / f"f{k:04d}.json").write_text(json.dumps({"synthetic": True, "leaves": leaves}))
    return root


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work", choices=("fusion", "detector", "cpu"), default="fusion")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--dataset", default=None, help="an existing synthetic dataset (default: render one)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from distributed import Client, LocalCluster

    from leafkit import batch, paths

    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        if args.work == "cpu":
            ds = make_cpu_dataset(tmp / "cpu_ds", args.frames)
            func = cpu_frame
            refs = batch.dataset_frames(ds, "field")
        else:
            if args.dataset:
                ds = Path(args.dataset)
            else:
                from leafkit import synth

                ds = paths.generated_dir() / "bench_batch"
                synth.ensure_dataset(ds, n=args.frames, seed=77, split=(0, args.frames), progress=False)
            refs = batch.dataset_frames(ds, "test")[: args.frames]
            if args.work == "detector":
                weights = args.weights or str(paths.reports_dir() / "detection" / "model.pt")
                if not Path(weights).is_file():
                    print(f"bench_batch: --work detector needs trained weights; {weights} does not exist "
                          "(run notebook 04 or `leafkit train`, or give --weights)", file=sys.stderr)
                    return 2
                func = batch.FusionStep(boxes=weights)
            else:
                func = batch.FusionStep(boxes="truth")
        load_before = os.getloadavg()[0]
        times: dict[int, list[float]] = {1: [], 2: []}
        cores: dict[int, list[float]] = {1: [], 2: []}
        clusters = {}
        clients = {}
        for n in (1, 2):
            clusters[n] = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
            )
            clients[n] = Client(clusters[n])
            # warm-up: imports, rig and detector load (and numba's compiled code) on every worker; a warm-up
            # batch alone may run all its frames on one worker, so each worker also runs one frame itself
            batch.run_batch(refs[: 2 * n], func, tmp / f"warm{n}", client=clients[n], config={"w": n}, progress=False)
            warmed = clients[n].run(_warm, func, refs[0])
            assert len(warmed) == n and all(warmed.values()), warmed
        for r in range(args.repeats):
            for n in (1, 2) if r % 2 == 0 else (2, 1):
                out = tmp / f"out{n}_{r}"
                cpu0 = sum(clients[n].run(_cpu_seconds).values())
                t0 = time.perf_counter()
                s = batch.run_batch(refs, func, out, client=clients[n], config={"w": n}, progress=False)
                times[n].append(time.perf_counter() - t0)
                cores[n].append((sum(clients[n].run(_cpu_seconds).values()) - cpu0) / times[n][-1])
                assert s.frames_processed == len(refs) and s.frames_failed == 0, s
        for n in (1, 2):
            clients[n].close()
            clusters[n].close()
        fps = {n: len(refs) / statistics.median(times[n]) for n in (1, 2)}
        same = batch.read_results(tmp / "out1_0").equals(batch.read_results(tmp / "out2_0"))
        result = {
            "benchmark": "leafkit.batch.run_batch frames per second, LocalCluster processes, 1 thread per worker",
            "work": args.work,
            "synthetic": True,
            "frames": len(refs),
            "repeats": args.repeats,
            "cpu_count": os.cpu_count(),
            "load_average_1m": [round(load_before, 2), round(os.getloadavg()[0], 2)],
            "seconds_1_worker": times[1],
            "seconds_2_workers": times[2],
            "fps_1_worker_median": fps[1],
            "fps_2_workers_median": fps[2],
            "baseline": "1 worker process",
            "speedup_2_vs_1_workers": fps[2] / fps[1],
            # CPU the workers got per second of wall time: on a shared machine this, not the engine,
            # caps the speedup (2 workers can only go 2x faster if they get 2 cores).
            "worker_cores_used_1_worker_median": statistics.median(cores[1]),
            "worker_cores_used_2_workers_median": statistics.median(cores[2]),
            "rows_identical_1_vs_2_workers": bool(same),
            "goal_speedup_2_vs_1_workers": 1.6,
            "meets_goal": fps[2] / fps[1] >= 1.6,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(
            f"{result['frames']} frames ({args.work}): 1 worker {fps[1]:.2f} fps, 2 workers {fps[2]:.2f} fps, "
            f"speedup {result['speedup_2_vs_1_workers']:.2f}x (medians of {args.repeats})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
