"""Calibration files: OpenCV FileStorage and ROS YAML round trips, the thesis files, malformed input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from leafkit import calib_io, paths
from leafkit.camera import CameraModel, CameraRig
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter

CAL = paths.repo_root() / "data" / "calibration"
D8 = np.array([-0.30, 0.12, 0.0011, -0.0007, -0.02, 0.05, 0.01, 0.003])


def cam5():
    K = calib_io.THESIS_P2.copy()
    K[0, 1] = 0.25
    return CameraModel(K, calib_io.THESIS_D2, (640, 480), name="test cam")


# ---------------------------------------------------------------------- OpenCV FileStorage
@pytest.mark.parametrize("dist", [calib_io.THESIS_D2, D8, np.zeros(0)], ids=["5", "8", "0"])
def test_opencv_written_file_is_read_by_cv2_filestorage(tmp_path, dist):
    cam = CameraModel(calib_io.THESIS_P2, dist, (640, 480))
    path = tmp_path / "cam.yaml"
    cam.to_file(path, extra={"avg_reprojection_error": 0.12})
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), cam.K)
    d = fs.getNode("distortion_coefficients").mat()
    assert d.shape[1] == 1  # N x 1, as OpenCV's calibration sample writes it
    np.testing.assert_array_equal(d.ravel()[: dist.size], dist)
    assert int(fs.getNode("image_width").real()) == 640 and int(fs.getNode("image_height").real()) == 480
    assert fs.getNode("avg_reprojection_error").real() == 0.12
    fs.release()
    back = CameraModel.from_file(path)
    assert back.allclose(cam, rtol=0, atol=0)


def test_file_written_by_cv2_filestorage_is_read(tmp_path):
    """The layout of OpenCV's samples/cpp/calibration.cpp, written by OpenCV itself."""
    path = tmp_path / "out_camera_data.yml"
    K = np.array([[531.2, 0, 318.7], [0, 529.9, 247.3], [0, 0, 1]])
    dist = np.array([[0.11], [-0.27], [0.001], [-0.002], [0.09]])
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_time", "Sun Dec 13 10:00:00 2026")
    fs.write("nframes", 14)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("board_width", 9)
    fs.write("board_height", 6)
    fs.write("square_size", 0.025)
    fs.write("flags", 0)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist)
    fs.write("avg_reprojection_error", 0.21)
    fs.write("per_view_reprojection_errors", np.full((14, 1), 0.2))
    fs.write("extrinsic_parameters", np.zeros((14, 6)))
    fs.release()
    cam = calib_io.read_camera(path)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.dist, dist.ravel())
    assert cam.size == (640, 480)
    assert calib_io.detect_format(path) == "opencv"


def test_classic_opencv_header_and_float_spellings(tmp_path):
    """Older OpenCV writes '%YAML:1.0' and floats such as '1e-05' or '0.'; both must parse."""
    text = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 6.1254711914062500e+02, 0., 3.1991510009765625e+02, 0.,
       6.1144940185546875e+02, 2.3607823181152344e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -4.3451595608600002e-01, 1e-05, 0., 0., 0. ]
"""
    path = tmp_path / "old.yml"
    path.write_text(text)
    cam = calib_io.read_camera(path)
    assert cam.fx == pytest.approx(612.547119140625) and cam.dist[1] == 1e-05
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), cam.K)


# ---------------------------------------------------------------------- ROS
@pytest.mark.parametrize("dist, model", [(calib_io.THESIS_D2, "plumb_bob"), (D8, "rational_polynomial")])
def test_ros_roundtrip(tmp_path, dist, model):
    import yaml

    cam = CameraModel(calib_io.THESIS_P2, dist, (640, 480), name="d435i_color")
    path = tmp_path / "ost.yaml"
    cam.to_file(path, format="ros")
    doc = yaml.safe_load(path.read_text())
    assert doc["distortion_model"] == model
    assert doc["camera_matrix"]["rows"] == 3 and len(doc["projection_matrix"]["data"]) == 12
    assert calib_io.detect_format(path) == "ros"
    back = calib_io.read_camera(path)
    assert back.allclose(cam, rtol=0, atol=0) and back.name == "d435i_color"


def test_ros_camera_info_message_echo(tmp_path):
    text = """header:
  frame_id: camera_color_optical_frame
