"""Chessboard detection, Zhang calibration on boards rendered through the thesis's P2/D2, extrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit import calib_io, lidar
from leafkit import calibration as cal
from leafkit.camera import CameraModel, make_transform, rotation_about, transform_points
from leafkit.errors import CalibrationError, InvalidParameter

BOARD = cal.Chessboard(9, 6, 0.025)
N_BOARDS = 16


@pytest.fixture(scope="module")
def p2():
    return calib_io.thesis_p2_d2()


@pytest.fixture(scope="module")
def boards(p2):
    """16 boards rendered through P2/D2, plus two images without a board."""
    poses = cal.random_board_poses(p2, BOARD, N_BOARDS, rng=7)
    images = [cal.render_chessboard(p2, BOARD, T, rng=100 + i) for i, T in enumerate(poses)]
    blank = np.full((480, 640), 110, np.uint8)
    other = cal.render_chessboard(p2, cal.Chessboard(5, 4, 0.04), poses[0], rng=1)
    names = [f"board{i:02d}" for i in range(N_BOARDS)] + ["blank", "other_board"]
    dets = cal.detect_chessboards(images + [blank, other], BOARD, names=names, progress=False)
    return poses, images, dets


@pytest.fixture(scope="module")
def result(boards):
    return cal.calibrate_intrinsics(boards[2], BOARD, progress=False)


def test_rendered_corners_detected_at_the_true_distorted_positions(p2, boards):
    poses, _, dets = boards
    errs = []
    for T, d in zip(poses, dets[:N_BOARDS], strict=True):
        assert d.found
        truth = p2.project(transform_points(T, BOARD.object_points()))
        # OpenCV may number a board from either end
        e = min(
            np.linalg.norm(d.corners - truth, axis=1).mean(), np.linalg.norm(d.corners[::-1] - truth, axis=1).mean()
        )
        errs.append(e)
    assert np.mean(errs) < 0.1, errs
    # the distortion is in the image: the ideal pinhole positions are far off near the edges
    ideal = p2.replace(dist=np.zeros(0)).project(transform_points(poses[0], BOARD.object_points()))
    truth = p2.project(transform_points(poses[0], BOARD.object_points()))
    assert np.abs(ideal - truth).max() > 3.0


def test_intrinsics_recover_p2_d2(p2, result):
    c = result.camera
    assert len(result.views_used) == N_BOARDS >= 15
    assert abs(c.fx / p2.fx - 1) < 0.005
    assert abs(c.fy / p2.fy - 1) < 0.005
    assert abs(c.cx - p2.cx) < 2.0
    assert abs(c.cy - p2.cy) < 2.0
    assert result.rms_px < 0.3
    assert c.dist.size == 5 and c.dist[0] == pytest.approx(p2.dist[0], abs=0.05)
    # the calibrated lens distorts like the true one where the boards were (not in the far corners)
    grid = p2.pixel_grid(40).reshape(-1, 2).astype(float)
    grid = grid[(grid[:, 0] >= 60) & (grid[:, 0] <= 580) & (grid[:, 1] >= 60) & (grid[:, 1] <= 420)]
    rays = p2.rays(grid)
    assert np.abs(c.project(rays) - grid).max() < 1.0


def test_rejected_views_have_reasons(result):
    assert set(result.views_rejected) == {"blank", "other_board"}
    assert all("9x6" in why for why in result.views_rejected.values())
    s = result.summary()
    assert {"fx", "fy", "cx", "cy", "dist", "rms_px", "views_used", "views_rejected"} <= set(s)
    assert {r["view"] for r in s["views_rejected"]} == {"blank", "other_board"}


def test_per_view_errors_match_our_reprojection(result, boards):
    """Recompute each view's RMS with our own project() and the returned poses."""
    dets = {d.name: d for d in boards[2]}
    overall = []
    for name, T in result.poses.items():
        uv = result.camera.project(transform_points(T, BOARD.object_points()))
        r2 = np.sum((uv - dets[name].corners) ** 2, axis=1)
        assert np.sqrt(r2.mean()) == pytest.approx(result.per_view_rms_px[name], rel=1e-3)
        overall.append(r2)
    assert np.sqrt(np.concatenate(overall).mean()) == pytest.approx(result.rms_px, rel=1e-3)


