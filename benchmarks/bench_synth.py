"""Benchmark: synthetic RGB-D frames per second, and the thesis-sized dataset.

Prints one JSON object:

* ``frame_s_1thread`` / ``frame_s_all_threads``: median seconds to render one
  640x480 RGB-D frame with truth (``render_frame``), ray caster on one thread
  (and OpenCV and the BLAS held to one thread too, so that nothing runs on a second
  core) and on all threads; the two settings render the same scenes, alternating
  frame by frame; ``frames_per_s_1thread`` is the goal ">= 2 frames/s on one core";
  ``frame_s_*_range`` give the fastest and slowest frame, ``frame_cpu_s_1thread`` this
  process's CPU seconds per one-thread frame (median: the work, without the waiting for a
  core on a loaded machine);
* ``write_frame_s``: mean seconds per frame of ``ensure_dataset`` (render +
  four files), one process, over ``--frames`` frames written at once;
* the ray-casting baseline measured in the same run: a first-hit Moller-Trumbore
  ray/triangle test in plain numpy (no acceleration structure: what one writes
  without a ray-casting library) on a sample of the same frame's colour rays,
  against open3d's ``RaycastingScene`` (its BVH built by an untimed first cast;
  the two alternate, medians of 3); ``raycast_speedup`` is the ratio of
  rays per second, and ``raycast_agreement`` the share of sampled rays on which
  both hit the same triangle (a correctness check);
* with ``--full``: ``leafkit synth --n 1100 --split 1000/100`` timed end to end
  (``full_1100_s``) against the 600 s budget.

Usage::

    .venv/bin/python benchmarks/bench_synth.py [--frames 12] [--full] [--workers 0]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _time(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _render_times(render, n: int) -> tuple[list[float], list[float], list[float]]:
    """Seconds per frame of ``render(seed, one_thread)`` on one thread and on all, the same ``n`` scenes
    for both, alternating (the one-thread frame first on even frames) so that load from other programs
    on a shared machine falls on both."""
    one: list[float] = []
    every: list[float] = []
    one_cpu: list[float] = []
    for i in range(n):
        order = ((True, one), (False, every)) if i % 2 == 0 else ((False, every), (True, one))
        for single, ts in order:
            c0 = time.process_time()
            ts.append(_time(lambda single=single, i=i: render(1000 + i, single)))
            if single:
                one_cpu.append(time.process_time() - c0)
    return one, every, one_cpu


def _numpy_first_hit(orig: np.ndarray, dirs: np.ndarray, V: np.ndarray, F: np.ndarray, chunk: int = 64) -> np.ndarray:
    """Brute-force Moller-Trumbore: index of the nearest triangle hit by each ray (-1 = none)."""
    v0, v1, v2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    out = np.full(len(dirs), -1)
    for s in range(0, len(dirs), chunk):
        d = dirs[s : s + chunk][:, None, :]
        p = np.cross(d, e2[None])
        det = np.einsum("ij,rij->ri", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = orig[s : s + chunk][:, None, :] - v0[None]
        u = np.einsum("rij,rij->ri", tv, p) * inv
        q = np.cross(tv, e1[None])
        v = np.einsum("rij,rij->ri", d, q) * inv
        t = np.einsum("ij,rij->ri", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        t = np.where(hit, t, np.inf)
        k = np.argmin(t, axis=1)
        out[s : s + chunk] = np.where(np.isfinite(t[np.arange(len(k)), k]), k, -1)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="JSON output (the only output: accepted so that every benchmark takes the same flags, as make bench passes it)")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--rays", type=int, default=1500, help="rays for the numpy baseline")
    ap.add_argument("--full", action="store_true", help="also time the 1100-frame thesis-sized dataset")
    ap.add_argument("--workers", type=int, default=0, help="processes for --full (0 = one per core)")
    args = ap.parse_args(argv)

    import open3d as o3d

    from leafkit.camera import CameraRig
    from leafkit.synth import ensure_dataset, render_frame
    from leafkit.synth.render import _ray_grid

    rig = CameraRig.thesis_d435i()
    import cv2
    from threadpoolctl import threadpool_limits

    cv_threads = cv2.getNumThreads()

    def render(seed: int, single: bool) -> None:
        if not single:
            render_frame(seed, nthreads=0)
            return
        cv2.setNumThreads(1)
        try:
            with threadpool_limits(1):
                render_frame(seed, nthreads=1)
        finally:
            cv2.setNumThreads(cv_threads)

    render(0, True)  # warm-up: imports, ray grids
    render(0, False)
    res: dict = {"synthetic": True, "image": list(rig.color.size), "frames_timed": args.frames}
    one, every, one_cpu = _render_times(render, args.frames)
    res["frame_s_1thread"] = statistics.median(one)
    # CPU time tells the work apart from waiting for a core on a loaded machine
    res["frame_cpu_s_1thread"] = statistics.median(one_cpu)
    res["frame_s_all_threads"] = statistics.median(every)
    res["frame_s_1thread_range"] = [min(one), max(one)]
    res["frame_s_all_threads_range"] = [min(every), max(every)]
    res["frames_per_s_1thread"] = 1.0 / res["frame_s_1thread"]
    res["goal_frames_per_s_1thread"] = 2.0
    res["meets_goal"] = res["frames_per_s_1thread"] >= 2.0
    res["frames_per_s_all_threads"] = 1.0 / res["frame_s_all_threads"]

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        ensure_dataset(Path(tmp) / "d", n=args.frames, seed=1, workers=1, progress=False)
        res["write_frame_s"] = (time.perf_counter() - t) / args.frames

    # ray casting: open3d (Embree BVH) vs brute-force numpy on the same scene and rays
    f = render_frame(3)
    V, F = f.scene.mesh("color")
    rays = _ray_grid(rig.color).reshape(-1, 3)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    full = np.concatenate([np.zeros_like(rays), rays], 1).astype(np.float32)
    pick = np.random.default_rng(0).choice(len(rays), args.rays, replace=False)
    rs.cast_rays(o3d.core.Tensor(full), nthreads=1)  # warm-up: open3d builds its BVH on the first cast
    got: dict = {}
    t_o3d_runs, t_np_runs = [], []

    def cast_o3d():
        got["out"] = rs.cast_rays(o3d.core.Tensor(full), nthreads=1)

    def cast_np():
        got["ref"] = _numpy_first_hit(np.zeros((len(pick), 3)), rays[pick], V, F)

    for r in range(3):  # alternating, medians of 3 (the machine may be shared)
        for fn, ts in ((cast_o3d, t_o3d_runs), (cast_np, t_np_runs))[:: 1 if r % 2 == 0 else -1]:
            ts.append(_time(fn))
    out, ref = got["out"], got["ref"]
    t_o3d, t_np = statistics.median(t_o3d_runs), statistics.median(t_np_runs)
    prim = np.where(np.isfinite(out["t_hit"].numpy()), out["primitive_ids"].numpy().astype(int), -1)
    res["raycast_baseline"] = "numpy brute-force Moller-Trumbore first hit (no BVH), one thread"
    res["rays_per_s_open3d_1thread"] = len(rays) / t_o3d
    res["rays_per_s_numpy_baseline"] = len(pick) / t_np
    res["raycast_speedup"] = res["rays_per_s_open3d_1thread"] / res["rays_per_s_numpy_baseline"]
    res["raycast_agreement"] = float(np.mean(ref == prim[pick]))
    res["triangles"] = int(len(F))

    if args.full:
        from leafkit.cli import main as cli

        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            rc = cli(["synth", "--n", "1100", "--split", "1000/100", "--out", str(Path(tmp) / "thesis"),
                      "--workers", str(args.workers)])  # fmt: skip
            res["full_1100_s"] = time.perf_counter() - t
            res["full_1100_rc"] = rc
            res["full_budget_s"] = 600.0
            res["full_ratio_to_budget"] = res["full_1100_s"] / 600.0
    json.dump({k: (round(v, 4) if isinstance(v, float) else v) for k, v in res.items()}, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
