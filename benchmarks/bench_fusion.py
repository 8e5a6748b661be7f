"""Time fusion per 640x480 frame with 3 target boxes against a library baseline, in one run.

The frame (SYNTHETIC, analytic, made here so that every run times the same
work): the thesis's D435i rig looks at three folded leaf-like sheets at
0.40-0.55 m, each filling a box with ~15k depth points, in front of a
background plane at 1.6 m (beyond ``max_depth``, so it is dropped as the
thesis drops far points).  Depth noise follows the D435i model
rms = z^2 * 0.08 / (f * 0.05 m), and the depth is rounded to millimetres.

* ``ms_per_frame``: :func:`leafkit.fusion.fuse`, wall clock (median of
  ``--repeats``); ``cpu_ms_per_frame`` is this process's CPU time for the same
  call, which tells the work apart from waiting on a loaded machine (the load
  average is printed too); ``ms_per_frame_one_thread_per_box`` is
  ``fuse(..., workers=None)`` (boxes in parallel threads, up to the CPU count).
* ``baseline_ms_per_frame``: the same steps composed from libraries: the same
  points in boxes, open3d ``cluster_dbscan`` on each box (``fuse``'s eps,
  MinPts and depth stretch, as in every DBSCAN below), the same cluster
  choice, open3d ``estimate_normals`` (radius 8 mm, max 30 neighbours) oriented
  to the camera, scikit-learn ``GaussianMixture`` with k by BIC from 1 to
  ``fuse``'s ``max_components`` fitted on at most ``fit_samples`` of the angles
  (the subsample ``fuse`` fits on), classification of every point, open3d
  ``cluster_dbscan`` per component and the mean of the biggest cluster.  open3d and the BLAS run with their default threads
  (every core), ``fuse`` on one.  After one untimed call of each, ``fuse``,
  ``fuse(workers=None)`` and the baseline run interleaved, in rounds whose order
  is reversed every other round, so that load from other programs on a shared
  machine falls on all three; ``*_range`` keys give the fastest and slowest call.
  ``cpu_speedup_vs_baseline`` is the same ratio in CPU time (the baseline's threads
  on every core summed), which other programs on the machine move less than wall time.
* ``dbscan_growth_1e5_to_1e6``: time of :func:`leafkit.fusion.dbscan` on 1e6
  points over 1e5 points at the same density (points on a plane, 1.5 mm
  apart, eps 4 mm; the two sizes interleaved, medians of 5 and 3): 10 means linear.

Usage: ``python benchmarks/bench_fusion.py --json [--repeats 15] [--baseline-repeats 3]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def _fold_normal(theta_deg):
    t = np.radians(theta_deg)
    return np.array([0.0, np.cos(t), -np.sin(t)])


def make_frame(seed: int = 0, noise: bool = True):
    """(depth uint16 mm, boxes (3, 4), rig, truth angles per box)."""
    from leafkit.camera import CameraRig

    rig = CameraRig.thesis_d435i()
    cam = rig.depth
    T = np.asarray(rig.T_depth_to_color)
    R, t = T[:3, :3], T[:3, 3]
    rays_c = cam.rays(cam.pixel_grid(1).reshape(-1, 2).astype(float)) @ R.T
    depth = np.full(rays_c.shape[0], 1.6)  # background plane z_depth = 1.6 m
    sheets = [  # centre (colour frame), angles of the two parts, half sizes (m)
        ((-0.19, -0.10, 0.45), (35.0, 70.0), (0.075, 0.07)),
        ((0.17, -0.09, 0.45), (110.0, 145.0), (0.08, 0.07)),
        ((0.0, 0.11, 0.42), (45.0, 80.0), (0.08, 0.06)),
    ]
    boxes, truth = [], []
    for c, angles, half in sheets:
        c = np.asarray(c)
        hit_any = np.zeros(len(depth), bool)
        for a, sign in zip(angles, (1.0, -1.0), strict=True):
            n = _fold_normal(a)
            d = np.cross(n, [1.0, 0.0, 0.0])
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = ((c - t) @ n) / (rays_c @ n)
            hit = t + lam[:, None] * rays_c
            s = (hit - c)[:, 0]
            tt = sign * ((hit - c) @ d)
            ok = (lam > 0) & (np.abs(s) <= half[0]) & (tt >= 0) & (tt <= half[1]) & (lam < depth)
            depth = np.where(ok, lam, depth)
            hit_any |= ok
        pts = t + depth[hit_any, None] * rays_c[hit_any]
        uv = rig.color.project(pts)
        boxes.append([uv[:, 0].min() - 2, uv[:, 1].min() - 2, uv[:, 0].max() + 3, uv[:, 1].max() + 3])
        truth.append(angles)
    depth = depth.reshape(cam.height, cam.width)
    if noise:
        rng = np.random.default_rng(seed)
        depth = depth + rng.normal(0, 1, depth.shape) * depth**2 * 0.08 / (cam.fx * 0.05)
    return np.round(depth * 1000).astype(np.uint16), np.array(boxes), rig, truth


def baseline_fuse(depth, boxes, rig, params=None):
    """The same steps composed from open3d and scikit-learn (see the module text), with ``fuse``'s
    settings (:class:`~leafkit.fusion.FusionParams` defaults unless ``params``): its DBSCAN radius
    and MinPts, its depth stretch on both DBSCANs, its max depth, cluster score and minimum size.
    Not the joining of pieces, the stalk rules or the level factor, which change nothing on this
    frame (one cluster per box) and would only add work to the baseline."""
    import open3d as o3d
    from sklearn.mixture import GaussianMixture

    from leafkit.fusion import FusionParams
    from leafkit.fusion.angles import rolling_angles
    from leafkit.fusion.points import points_in_boxes
    from leafkit.fusion.select import choose_cluster

    p = params or FusionParams()
    eps, min_samples = p.eps, p.min_samples
    ceps = p.component_eps or eps
    cmin = p.component_min_samples or min_samples
    stretch = np.array([1.0, 1.0, 1.0 / p.depth_stretch])

    def cluster(P, e, m):
        return np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P * stretch)).cluster_dbscan(e, m))

    out = []
    for bp in points_in_boxes(depth, boxes, rig, max_depth=p.max_depth):
        labels = cluster(bp.points, eps, min_samples)
        ch = choose_cluster(bp.points, labels, uv=bp.uv, box=bp.box, size_power=p.size_power,
                            distance_power=p.distance_power, coverage_power=p.coverage_power,
                            min_size=p.min_cluster_points)
        P = bp.points[labels == ch.label]
        cl = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
        cl.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.008, max_nn=30))
        cl.orient_normals_towards_camera_location(np.zeros(3))
        a = rolling_angles(np.asarray(cl.normals))[:, None]
        # fitted on as many angles as fuse fits G-means and EM on (``fit_samples``, drawn the same way),
        # then every point classified, as fuse does: a fit on all ~15k angles is several times the work
        rng = np.random.default_rng(p.random_state)
        fit = a if len(a) <= p.fit_samples else a[rng.choice(len(a), p.fit_samples, replace=False)]
        fits = [GaussianMixture(k, random_state=0).fit(fit) for k in range(1, p.max_components + 1)]
        gm = min(fits, key=lambda g: g.bic(fit))
        comp = gm.predict(a)
        grasp = []
        for j in range(gm.n_components):
            Q = P[comp == j]
            if len(Q) == 0:
                grasp.append(np.full(3, np.nan))
                continue
            lab = cluster(Q, ceps, cmin)
            good = lab[lab >= 0]
            grasp.append(Q[lab == np.argmax(np.bincount(good))].mean(0) if good.size else np.full(3, np.nan))
        out.append((gm.means_.ravel(), np.array(grasp)))
    return out


def _time_ms(fn) -> tuple[float, float]:
    """(wall, this process's CPU) milliseconds of one call of fn()."""
    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)