height: 480
width: 640
distortion_model: plumb_bob
D: [-0.434515956086, 0.156558117566, -0.00678458464834, 0.00792117520961, 0.0]
K: [612.547119140625, 0.0, 319.91510009765625, 0.0, 611.4494018554688, 236.07823181152344, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [612.547119140625, 0.0, 319.91510009765625, 0.0, 0.0, 611.4494018554688, 236.07823181152344, 0.0, 0.0, 0.0, 1.0, 0.0]
"""
    path = tmp_path / "info.yaml"
    path.write_text(text)
    cam = calib_io.read_camera(path)
    assert cam.allclose(calib_io.thesis_p2_d2())
    assert cam.name == "camera_color_optical_frame"


# ---------------------------------------------------------------------- thesis files
def test_thesis_data_files_match_the_thesis_numbers():
    p2 = CameraModel.from_file(CAL / "d435i_color_P2_D2.yaml")
    assert p2.allclose(calib_io.thesis_p2_d2(), rtol=0, atol=0)
    # the values exactly as printed in thesis 4.2.1
    assert (p2.fx, p2.fy, p2.cx, p2.cy) == (612.547119140625, 611.4494018554688, 319.91510009765625, 236.07823181152344)
    assert p2.dist.tolist() == [-0.434515956086, 0.156558117566, -0.00678458464834, 0.00792117520961, 0.0]
    T = calib_io.read_transform(CAL / "d435i_T_depth_to_color.yaml")
    np.testing.assert_array_equal(T, calib_io.THESIS_T_DEPTH_TO_COLOR)
    fs = cv2.FileStorage(str(CAL / "d435i_T_depth_to_color.yaml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(
        fs.getNode("T_depth_to_color_as_printed").mat(), calib_io.THESIS_T_DEPTH_TO_COLOR_AS_PRINTED
    )
    assert fs.getNode("T_depth_to_color_as_printed").mat()[0, 3] == 0.0147790554911
    rig = CameraRig.from_file(CAL / "d435i_rig.yaml")
    ref = CameraRig.thesis_d435i()
    assert rig.color.allclose(ref.color) and rig.depth.allclose(ref.depth)
    np.testing.assert_array_equal(rig.T_depth_to_color, ref.T_depth_to_color)
    rig2 = CameraRig.from_files(
        CAL / "d435i_color_P2_D2.yaml", CAL / "d435i_depth_assumed.yaml", CAL / "d435i_T_depth_to_color.yaml"
    )
    assert rig2.depth.allclose(ref.depth)


def test_thesis_p1_d1_refuses_until_unknowns_are_given():
    path = CAL / "usb_elp_P1_D1.yaml"
    with pytest.raises(FileFormatError) as err:
        CameraModel.from_file(path)
    msg = str(err.value)
    assert str(path) in msg and "k1" in msg and "k2" in msg and "p1" in msg and "image_width" in msg
    with pytest.raises(FileFormatError, match="image_width"):
        CameraModel.from_file(path, fill={"k1": 0.0, "k2": 0.0, "p1": 0.0})
    cam = CameraModel.from_file(path, fill={"k1": -0.3, "k2": 0.1, "p1": 0.001}, size=(1280, 720))
    assert cam.dist.tolist() == [-0.3, 0.1, 0.001, -0.0025829818360963387, 0.35058193751798555]
    np.testing.assert_array_equal(cam.K, calib_io.THESIS_P1)
    with pytest.raises(InvalidParameter, match="k1"):
        calib_io.thesis_p1_d1(fill={"k2": 0.0, "p1": 0.0}, size=(1280, 720))
    with pytest.raises(InvalidParameter, match="fill"):
        calib_io.thesis_p1_d1(fill={"q9": 0.0})


def test_rig_file_roundtrip(tmp_path):
    rig = CameraRig.thesis_d435i()
    rig.to_file(tmp_path / "rig.yaml")
    back = CameraRig.from_file(tmp_path / "rig.yaml")
    assert back.color.allclose(rig.color, rtol=0, atol=0)
    np.testing.assert_array_equal(back.T_depth_to_color, rig.T_depth_to_color)
    rig.to_files(tmp_path / "c.yaml", tmp_path / "d.yaml", tmp_path / "T.yaml")
    back = CameraRig.from_files(tmp_path / "c.yaml", tmp_path / "d.yaml", tmp_path / "T.yaml")
    np.testing.assert_array_equal(back.T_depth_to_color, rig.T_depth_to_color)
    assert back.depth.allclose(rig.depth)
    # [] is no distortion (the depth camera's); 0 or false is a typing error, not "none"
    text = (tmp_path / "rig.yaml").read_text()
    assert "distortion_coefficients: []" in text
    for bad in ("0", "false"):
        (tmp_path / "bad.yaml").write_text(text.replace("distortion_coefficients: []", f"distortion_coefficients: {bad}"))
        with pytest.raises(FileFormatError, match="distortion_coefficients"):
            CameraRig.from_file(tmp_path / "bad.yaml")


# ---------------------------------------------------------------------- malformed
GOOD = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0.1, 0.01, 0., 0., 0. ]
"""


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda s: s.replace("image_width: 640\n", ""), "image_width"),
        (lambda s: s.replace("image_height: 480", "image_height: -4"), "image_height"),
        (lambda s: s.replace("rows: 3\n   cols: 3", "rows: 3\n   cols: 4"), "camera_matrix"),
        (lambda s: s.replace("[ 600., 0., 320.,", "[ 600., zero, 320.,"), "camera_matrix"),
        (lambda s: s.replace("[ 600., 0., 320.,", "[ .nan, 0., 320.,"), "camera_matrix"),
        (lambda s: s.replace("[ 600., 0., 320.,", "[ .inf, 0., 320.,"), "camera_matrix"),
        (lambda s: s.replace("[ 600., 0., 320.,", "[ 1" + "0" * 400 + ", 0., 320.,"), "camera_matrix"),  # past a float
        (lambda s: s.replace("image_width: 640", "image_width: 1" + "0" * 400), "image_width"),
        (lambda s: s.replace("rows: 5", "rows: 6").replace("0.1, 0.01,", "0.1, 0.2, 0.01,"), "distortion_coefficients"),
        (lambda s: s.replace("data: [ 0.1, 0.01, 0., 0., 0. ]", "data: [ 0.1, 0.01 ]"), "distortion_coefficients"),
        (lambda s: s.replace("   dt: d\n   data: [ 600.", "   dt: d\n   dat: [ 600."), "camera_matrix"),
        (lambda s: s.replace("camera_matrix", "camera_matrx"), "camera_matrix"),
        (
            lambda s: s.replace(
                "[ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]", "[ 600., 0., 320., 0., 600., 240., 0., 1., 1. ]"
            ),
            "K",
        ),
    ],
)
def test_malformed_opencv_files_name_file_and_field(tmp_path, edit, field):
    path = tmp_path / "bad.yaml"
    path.write_text(edit(GOOD))
    with pytest.raises(FileFormatError) as err:
        calib_io.read_camera(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_good_fixture_reads(tmp_path):
    path = tmp_path / "good.yaml"
    path.write_text(GOOD)
    assert calib_io.read_camera(path).fx == 600.0


def test_unknown_distortion_model_and_other_bad_files(tmp_path):
    cam = CameraModel(calib_io.THESIS_P2, calib_io.THESIS_D2, (640, 480))
    ros = tmp_path / "ros.yaml"
    cam.to_file(ros, format="ros")
    ros.write_text(ros.read_text().replace("plumb_bob", "equidistant"))
    with pytest.raises(FileFormatError, match="distortion_model"):
        calib_io.read_camera(ros)
    junk = tmp_path / "junk.yaml"
    junk.write_text("a: [1, 2\n")
    with pytest.raises(FileFormatError, match="not valid YAML"):
        calib_io.read_camera(junk)
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(FileFormatError, match="mapping"):
        calib_io.read_camera(lst)
    other = tmp_path / "other.yaml"
    other.write_text("foo: 1\n")
    with pytest.raises(FileFormatError, match="camera_matrix"):
        calib_io.read_camera(other)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(FileFormatError, match="bin.yaml"):
        calib_io.read_camera(binary)
    with pytest.raises(DataNotFound, match="nope.yaml"):
        calib_io.read_camera(tmp_path / "nope.yaml")
    with pytest.raises(InvalidParameter, match="format"):
        cam.to_file(tmp_path / "x.yaml", format="json")
    bad_T = tmp_path / "T.yaml"
    calib_io.write_transform(bad_T, calib_io.THESIS_T_DEPTH_TO_COLOR_AS_PRINTED)
    with pytest.raises(FileFormatError, match="rigid"):
        calib_io.read_transform(bad_T)


def test_write_is_atomic_on_failure(tmp_path):
    path = tmp_path / "cam.yaml"
    cam5().to_file(path)
    before = path.read_bytes()
    with pytest.raises(InvalidParameter):
        calib_io.write_camera(path, "not a camera")  # type: ignore[arg-type]
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cam.yaml"]
