"""Time leafkit.camera against OpenCV / open3d on the same inputs, in one run; prints JSON.

* project: ``CameraModel.project`` vs ``cv2.projectPoints`` (P2/D2, 1M points);
* unproject: ``CameraModel.rays`` vs ``cv2.undistortPoints`` (all 640x480 pixels; ours also runs Newton steps);
* depth_to_points: ``CameraModel.depth_to_points`` (cached rays) vs
  ``open3d.geometry.PointCloud.create_from_depth_image`` (640x480, no distortion).

Ratios are ours / baseline of the medians (below 1 = ours faster).  After one untimed call of
each (caches, imports) the two sides alternate call by call, so that load from other programs on a
shared machine falls on both; each entry also gives the fastest and slowest call (``*_range_s``).
Threads are the libraries' defaults (open3d's depth conversion may use every core).

    .venv/bin/python benchmarks/bench_camera.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def median_times(ours, base, repeat: int) -> tuple[list[float], list[float]]:
    """Seconds of ``repeat`` calls of each, alternating (``base`` first on odd rounds), after one warm-up each."""
    ours()  # warm-up (caches, imports)
    base()
    ts: tuple[list[float], list[float]] = ([], [])
    for r in range(repeat):
        order = ((0, ours), (1, base)) if r % 2 == 0 else ((1, base), (0, ours))
        for k, fn in order:
            t = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t)
    return ts


def entry(ours, base, repeat: int, base_name: str) -> dict:
    """``{"leafkit_s", base_name, "ratio"}`` of the medians, plus each side's (min, max)."""
    a, b = median_times(ours, base, repeat)
    ma, mb = float(np.median(a)), float(np.median(b))
    return {"leafkit_s": ma, base_name: mb, "ratio": ma / mb,
            "leafkit_range_s": [min(a), max(a)], base_name.replace("_s", "_range_s"): [min(b), max(b)]}


def main(argv=None) -> None:
    import cv2
    import open3d as o3d

    from leafkit import calib_io
    from leafkit.camera import CameraModel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="JSON output (the only output: accepted so that every benchmark takes the same flags, as make bench passes it)")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    cam = calib_io.thesis_p2_d2()
    rng = np.random.default_rng(0)
    z = rng.uniform(0.3, 5.0, 1_000_000)
    X = np.column_stack([rng.uniform(-0.5, 0.5, (len(z), 2)) * z[:, None], z])
    Xc = X.reshape(-1, 1, 3)
    res = {}
    res["project_1M"] = entry(lambda: cam.project(X),
                              lambda: cv2.projectPoints(Xc, np.zeros(3), np.zeros(3), cam.K, cam.dist),
                              args.repeat, "cv2.projectPoints_s")

    uv = cam.pixel_grid(1).reshape(-1, 2).astype(float)
    uvc = uv.reshape(-1, 1, 2)
    res["undistort_640x480"] = entry(lambda: cam.rays(uv), lambda: cv2.undistortPoints(uvc, cam.K, cam.dist),
                                     args.repeat, "cv2.undistortPoints_s")

    depth_cam = CameraModel(np.array([[385.0, 0, 320], [0, 385.0, 240], [0, 0, 1]]), None, (640, 480))
    depth = rng.uniform(0.3, 3.0, (480, 640)).astype(np.float32)
    intr = o3d.camera.PinholeCameraIntrinsic(640, 480, 385.0, 385.0, 320.0, 240.0)
    img = o3d.geometry.Image(depth)
    res["depth_to_points_640x480"] = entry(
        lambda: depth_cam.depth_to_points(depth),
        lambda: o3d.geometry.PointCloud.create_from_depth_image(img, intr, depth_scale=1.0, depth_trunc=10.0),
        args.repeat, "open3d_s",
    )
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