def test_rational_model_gives_eight_coefficients(boards, p2):
    res = cal.calibrate_intrinsics(boards[2], BOARD, rational=True, progress=False)
    assert res.camera.dist.size == 8
    assert res.rms_px < 0.3
    assert abs(res.camera.fx / p2.fx - 1) < 0.02


def test_max_view_rms_rejects_a_bad_view(boards):
    dets = [
        cal.BoardDetection(d.name, None if d.corners is None else d.corners.copy(), d.image_size, d.reason)
        for d in boards[2]
    ]
    rng = np.random.default_rng(0)
    dets[3].corners += rng.normal(0, 2.0, dets[3].corners.shape)  # a blurred, badly detected view
    res = cal.calibrate_intrinsics(dets, BOARD, max_view_rms_px=0.5, progress=False)
    assert "board03" in res.views_rejected and "RMS" in res.views_rejected["board03"]
    assert "board03" not in res.views_used and res.rms_px < 0.3


def test_inconsistent_view_is_rejected_as_outlier(boards, p2):
    """A view from a rectified (undistorted) stream mixed in by mistake: found, but rejected as an outlier."""
    poses, _, dets = boards
    img = cal.render_chessboard(p2.replace(dist=np.zeros(0)), BOARD, poses[1], rng=3)
    wrong = cal.detect_chessboard(img, BOARD, name="rectified")
    assert wrong.found
    res = cal.calibrate_intrinsics(list(dets) + [wrong], BOARD, progress=False)
    assert "rectified" in res.views_rejected and "outlier" in res.views_rejected["rectified"]
    assert abs(res.camera.cx - p2.cx) < 2.0 and res.rms_px < 0.3
    # without the outlier test the one bad view drags the principal point by several pixels
    off = cal.calibrate_intrinsics(list(dets) + [wrong], BOARD, outlier_factor=None, progress=False)
    assert "rectified" in off.views_used and abs(off.camera.cx - p2.cx) > 4.0 and off.rms_px > 0.3


def test_board_not_found_anywhere(p2):
    blank = [np.full((480, 640), v, np.uint8) for v in (0, 128, 255)]
    with pytest.raises(CalibrationError, match="not found in any of the 3 views"):
        cal.calibrate_intrinsics(blank, BOARD, progress=False)
    with pytest.raises(CalibrationError, match="no calibration views"):
        cal.calibrate_intrinsics([], BOARD)


def test_too_few_views(boards):
    with pytest.raises(CalibrationError, match="too few views"):
        cal.calibrate_intrinsics(boards[2][:2], BOARD, progress=False)


def test_all_boards_parallel_is_refused(p2):
    images = []
    for i, (x, y, z, rz) in enumerate(
        [
            (-0.12, -0.08, 0.55, 0),
            (0.0, 0.0, 0.6, 10),
            (0.05, -0.05, 0.5, -20),
            (-0.1, 0.02, 0.65, 30),
            (0.02, -0.1, 0.58, 5),
        ]
    ):
        R = rotation_about("x", 20) @ rotation_about("z", rz)  # same plane normal, turned in the plane
        images.append(cal.render_chessboard(p2, BOARD, make_transform(R, [x, y, z]), rng=i))
    with pytest.raises(CalibrationError, match="parallel"):
        cal.calibrate_intrinsics(images, BOARD, progress=False)


def test_detect_accepts_colour_and_float_images(boards):
    img = boards[1][0]
    bgr = np.repeat(img[..., None], 3, axis=2)
    a = cal.detect_chessboard(bgr, BOARD)
    b = cal.detect_chessboard(img.astype(float) / 255.0, BOARD)
    assert a.found and b.found
    np.testing.assert_allclose(a.corners, b.corners, atol=0.05)
    with pytest.raises(InvalidParameter, match="image"):
        cal.detect_chessboard(np.zeros((4, 4, 2)), BOARD)