def time_interleaved(fns: dict, repeats: dict, warmup: bool = True) -> dict:
    """{name: [(wall ms, cpu ms), ...]}: ``repeats[name]`` calls of each ``fns[name]``, in rounds that
    run each function its share of calls, the order of the functions reversed every other round, so
    that load from other programs on a shared machine falls on all of them (one untimed call each
    first when ``warmup``)."""
    if warmup:
        for fn in fns.values():
            fn()
    rounds = max(1, min(repeats.values()))
    got: dict = {k: [] for k in fns}
    names = list(fns)
    for r in range(rounds):
        for k in names if r % 2 == 0 else names[::-1]:
            share = repeats[k] * (r + 1) // rounds - repeats[k] * r // rounds
            got[k] += [_time_ms(fns[k]) for _ in range(share)]
    return got


def _med(ts, i=0) -> float:
    return float(np.median([t[i] for t in ts]))


def _range(ts, i=0) -> list[float]:
    return [round(min(t[i] for t in ts), 2), round(max(t[i] for t in ts), 2)]


def _plane(n, rng, spacing=0.0015):
    side = np.sqrt(n) * spacing
    xy = rng.uniform(0, side, (n, 2))
    return np.c_[xy, 0.5 + 0.002 * rng.standard_normal(n)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--baseline-repeats", type=int, default=3)
    args = ap.parse_args(argv)

    from leafkit.fusion import FusionParams, dbscan, fuse

    depth, boxes, rig, truth = make_frame()
    est = fuse(depth, boxes, rig)  # warm-up (numba compiles or loads its cache)
    points_per_box = [int(e.intermediate["box_points"].shape[0]) for e in est]
    # fuse (one thread), fuse with a thread per box and the baseline, interleaved
    t = time_interleaved(
        {"fuse": lambda: fuse(depth, boxes, rig), "threads": lambda: fuse(depth, boxes, rig, workers=None),
         "baseline": lambda: baseline_fuse(depth, boxes, rig)},
        {"fuse": args.repeats, "threads": args.repeats, "baseline": args.baseline_repeats},
    )
    ms, cpu_ms, ms_threads, base = _med(t["fuse"]), _med(t["fuse"], 1), _med(t["threads"]), _med(t["baseline"])

    rng = np.random.default_rng(0)
    small, large = _plane(100_000, rng), _plane(1_000_000, rng)
    td = time_interleaved({"small": lambda: dbscan(small, 0.004, 10), "large": lambda: dbscan(large, 0.004, 10)},
                          {"small": 5, "large": 3})
    t_small, t_large = _med(td["small"]), _med(td["large"])

    errors = []
    for e, ang in zip(est, truth, strict=True):
        errors += [float(np.min(np.abs(e.angles_deg - a))) for a in ang]
    result = {
        "synthetic": True,
        "frame": "640x480 D435i depth, 3 target boxes (analytic folded sheets, D435i noise)",
        "points_per_box": points_per_box,
        "repeats": args.repeats,
        "baseline_repeats": args.baseline_repeats,
        "ms_per_frame": round(ms, 2),
        "ms_per_frame_range": _range(t["fuse"]),
        "cpu_ms_per_frame": round(cpu_ms, 2),
        "ms_per_frame_one_thread_per_box": round(ms_threads, 2),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "baseline_ms_per_frame": round(base, 1),
        "baseline_ms_per_frame_range": _range(t["baseline"]),
        # open3d's OpenMP threads: the baseline's CPU time can exceed its wall time (fuse uses one core)
        "baseline_cpu_ms_per_frame": round(_med(t["baseline"], 1), 1),
        "baseline": f"open3d cluster_dbscan + estimate_normals, sklearn GaussianMixture (k by BIC 1..{FusionParams().max_components}), "
                    "fuse's DBSCAN settings; open3d's and the BLAS's default threads",
        "speedup_vs_baseline": round(base / ms, 1),
        # the same ratio in CPU time: the baseline's threads on every core and fuse's one thread each
        # counted for the work they do, so it holds better than the wall ratio on a loaded machine
        "cpu_speedup_vs_baseline": round(_med(t["baseline"], 1) / cpu_ms, 1),
        "dbscan_ms_1e5": round(t_small, 1),
        "dbscan_ms_1e6": round(t_large, 1),
        "dbscan_growth_1e5_to_1e6": round(t_large / t_small, 2),
        "angle_errors_deg": [round(x, 3) for x in errors],
        "goals": {"ms_per_frame": 33.0, "speedup_vs_baseline": 10.0, "dbscan_growth_1e5_to_1e6": 12.0},
    }
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
