"""The synthetic VLP-16-like scanner against analytic geometry."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit import lidar
from leafkit.errors import CalibrationError, InvalidParameter


def test_vlp16_geometry():
    s = lidar.VLP16()
    el = s.elevations_deg()
    assert len(el) == 16 and el[0] == -15 and el[-1] == 15
    np.testing.assert_allclose(np.diff(el), 2.0)
    d = s.directions()
    assert d.shape == (16, 1800, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    np.testing.assert_allclose(np.degrees(np.arcsin(d[:, 0, 2])), el)
    with pytest.raises(InvalidParameter, match="azimuth_res_deg"):
        lidar.VLP16(azimuth_res_deg=0)
    with pytest.raises(InvalidParameter, match="n_rings"):
        lidar.VLP16(n_rings=0)


def _wall(x=5.0):
    V = np.array([[x, -20, -20], [x, 20, -20], [x, 20, 20], [x, -20, 20]], float)
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def test_scan_of_a_wall_matches_analytic_ranges():
    V, F = _wall(5.0)
    s = lidar.VLP16(range_noise_m=0.0).with_sector(-30, 30)
    scan = lidar.scan_mesh(V, F, s)
    assert len(scan) == 16 * 300
    np.testing.assert_allclose(scan.points[:, 0], 5.0, atol=1e-5)
    # range along each ray: x / (cos(el) cos(az))
    el = np.radians(s.elevations_deg()[scan.ring])
    az = np.radians(scan.azimuth_deg)
    np.testing.assert_allclose(scan.range_m, 5.0 / (np.cos(el) * np.cos(az)), rtol=1e-5)


def test_range_noise_and_seed():
    V, F = _wall(4.0)
    s = lidar.VLP16(range_noise_m=0.025).with_sector(-20, 20)
    a = lidar.scan_mesh(V, F, s, rng=1)
    b = lidar.scan_mesh(V, F, s, rng=1)
    np.testing.assert_array_equal(a.points, b.points)
    clean = lidar.scan_mesh(V, F, lidar.VLP16(range_noise_m=0.0).with_sector(-20, 20))
    noise = a.range_m - clean.range_m
    assert np.std(noise) == pytest.approx(0.025, rel=0.1) and abs(noise.mean()) < 0.003


def test_pose_of_the_lidar_in_the_mesh_frame():
    V, F = _wall(5.0)
    T = np.eye(4)
    T[0, 3] = 1.0  # LiDAR 1 m closer to the wall
    scan = lidar.scan_mesh(V, F, lidar.VLP16(range_noise_m=0).with_sector(-5, 5), T_lidar_to_mesh=T)
    np.testing.assert_allclose(scan.points[:, 0], 4.0, atol=1e-5)


def test_select_board_points_drops_the_background():
    rng = np.random.default_rng(0)
    board = np.column_stack([np.full(400, 3.0), rng.uniform(-0.4, 0.4, 400), rng.uniform(-0.3, 0.3, 400)])
    floor = np.column_stack([rng.uniform(2, 4, 300), rng.uniform(-2, 2, 300), np.full(300, -0.5)])
    sel = lidar.select_board_points(np.concatenate([board, floor]), center=[3.0, 0.0, 0.0], radius=0.8)
    # the board, plus at most the few floor points that lie on the board's plane (their intersection)
    assert len(sel) >= 390 and np.all(np.abs(sel[:, 0] - 3.0) < 0.011)
    assert np.sum(sel[:, 2] == -0.5) <= 5
    with pytest.raises(CalibrationError, match="points within"):
        lidar.select_board_points(floor, center=[10.0, 0, 0], radius=0.5)


def test_corn_row_standin_is_sparse_for_a_vlp16_next_to_a_depth_camera():
    from leafkit import calib_io
    from leafkit.camera import make_transform

    V, F, label = lidar.corn_row_standin(rng=0)
    n_leaves = int(label.max())
    assert n_leaves == 7 * 6
    # camera 0.5 m above ground looking across the row (camera z = world y), LiDAR mounted beside it
    T_cam_to_world = make_transform(np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]), [0, 0, 0.5])
    T_lidar_to_world = T_cam_to_world @ lidar.default_T_lidar_to_camera()
    scan = lidar.scan_mesh(V, F, lidar.VLP16().with_sector(-60, 60), T_lidar_to_mesh=T_lidar_to_world, rng=0)
    depth, face = lidar.cast_camera(calib_io.assumed_d435i_depth(), V, F, T_cam_to_world, stride=2)
    assert depth.shape == (240, 320) and np.all(depth[face >= 0] > 0)
    leaves = np.arange(1, n_leaves + 1)
    n_lidar = lidar.samples_per_label(scan.face, label, leaves)
    n_cam = lidar.samples_per_label(face, label, leaves) * 4  # stride 2 -> full resolution
    seen = n_cam > 0
    # the LiDAR misses many leaves the camera sees (its +-15 deg band) ...
    assert (n_lidar[seen] == 0).sum() >= seen.sum() / 4
    # ... and gets more than 10x fewer samples on the leaves it does see
    hit = seen & (n_lidar > 0)
    assert np.median(n_cam[hit] / n_lidar[hit]) > 10


def test_project_scan_matches_cv2():
    import cv2

    from leafkit import calib_io

    cam = calib_io.thesis_p2_d2()
    T = lidar.default_T_lidar_to_camera()
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(1, 5, 200), rng.uniform(-1, 1, 200), rng.uniform(-0.5, 0.5, 200)])
    uv, ok, z = lidar.project_scan(P, cam, T)
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    ref, _ = cv2.projectPoints(P.reshape(-1, 1, 3), rvec, T[:3, 3], cam.K, cam.dist)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)
    assert np.all(z > 0) and ok.any() and not ok.all()
