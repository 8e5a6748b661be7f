"""Camera model (thesis Eq. 4.4-4.8) against OpenCV, transforms, depth images, the thesis rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from leafkit import calib_io
from leafkit.camera import (
    CameraModel,
    CameraRig,
    invert_transform,
    is_rigid,
    make_transform,
    rotation_about,
    rotation_angle_deg,
    transform_points,
)
from leafkit.errors import InvalidParameter

P2 = calib_io.THESIS_P2
D2 = calib_io.THESIS_D2
D8 = np.array([-0.30, 0.12, 0.0011, -0.0007, -0.02, 0.05, 0.01, 0.003])


def random_points(rng, n=2000, fov=0.6):
    z = rng.uniform(0.2, 5.0, n)
    xy = rng.uniform(-fov, fov, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


@pytest.mark.parametrize("dist", [D2, D8, D2[:4], np.zeros(0)], ids=["5coef", "8coef", "4coef", "none"])
def test_project_matches_cv2_projectPoints(dist):
    rng = np.random.default_rng(0)
    cam = CameraModel(P2, dist, (640, 480))
    X = random_points(rng)
    ours = cam.project(X)
    ref, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), P2, dist if dist.size else None)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6, rtol=0)
    assert np.max(np.abs(ours - ref.reshape(-1, 2))) < 1e-6


def test_project_broadcasts_over_leading_dims():
    rng = np.random.default_rng(1)
    cam = CameraModel(P2, D2, (640, 480))
    X = random_points(rng, 24).reshape(2, 3, 4, 3)
    uv = cam.project(X)
    assert uv.shape == (2, 3, 4, 2)
    np.testing.assert_allclose(uv.reshape(-1, 2), cam.project(X.reshape(-1, 3)))


def test_skew_applied_as_eq_4_8():
    K = P2.copy()
    K[0, 1] = 3.5  # beta
    cam = CameraModel(K, D2, (640, 480))
    X = random_points(np.random.default_rng(2), 50)
    # Eq 4.8 with the distorted normalized coordinates from OpenCV (which itself ignores skew)
    xy3 = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.eye(3), D2)[0].reshape(-1, 2)
    ref = (K @ np.column_stack([xy3, np.ones(len(xy3))]).T).T[:, :2]
    np.testing.assert_allclose(cam.project(X), ref, atol=1e-9)
    np.testing.assert_allclose(cam.unproject(cam.project(X), X[:, 2]), X, atol=1e-9)


@pytest.mark.parametrize("dist", [D2, D8], ids=["5coef", "8coef"])
def test_unproject_inverts_project(dist):
    rng = np.random.default_rng(3)
    cam = CameraModel(P2, dist, (640, 480))
    X = random_points(rng, fov=0.55)
    back = cam.unproject(cam.project(X), X[:, 2])
    np.testing.assert_allclose(back, X, atol=1e-9, rtol=0)


@pytest.mark.parametrize("dist", [D2, D8], ids=["5coef", "8coef"])
def test_undistort_matches_cv2_undistortPoints(dist):
    cam = CameraModel(P2, dist, (640, 480))
    uv = cam.pixel_grid(16).reshape(-1, 2).astype(float)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), P2, dist, R=None, P=None, criteria=crit).reshape(-1, 2)
    ours = cam.rays(uv)[:, :2]
    np.testing.assert_allclose(ours, ref, atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-0.6, 0.6),
    y=st.floats(-0.45, 0.45),
)
def test_distort_undistort_roundtrip(x, y):
    cam = CameraModel(P2, D2, (640, 480))
    xy = np.array([x, y])
    np.testing.assert_allclose(cam.undistort(cam.distort(xy)), xy, atol=1e-11)


def test_points_behind_camera_are_nan_and_invalid():
    cam = CameraModel(P2, D2, (640, 480))
    X = np.array([[0, 0, 1.0], [0, 0, 0.0], [0.1, 0.1, -1.0], [10.0, 0, 1.0], [0.0, 0.0, 2.0]])
    uv, ok = cam.project(X, return_valid=True)
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1])) and np.all(np.isnan(uv[2]))
    assert ok.tolist() == [True, False, False, False, True]
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy])
    # at infinite depth (or an infinite or NaN coordinate) there is no pixel: x / inf would put it at
    # the principal point, and points_to_depth would write inf there
    far = np.array([[0.1, 0, np.inf], [5.0, -3.0, np.inf], [np.inf, 0, 1.0], [0, np.nan, 1.0]])
    uv, ok = cam.project(far, return_valid=True)
    assert np.isnan(uv).all() and not ok.any()
    assert not np.isinf(cam.points_to_depth(far)).any()


def test_points_where_the_lens_model_folds_are_invalid():
    # k1 < 0 alone: r (1 + k1 r^2) turns back at r^2 = -1 / (3 k1)
    cam = CameraModel(P2, [-0.4, 0.0, 0.0, 0.0], (640, 480))
    assert cam.max_valid_r2 == pytest.approx(1 / 1.2, abs=1e-3)
    far = np.array([[1.5, 0.0, 1.0]])  # 56 deg off-axis: the model maps it back into the image
    uv, ok = cam.project(far, return_valid=True)
    assert cam.in_image(uv)[0] and not ok[0]
    assert CameraModel(P2, D2, (640, 480)).max_valid_r2 == np.inf  # D2 never folds
    assert CameraModel(P2, None, (640, 480)).max_valid_r2 == np.inf


def test_in_image_bounds_follow_pixel_rounding():
    cam = CameraModel(P2, None, (640, 480))
    uv = np.array([[-0.5, 0], [-0.51, 0], [639.49, 479.49], [639.5, 0], [0, 479.5]])
    assert cam.in_image(uv).tolist() == [True, False, True, False, False]


def test_depth_to_points_roundtrip_through_project():
    cam = CameraModel(P2, D2, (640, 480))
    rng = np.random.default_rng(4)
    depth = rng.uniform(0.3, 3.0, (480, 640))
    depth[rng.random((480, 640)) < 0.2] = 0.0
    depth[5, 7] = np.nan
    pts, px = cam.depth_to_points(depth, stride=2, return_pixels=True)
    assert pts.shape[1] == 3 and px.shape == (len(pts), 2) and px.dtype.kind == "i"
    sub = depth[::2, ::2]
    assert len(pts) == int(np.sum(np.isfinite(sub) & (sub > 0)))
    np.testing.assert_allclose(pts[:, 2], depth[px[:, 1], px[:, 0]])
    np.testing.assert_allclose(cam.project(pts), px, atol=1e-8)
    assert np.all(px % 2 == 0)


def test_depth_to_points_rejects_wrong_shape():
    cam = CameraModel(P2, D2, (640, 480))
    with pytest.raises(InvalidParameter, match="depth_m"):
        cam.depth_to_points(np.ones((480, 641)))
    with pytest.raises(InvalidParameter, match="stride"):
        cam.depth_to_points(np.ones((480, 640)), stride=0)


def test_points_to_depth_nearest_wins():
    cam = CameraModel(P2, None, (640, 480))
    X = np.array([[0, 0, 2.0], [0, 0, 1.0], [0, 0, 3.0]])
    d = cam.points_to_depth(X)
    assert d[int(round(cam.cy)), int(round(cam.cx))] == 1.0
    assert np.count_nonzero(d) == 1


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"K": np.eye(2)}, "K"),
        ({"K": [[600, 0, 320], [1, 600, 240], [0, 0, 1]]}, "K"),
        ({"K": [[-600, 0, 320], [0, 600, 240], [0, 0, 1]]}, "fx"),
        ({"K": [[np.nan, 0, 320], [0, 600, 240], [0, 0, 1]]}, "finite"),
        ({"dist": np.zeros(6)}, "dist"),
        ({"dist": ["a", 1, 2, 3]}, "dist"),
        ({"size": (640, -1)}, "size"),
        ({"size": (640.5, 480)}, "size"),
        ({"size": "640x480"}, "size"),
    ],
)
def test_camera_validation(kwargs, word):
    args = {"K": P2, "dist": D2, "size": (640, 480)} | kwargs
    with pytest.raises(InvalidParameter, match=word):
        CameraModel(**args)


def test_camera_is_immutable():
    cam = CameraModel(P2, D2, (640, 480))
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0
    with pytest.raises(AttributeError):
        cam.size = (1, 1)  # type: ignore[misc]
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (P2[0, 0], P2[1, 1], P2[0, 2], P2[1, 2], 640, 480)


def test_scaled_camera_projects_consistently():
    cam = CameraModel(P2, D2, (640, 480))
    half = cam.scaled((320, 240))
    X = random_points(np.random.default_rng(5), 100, fov=0.4)
    np.testing.assert_allclose((cam.project(X) + 0.5) / 2, half.project(X) + 0.5, atol=1e-9)


# ---------------------------------------------------------------------- transforms
def test_rotation_about_matches_cv2_rodrigues():
    axis = np.array([0.3, -0.5, 0.8])
    R = rotation_about(axis, 37.0)
    ref, _ = cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(37.0))
    np.testing.assert_allclose(R, ref, atol=1e-12)
    np.testing.assert_allclose(rotation_about("z", 90) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert rotation_angle_deg(R) == pytest.approx(37.0)
    with pytest.raises(InvalidParameter, match="axis"):
        rotation_about("w", 10)
    assert rotation_angle_deg(make_transform(R, [1, 2, 3]), np.eye(3)) == pytest.approx(37.0)  # 4x4 too
    # a NaN matrix read as 0 deg (min(1, nan) is 1): no rotation, no angle; nor a NaN angle a NaN matrix
    for bad in (np.full((3, 3), np.nan), np.eye(2), [[1, 0], [0, 1, 0]]):
        with pytest.raises(InvalidParameter, match="R1"):
            rotation_angle_deg(bad)
    with pytest.raises(InvalidParameter, match="R2"):
        rotation_angle_deg(R, np.full((3, 3), np.inf))
    for angle in (np.nan, np.inf, "x"):
        with pytest.raises(InvalidParameter, match="angle_deg"):
            rotation_about("z", angle)


def test_transform_invert_compose():
    rng = np.random.default_rng(6)
    T = make_transform(rotation_about([1, 2, 3], 25), [0.1, -0.2, 0.3])
    X = rng.normal(size=(10, 4, 3))
    Y = transform_points(T, X)
    assert Y.shape == X.shape
    np.testing.assert_allclose(transform_points(invert_transform(T), Y), X, atol=1e-12)
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(Y[0, 0], T[:3, :3] @ X[0, 0] + T[:3, 3])


def test_make_transform_rejects_non_rotation_such_as_the_printed_thesis_matrix():
    Tp = calib_io.THESIS_T_DEPTH_TO_COLOR_AS_PRINTED
    with pytest.raises(InvalidParameter, match="rotation"):
        make_transform(Tp[:3, :3], Tp[:3, 3])
    assert not is_rigid(Tp)
    with pytest.raises(InvalidParameter, match="shape"):
        transform_points(np.eye(3), np.zeros((2, 3)))


# ---------------------------------------------------------------------- rig
def test_thesis_rig():
    rig = CameraRig.thesis_d435i()
    assert rig.color.allclose(CameraModel(P2, D2, (640, 480)))
    assert (rig.depth.fx, rig.depth.fy, rig.depth.cx, rig.depth.cy) == (385.0, 385.0, 320.0, 240.0)
    assert is_rigid(rig.T_depth_to_color, atol=1e-7)
    # the restored matrix differs from the printed one only in the sign of element (3, 2)
    diff = rig.T_depth_to_color - calib_io.THESIS_T_DEPTH_TO_COLOR_AS_PRINTED
    assert np.count_nonzero(diff) == 1 and diff[2, 1] == pytest.approx(-2 * 0.000196642708)
    # depth origin sits ~14.8 mm along the colour camera's x
    np.testing.assert_allclose(
        transform_points(rig.T_depth_to_color, [0, 0, 0]), [0.0147790554911, 0.000183, 0.000206], atol=1e-6
    )


def test_rig_depth_wall_lands_in_colour_image():
    rig = CameraRig.thesis_d435i()
    depth = np.full((480, 640), 1.5)
    pts, uv, ok = rig.project_depth_to_color(depth, stride=8)
    assert pts.shape == (60 * 80, 3)
    # the depth stream (fx 385) sees wider than the colour camera (fx 612): only part overlaps
    assert 0.3 < ok.mean() < 0.8
    # independent reference: cv2.projectPoints with the rig's rotation and translation
    d_pts = rig.depth.depth_to_points(depth, stride=8)
    rvec, _ = cv2.Rodrigues(rig.T_depth_to_color[:3, :3])
    ref, _ = cv2.projectPoints(d_pts.reshape(-1, 1, 3), rvec, rig.T_depth_to_color[:3, 3], P2, D2)
    # (1e-4 px: Rodrigues re-orthonormalizes R, whose thesis value is orthonormal to 3e-8 only)
    np.testing.assert_allclose(uv[ok], ref.reshape(-1, 2)[ok], atol=1e-4)
