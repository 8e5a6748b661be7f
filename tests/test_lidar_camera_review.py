"""Review of the LiDAR-camera path: degenerate extrinsic views, ROS/OpenCV files, VLP-16 sectors."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import yaml

from leafkit import calib_io, lidar
from leafkit import calibration as cal
from leafkit.camera import invert_transform, make_transform, rotation_about, transform_points
from leafkit.errors import CalibrationError, FileFormatError, InvalidParameter

T_TRUE = lidar.default_T_lidar_to_camera()


def _ray_cast_board(T_board_to_cam, half=(0.45, 0.35), noise=0.025, rng=None, rings=None):
    """A noisy VLP-16 scan of a flat board (analytic ray-plane intersection), in the LiDAR frame.

    Returns (points (N, 3), ring (N,)).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    T_bl = invert_transform(T_TRUE) @ np.asarray(T_board_to_cam, float)  # board -> LiDAR
    n, o = T_bl[:3, 2], T_bl[:3, 3]
    dirs = lidar.VLP16().with_sector(-60, 60).directions()
    ring = np.broadcast_to(np.arange(dirs.shape[0])[:, None], dirs.shape[:2]).ravel()
    dirs = dirs.reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (o @ n) / (dirs @ n)
    P = dirs * t[:, None]
    b = transform_points(invert_transform(T_bl), P)  # board coordinates (board centred at origin)
    keep = (t > 0) & (np.abs(b[:, 0]) <= half[0]) & (np.abs(b[:, 1]) <= half[1])
    if rings is not None:
        keep &= np.isin(ring, rings)
    t = t[keep] + rng.normal(0.0, noise, keep.sum())
    return dirs[keep] * t[:, None], ring[keep]


def _board_poses(tilt_deg, n=6, rng=None):
    """Boards 2-3 m in front of the camera, each tilted by ``tilt_deg`` about a different axis."""
    rng = np.random.default_rng(1) if rng is None else rng
    poses = []
    for i in range(n):
        a = 2 * np.pi * i / n
        R = rotation_about([np.cos(a), np.sin(a), 0.0], tilt_deg)
        poses.append(make_transform(R, [rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(2.0, 3.0)]))
    return poses


