"""Time leafkit.camera against OpenCV / open3d on the same inputs, in one run; prints JSON.

* project: ``CameraModel.project`` vs ``cv2.projectPoints`` (P2/D2, 1M points);
* unproject: ``CameraModel.rays`` vs ``cv2.undistortPoints`` (all 640x480 pixels; ours also runs Newton steps);
* depth_to_points: ``CameraModel.depth_to_points`` (cached rays) vs
  ``open3d.geometry.PointCloud.create_from_depth_image`` (640x480, no distortion).

Ratios are ours / baseline of the medians (below 1 = ours faster).

    .venv/bin/python benchmarks/bench_camera.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def median_time(fn, repeat: int) -> float:
    fn()  # warm-up (caches, imports)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main() -> None:
    import cv2
    import open3d as o3d

    from leafkit import calib_io
    from leafkit.camera import CameraModel

    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true", help="JSON output (the only output: accepted so that every benchmark takes the same flags, as make bench passes it)")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    cam = calib_io.thesis_p2_d2()
    rng = np.random.default_rng(0)
    z = rng.uniform(0.3, 5.0, 1_000_000)
    X = np.column_stack([rng.uniform(-0.5, 0.5, (len(z), 2)) * z[:, None], z])
    Xc = X.reshape(-1, 1, 3)
    res = {}
    a = median_time(lambda: cam.project(X), args.repeat)
    b = median_time(lambda: cv2.projectPoints(Xc, np.zeros(3), np.zeros(3), cam.K, cam.dist), args.repeat)
    res["project_1M"] = {"leafkit_s": a, "cv2.projectPoints_s": b, "ratio": a / b}

    uv = cam.pixel_grid(1).reshape(-1, 2).astype(float)
    uvc = uv.reshape(-1, 1, 2)
    a = median_time(lambda: cam.rays(uv), args.repeat)
    b = median_time(lambda: cv2.undistortPoints(uvc, cam.K, cam.dist), args.repeat)
    res["undistort_640x480"] = {"leafkit_s": a, "cv2.undistortPoints_s": b, "ratio": a / b}

    depth_cam = CameraModel(np.array([[385.0, 0, 320], [0, 385.0, 240], [0, 0, 1]]), None, (640, 480))
    depth = rng.uniform(0.3, 3.0, (480, 640)).astype(np.float32)
    intr = o3d.camera.PinholeCameraIntrinsic(640, 480, 385.0, 385.0, 320.0, 240.0)
    img = o3d.geometry.Image(depth)
    a = median_time(lambda: depth_cam.depth_to_points(depth), args.repeat)
    b = median_time(
        lambda: o3d.geometry.PointCloud.create_from_depth_image(img, intr, depth_scale=1.0, depth_trunc=10.0),
        args.repeat,
    )
    res["depth_to_points_640x480"] = {"leafkit_s": a, "open3d_s": b, "ratio": a / b}
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