def test_renderer_is_seeded_and_validates(p2, boards):
    T = boards[0][0]
    a = cal.render_chessboard(p2, BOARD, T, rng=5)
    b = cal.render_chessboard(p2, BOARD, T, rng=5)
    c = cal.render_chessboard(p2, BOARD, T, rng=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    clean = cal.render_chessboard(p2, BOARD, T, noise_sigma=0)
    assert clean.min() >= 25 and clean.max() <= 230
    with pytest.raises(InvalidParameter, match="T_board_to_cam"):
        cal.render_chessboard(p2, BOARD, np.eye(3))


@pytest.mark.parametrize(
    "kwargs, word",
    [({"cols": 1}, "cols"), ({"rows": 2.5}, "rows"), ({"square": 0}, "square"), ({"square": float("nan")}, "square")],
)
def test_chessboard_validation(kwargs, word):
    with pytest.raises(InvalidParameter, match=word):
        cal.Chessboard(**({"cols": 9, "rows": 6, "square": 0.025} | kwargs))


def test_parse_board():
    assert cal.parse_board("9x6") == (9, 6)
    assert cal.parse_board("7X5") == (7, 5)
    for bad in ("9", "9x", "axb", "1x6"):
        with pytest.raises(InvalidParameter, match="board"):
            cal.parse_board(bad)


def test_object_points_follow_opencv_order():
    obj = cal.Chessboard(3, 2, 0.1).object_points()
    np.testing.assert_allclose(obj[:, :2], [[0, 0], [0.1, 0], [0.2, 0], [0, 0.1], [0.1, 0.1], [0.2, 0.1]])


def test_distortion_displacement_is_barrel_for_d2(p2):
    ideal, dist = cal.distortion_displacement(p2, step=80)
    r_ideal = np.hypot(ideal[:, 0] - p2.cx, ideal[:, 1] - p2.cy)
    r_dist = np.hypot(dist[:, 0] - p2.cx, dist[:, 1] - p2.cy)
    far = r_ideal > 200
    assert np.all(r_dist[far] < r_ideal[far])  # k1 < 0: pulled towards the centre
    near = r_ideal < 20
    assert np.all(np.linalg.norm(dist[near] - ideal[near], axis=1) < 1.5)
    # the grid runs from the first to the last pixel (the corners, where distortion peaks, included)
    assert ideal[:, 0].min() == 0 and ideal[:, 0].max() == p2.width - 1
    assert ideal[:, 1].min() == 0 and ideal[:, 1].max() == p2.height - 1
    corner = np.array([[p2.width - 1, p2.height - 1]], float)
    np.testing.assert_allclose(dist[np.all(ideal == corner, axis=1)], p2.project(p2.replace(dist=np.zeros(0)).rays(corner)))


# ---------------------------------------------------------------------- planes and extrinsics
def test_fit_plane_with_outliers():
    rng = np.random.default_rng(3)
    n_true = np.array([0.2, -0.3, 0.93])
    n_true /= np.linalg.norm(n_true)
    u = np.cross(n_true, [1, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n_true, u)
    P = 2.0 * n_true + rng.uniform(-0.5, 0.5, (500, 1)) * u + rng.uniform(-0.5, 0.5, (500, 1)) * v
    P += rng.normal(0, 0.005, P.shape)
    P[:40] += rng.uniform(0.1, 0.5, (40, 1)) * n_true  # clutter in front of the plane
    n, d, inl = cal.fit_plane(P)
    assert np.degrees(np.arccos(abs(n @ n_true))) < 0.5 and d == pytest.approx(2.0, abs=0.005)
    assert not inl[:40].any() and inl[40:].mean() > 0.95
    with pytest.raises(CalibrationError, match="collinear"):
        cal.fit_plane(np.outer(np.arange(10.0), [1, 2, 3]))


@pytest.fixture(scope="module")
def lidar_views(p2):
    board = cal.Chessboard(7, 5, 0.1)
    T_true = lidar.default_T_lidar_to_camera()
    views = lidar.simulate_board_views(p2, board, 10, T_lidar_to_cam=T_true, rng=3)
    poses = []
    for v in views:
        det = cal.detect_chessboard(v.image, board)
        assert det.found
        poses.append(cal.board_pose(p2, board, det.corners))
    return board, T_true, views, poses


def test_extrinsic_on_noisy_synthetic_scans(lidar_views):
    board, T_true, views, poses = lidar_views
    assert lidar.VLP16().range_noise_m >= 0.02
    res = cal.calibrate_extrinsic(poses, [v.board_points for v in views])
    rot, trans = cal.transform_error(res.T_sensor_to_camera, T_true)
    assert rot < 0.5 and trans < 0.01, (rot, trans)
    # the residual is the LiDAR's range noise, not a calibration error
    assert 0.01 < res.rms_m < 0.03
    # and refinement does not make it worse than the closed form
    rot0, trans0 = cal.transform_error(res.T_initial, T_true)
    assert rot0 < 1.0 and trans0 < 0.03


def test_extrinsic_from_automatically_selected_board_points(lidar_views):
    """Cut the board out of the full scan (floor, wall) like the hand-drawn circle of Autoware."""
    board, T_true, views, poses = lidar_views
    # a rough guess of the mounting (5 deg, 5 cm off) tells where to look for the board
    T_guess = make_transform(rotation_about("y", 5.0) @ T_true[:3, :3], T_true[:3, 3] + 0.05)
    T_guess_cl = np.linalg.inv(T_guess)
    sel = []
    for v, T_bc in zip(views, poses, strict=True):
        center_l = transform_points(T_guess_cl, transform_points(T_bc, board.center()))
        sel.append(lidar.select_board_points(v.scan.points, center_l, radius=0.7))
    res = cal.calibrate_extrinsic(poses, sel)
    rot, trans = cal.transform_error(res.T_sensor_to_camera, T_true)
    assert rot < 0.5 and trans < 0.01, (rot, trans)


def test_extrinsic_degenerate_inputs(lidar_views):
    board, _, views, poses = lidar_views
    pts = [v.board_points for v in views]
    with pytest.raises(CalibrationError, match="too few views"):
        cal.calibrate_extrinsic(poses[:2], pts[:2])
    # all boards parallel (same normal): the translation along the board is not observable
    n = np.array([0.1, 0.0, 1.0])
    planes = [(n, 2.0 + 0.3 * i) for i in range(4)]
    with pytest.raises(CalibrationError, match="parallel"):
        cal.calibrate_extrinsic(planes, pts[:4])
    with pytest.raises(InvalidParameter, match="one entry per view"):
        cal.calibrate_extrinsic(poses[:3], pts[:4])
    with pytest.raises(CalibrationError, match="at least 10"):
        cal.calibrate_extrinsic(poses[:3], [pts[0], pts[1], pts[2][:5]])


def test_board_plane_from_pose():
    T = make_transform(rotation_about("x", 30), [0, 0, 2.0])
    n, d = cal.board_plane(T)
    P = transform_points(T, BOARD.object_points())
    np.testing.assert_allclose(P @ n, d, atol=1e-12)
    assert d > 0


def test_board_pose_matches_truth(p2, boards):
    poses, _, dets = boards
    T = cal.board_pose(p2, BOARD, dets[1].corners)
    n_est, d_est = cal.board_plane(T)
    n_true, d_true = cal.board_plane(poses[1])
    assert np.degrees(np.arccos(min(1.0, n_est @ n_true))) < 0.5
    assert d_est == pytest.approx(d_true, abs=0.002)
    with pytest.raises(InvalidParameter, match="corners"):
        cal.board_pose(p2, BOARD, dets[1].corners[:10])


# ---------------------------------------------------------------------- a user's own camera
def test_intrinsics_agree_with_opencv_on_the_same_detections(result, boards):
    """The camera is cv2.calibrateCamera's on the views used (the independent reference)."""
    import cv2

    dets = {d.name: d for d in boards[2]}
    used = [dets[n] for n in result.views_used]
    obj = [BOARD.object_points().astype(np.float32)] * len(used)
    img = [d.corners.astype(np.float32).reshape(-1, 1, 2) for d in used]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, K, dist, _, _, std_in, _, _ = cv2.calibrateCameraExtended(obj, img, (640, 480), None, None, criteria=crit)
    assert np.allclose(result.camera.K, K, rtol=1e-6, atol=1e-6)
    assert np.allclose(result.camera.dist, np.ravel(dist)[:5], rtol=1e-5, atol=1e-7)
    assert result.rms_px == pytest.approx(rms, rel=1e-6)
    # well spread views: the camera matrix is well determined, and nothing is flagged
    assert result.warnings == [] and result.board_angle_spread_deg > 20
    assert 0 < result.std_px["fx"] < 0.005 * result.camera.fx
    # the standard deviations are OpenCV's for the same views
    std = np.ravel(std_in)
    assert [result.std_px[k] for k in ("fx", "fy", "cx", "cy")] == pytest.approx(std[:4], rel=1e-4)


@pytest.mark.parametrize("scale", [4, 16, 257])  # 10-, 12- and 16-bit data in a 16-bit PNG
def test_deep_image_files_are_read_at_full_depth(boards, tmp_path, scale):
    import cv2

    img = boards[1][3]
    eight, deep = tmp_path / "eight.png", tmp_path / f"deep{scale}.png"
    cv2.imwrite(str(eight), img)
    cv2.imwrite(str(deep), img.astype(np.uint16) * scale)
    assert cv2.imread(str(deep), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    a, b = cal.detect_chessboards([eight, deep], BOARD, progress=False)
    assert a.found and b.found
    # stretched by its brightest pixel, the deep image gives the 8-bit image's corners (0.005 px:
    # the stretch changes the contrast a little); cutting its 16 bits to their top 8 left a 10-bit
    # image 4 grey levels (corners 0.13 px off) and a 12-bit one 16 (0.06 px)
    assert np.abs(a.corners - b.corners).max() < 0.01


def test_weakly_tilted_views_are_flagged(p2):
    """Boards tilted by 4 deg only: the RMS looks perfect but the focal length is several % off."""
    cam = CameraModel(np.array([[520.0, 0, 330], [0, 522, 235], [0, 0, 1]]), np.array([-0.2, 0.08, 0, 0, 0]), (640, 480))
    rng = np.random.default_rng(0)
    dets, good = [], []
    for k in range(12):
        phi = rng.uniform(0, 2 * np.pi)
        for tilt, out in ((4.0, dets), (30.0, good)):
            R = rotation_about([np.cos(phi), np.sin(phi), 0], tilt) @ rotation_about("z", 10.0 * k - 60)
            t = np.array([0.01 * (k % 5) - 0.02, 0.01 * (k % 3) - 0.01, 0.45]) - R @ BOARD.center()
            uv = cam.project(transform_points(make_transform(R, t), BOARD.object_points()))
            out.append(cal.BoardDetection(f"v{k}", uv + rng.normal(0, 0.05, uv.shape), (640, 480)))
    weak = cal.calibrate_intrinsics(dets, BOARD, progress=False)
    assert weak.rms_px < 0.1  # nothing in the RMS gives it away ...
    assert any("focal length poorly determined" in w for w in weak.warnings), weak.warnings
    assert weak.std_px["fx"] > 0.005 * weak.camera.fx  # ... OpenCV's standard deviation does
    assert weak.summary()["warnings"] == weak.warnings
    ok = cal.calibrate_intrinsics(good, BOARD, progress=False)
    assert ok.warnings == [] and abs(ok.camera.fx / 520 - 1) < 0.003