# ---------------------------------------------------------------------- extrinsic: degenerate views
def test_a_view_with_one_lidar_ring_is_refused_not_fitted_as_a_tilted_plane():
    """One ring's points lie on a cone through the LiDAR; a plane fits them to 0.2 mm -- tangent to the
    cone, 60-90 deg off the board -- so the closed form was wrong by tens of degrees at a normal RMS."""
    poses = _board_poses(25.0)
    rng = np.random.default_rng(2)
    clouds = [_ray_cast_board(T, rng=rng)[0] for T in poses]
    good = cal.calibrate_extrinsic(poses, clouds)
    assert cal.transform_error(good.T_sensor_to_camera, T_TRUE)[0] < 0.5
    P, ring = _ray_cast_board(poses[0], rng=rng)
    one = P[ring == np.unique(ring)[len(np.unique(ring)) // 2]]
    assert len(one) >= 50
    with pytest.raises(CalibrationError, match=r"view 0 \(a\.npy\).*one scan line") as exc:
        cal.calibrate_extrinsic(poses, [one, *clouds[1:]], refine=False, names=[f"{c}.npy" for c in "abcdef"])
    assert "\n" not in str(exc.value)


def test_near_parallel_boards_report_their_uncertainty_and_warn():
    """Boards tilted by only 8 deg pass the parallel-board gate and give an RMS at the noise level,
    yet the rotation about the viewing axis is off by about a degree: say so."""
    rng = np.random.default_rng(3)
    weak_poses = _board_poses(8.0, rng=rng)
    weak = cal.calibrate_extrinsic(weak_poses, [_ray_cast_board(T, rng=rng)[0] for T in weak_poses])
    assert weak.rms_m < 0.03  # looks fine ...
    rot, trans = cal.transform_error(weak.T_sensor_to_camera, T_TRUE)
    assert weak.std_rotation_deg > cal.WEAK_EXTRINSIC_ROTATION_STD_DEG  # ... but is not
    assert rot < 4 * weak.std_rotation_deg and trans < 4 * weak.std_translation_m * np.sqrt(3)
    assert len(weak.warnings) == 1 and "poorly determined" in weak.warnings[0]
    s = weak.summary()
    assert s["warnings"] == weak.warnings and s["std_rotation_deg"] == weak.std_rotation_deg

    good_poses = _board_poses(30.0, rng=rng)
    good = cal.calibrate_extrinsic(good_poses, [_ray_cast_board(T, rng=rng)[0] for T in good_poses])
    assert good.warnings == []
    assert good.std_rotation_deg < 0.25 and good.std_translation_m < 0.008
    rot, trans = cal.transform_error(good.T_sensor_to_camera, T_TRUE)
    assert rot < 4 * good.std_rotation_deg and trans < 4 * good.std_translation_m * np.sqrt(3)


def test_the_reported_uncertainty_is_the_spread_of_repeated_calibrations():
    """The one-sigma figures against a Monte Carlo: the same 8-degree boards scanned again with fresh
    range noise, 60 times; the worst axis's spread of the rotation and translation errors."""
    from scipy.spatial.transform import Rotation

    poses = _board_poses(8.0, rng=np.random.default_rng(3))
    errors, reported = [], []
    for k in range(60):
        rng = np.random.default_rng(1000 + k)
        res = cal.calibrate_extrinsic(poses, [_ray_cast_board(T, rng=rng)[0] for T in poses])
        T = res.T_sensor_to_camera
        rotvec = Rotation.from_matrix(T[:3, :3] @ T_TRUE[:3, :3].T).as_rotvec(degrees=True)
        errors.append(np.r_[rotvec, T[:3, 3] - T_TRUE[:3, 3]])
        reported.append((res.std_rotation_deg, res.std_translation_m))
    C = np.cov(np.array(errors).T)
    mc_rot, mc_trans = (float(np.sqrt(np.linalg.eigvalsh(C[i:i + 3, i:i + 3]).max())) for i in (0, 3))
    rot, trans = np.median(np.array(reported), axis=0)
    # 60 draws estimate a spread to about 10 %; the fit's robust loss makes the rotation's a little wider
    assert 0.7 < rot / mc_rot < 1.3 and 0.7 < trans / mc_trans < 1.3, (rot, mc_rot, trans, mc_trans)


def test_boards_crossed_by_two_rings_each_warn():
    rng = np.random.default_rng(4)
    poses = _board_poses(25.0, rng=rng)
    clouds = []
    for T in poses:
        P, ring = _ray_cast_board(T, rng=rng)
        u = np.unique(ring)
        clouds.append(P[np.isin(ring, u[len(u) // 2 : len(u) // 2 + 2])])
    res = cal.calibrate_extrinsic(poses, clouds)
    assert res.warnings and res.std_translation_m > cal.WEAK_EXTRINSIC_TRANSLATION_STD_M


def test_cli_extrinsic_reports_the_uncertainty(tmp_path, capsys):
    from leafkit.cli import main

    out = tmp_path / "s"
    assert main(["calibrate", "synth", "--out", str(out), "--n", "4", "--lidar", "--seed", "3"]) == 0
    capsys.readouterr()
    imgs = sorted(str(p) for p in out.glob("board_*.png"))
    clouds = sorted(str(p) for p in out.glob("board_*_lidar.npy"))
    T = tmp_path / "T.yaml"
    argv = ["calibrate", "extrinsic", "--camera", "data/calibration/d435i_color_P2_D2.yaml", "--images", *imgs,
            "--clouds", *clouds, "--board", "7x5", "--square", "0.1", "--out", str(T), "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert 0 < summary["std_rotation_deg"] < 1 and 0 < summary["std_translation_m"] < 0.05
    assert isinstance(summary["warnings"], list)
    import cv2

    fs = cv2.FileStorage(str(T), cv2.FILE_STORAGE_READ)
    assert fs.getNode("std_rotation_deg").real() == pytest.approx(summary["std_rotation_deg"])
    fs.release()


# ---------------------------------------------------------------------- calibration files
_ECHO = """header:
  seq: 17
  stamp:
    secs: 1625140000
    nsecs: 5
  frame_id: "camera_color_optical_frame"
height: 480
width: 640
distortion_model: "plumb_bob"
D: [-0.434515956086, 0.156558117566, -0.00678458464834, 0.00792117520961, 0.0]
K: [612.547119140625, 0.0, 319.91510009765625, 0.0, 611.4494018554688, 236.07823181152344, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [612.547119140625, 0.0, 319.91510009765625, 0.0, 0.0, 611.4494018554688, 236.07823181152344, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: False
---
"""


def test_rostopic_echo_output_ending_in_document_separator_is_read(tmp_path):
    """`rostopic echo -n 1 .../camera_info > info.yaml` (and ros2 topic echo --once) end with '---'."""
    p = tmp_path / "info.yaml"
    p.write_text(_ECHO)
    cam = calib_io.read_camera(p)
    assert cam.allclose(calib_io.thesis_p2_d2()) and cam.name == "camera_color_optical_frame"


def test_several_echoed_messages_are_one_clear_error(tmp_path):
    p = tmp_path / "info.yaml"
    p.write_text(_ECHO * 2)
    with pytest.raises(FileFormatError, match="2 YAML documents") as exc:
        calib_io.read_camera(p)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(
    "extra",
    [{"avg_reprojection_error": 0.05}, {"per_view_reprojection_errors": np.arange(30) / 7.0},
     {"note": "field run 3", "nframes": np.int64(12), "square_size": np.float64(0.025)}],
    ids=["float", "array", "mixed"],
)
def test_ros_file_with_extra_fields_is_valid_yaml(tmp_path, extra):
    """write_camera(format='ros', extra=...) wrote '{key: value}' lines into a block mapping: invalid YAML."""
    p = tmp_path / "ost.yaml"
    cam = calib_io.thesis_p2_d2()
    calib_io.write_camera(p, cam, format="ros", extra=extra)
    doc = yaml.safe_load(p.read_text())
    for k, v in extra.items():
        np.testing.assert_equal(doc[k], np.asarray(v).tolist())
    assert calib_io.read_camera(p).allclose(cam)


@pytest.mark.parametrize(
    "name",
    ["D435i colour camera on the left arm of the corn robot, calibrated in the field on the first day, run 3",
     "it's the 'left' camera: calibrated with a board of 7x5 squares of 10 cm, in the afternoon sun, row 12",
     "two\nlines"],
    ids=["long", "long-quoted", "newline"],
)
def test_ros_file_keeps_the_camera_name(tmp_path, name):
    """Only the first line of PyYAML's output (folded at 80 columns) was kept: a long name was cut,
    a quoted one left an unterminated quote (a file nobody can read)."""
    p = tmp_path / "ost.yaml"
    calib_io.write_camera(p, calib_io.thesis_p2_d2().replace(name=name), format="ros")
    assert calib_io.read_camera(p).name == name


def test_opencv_xml_file_is_named_as_such(tmp_path):
    import cv2

    p = tmp_path / "out_camera_data.xml"  # what OpenCV's calibration sample writes by default
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", calib_io.THESIS_P2)
    fs.release()
    with pytest.raises(FileFormatError, match="XML") as exc:
        calib_io.read_camera(p)
    assert "\n" not in str(exc.value)


# ---------------------------------------------------------------------- VLP-16 and projection
def test_vlp16_refuses_more_than_one_revolution():
    with pytest.raises(InvalidParameter, match="one revolution"):
        lidar.VLP16(azimuth_range_deg=(-180.0, 540.0))
    assert len(lidar.VLP16(azimuth_range_deg=(0.0, 360.0)).azimuths_deg()) == 1800
    # reversed elevations would number the rings from the top, against Scan.ring's "from the lowest"
    with pytest.raises(InvalidParameter, match="elevation_deg"):
        lidar.VLP16(elevation_deg=(15.0, -15.0))
    with pytest.raises(InvalidParameter, match="min_range_m"):
        lidar.VLP16(min_range_m=5.0, max_range_m=1.0)


def test_vlp16_conventions_ring_order_and_azimuth():
    """ring 0 is the lowest laser (-15 deg); azimuth +90 deg is +y (left) in the x-forward frame."""
    s = lidar.VLP16(range_noise_m=0.0).with_sector(80.0, 100.0)
    V = np.array([[-20, 5, -20], [20, 5, -20], [20, 5, 20], [-20, 5, 20]], float)  # wall at y = +5 m
    scan = lidar.scan_mesh(V, [[0, 1, 2], [0, 2, 3]], s)
    assert len(scan) == 16 * 100
    el = np.degrees(np.arctan2(scan.points[:, 2], np.hypot(scan.points[:, 0], scan.points[:, 1])))
    np.testing.assert_allclose(el, -15.0 + 2.0 * scan.ring, atol=1e-4)
    np.testing.assert_allclose(np.degrees(np.arctan2(scan.points[:, 1], scan.points[:, 0])), scan.azimuth_deg, atol=1e-4)


def test_project_of_non_finite_points_gives_nan_without_runtime_warnings():
    cam = calib_io.thesis_p2_d2()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        uv, ok = cam.project([[np.inf, 0.0, 1.0], [np.nan, 0.0, 1.0], [1e200, 0.0, 1e-200], [0.0, 0.0, 1.0]],
                             return_valid=True)
    assert np.isnan(uv[:3]).all() and ok.tolist() == [False, False, False, True]


def test_unproject_of_a_nan_pixel_is_all_nan():
    from leafkit.camera import CameraModel

    cam = CameraModel([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], np.zeros(5), (640, 480))
    P = cam.unproject([[np.nan, 240.0], [320.0, 240.0]], [0.5, 0.5])
    assert np.isnan(P[0]).all() and np.allclose(P[1], [0.0, 0.0, 0.5])


def test_sensor_points_in_millimetres_are_refused_naming_the_unit():
    poses = _board_poses(25.0)
    rng = np.random.default_rng(5)
    clouds = [_ray_cast_board(T, rng=rng)[0] for T in poses]
    with pytest.raises(CalibrationError, match=r"view 0: the board's points lie .* millimetres\? divide them by 1000"):
        cal.calibrate_extrinsic(poses, [c * 1000.0 for c in clouds])
    assert cal.transform_error(cal.calibrate_extrinsic(poses, clouds).T_sensor_to_camera, T_TRUE)[0] < 0.5
