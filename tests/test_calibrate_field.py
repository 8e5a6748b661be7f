"""Calibrating one's own camera and LiDAR: pairing, outlier views, units, distortion keys, EXIF
orientation, unreadable photo formats, impossible camera values, and building a rig file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from leafkit import calib_io
from leafkit.calibration import _read_image, load_points
from leafkit.camera import CameraRig
from leafkit.cli import main
from leafkit.errors import FileFormatError

DATA = Path(__file__).resolve().parents[1] / "data" / "calibration"


@pytest.fixture(scope="module")
def lidar_views(tmp_path_factory):
    """Six synthetic board views with LiDAR scans, renamed as a field team's files often are:
    images img_1 .. img_6 and scans scan_01 .. scan_06 (shell order pairs img_10 before img_2)."""
    root = tmp_path_factory.mktemp("lidar")
    assert main(["calibrate", "synth", "--out", str(root / "synth"), "--n", "10", "--lidar", "--json"]) == 0
    cam = root / "cam.yaml"
    calib_io.write_camera(cam, calib_io.thesis_p2_d2())
    pair = root / "pair"
    pair.mkdir()
    for i in range(10):
        shutil.copy(root / "synth" / f"board_{i:03d}.png", pair / f"img_{i + 1}.png")
        shutil.copy(root / "synth" / f"board_{i:03d}_lidar.npy", pair / f"scan_{i + 1:02d}.npy")
    truth = json.loads((root / "synth" / "truth.json").read_text())
    return root, cam, pair, np.array(truth["T_lidar_to_camera"])


def _extrinsic(cam, images, clouds, out, *extra):
    return main(["calibrate", "extrinsic", "--camera", str(cam), "--images", *map(str, images), "--clouds",
                 *map(str, clouds), "--board", "7x5", "--square", "0.1", "--out", str(out), "--json", *extra])


def test_images_and_clouds_pair_by_number_and_a_swapped_pair_is_named(lidar_views, tmp_path, capsys):
    from leafkit.calibration import transform_error

    root, cam, pair, T_true = lidar_views
    images = sorted(pair.glob("img_*.png"))  # what a shell glob gives: img_1, img_10, img_2, ...
    clouds = sorted(pair.glob("scan_*.npy"))
    assert [p.name for p in images[:3]] == ["img_1.png", "img_10.png", "img_2.png"]
    assert _extrinsic(cam, images, clouds, tmp_path / "T.yaml") == 0
    cap = capsys.readouterr()
    assert "paired by the number in their names" in cap.err
    T = calib_io.read_transform(tmp_path / "T.yaml", "T_sensor_to_camera")
    rot, trans = transform_error(T, T_true)
    assert rot < 0.5 and trans < 0.02  # against the renderer's truth
    assert json.loads(cap.out)["views_used"][:2] == [str(pair / "img_1.png"), str(pair / "img_2.png")]

    swapped = tmp_path / "swapped"
    shutil.copytree(pair, swapped)
    (swapped / "scan_03.npy").rename(swapped / "t.npy")
    (swapped / "scan_07.npy").rename(swapped / "scan_03.npy")
    (swapped / "t.npy").rename(swapped / "scan_07.npy")
    assert _extrinsic(cam, [swapped], [swapped], tmp_path / "T2.yaml") == 0  # folders, as for intrinsics
    err = capsys.readouterr().err
    assert "2 view(s) fit far worse than the others" in err and "scan_03.npy" in err and "scan_07.npy" in err


def test_a_square_in_centimetres_is_refused(lidar_views, tmp_path, capsys):
    root, cam, pair, _ = lidar_views
    assert main(["calibrate", "extrinsic", "--camera", str(cam), "--images", str(pair), "--clouds", str(pair),
                 "--board", "7x5", "--square", "10", "--out", str(tmp_path / "T.yaml")]) == 2
    assert "--square must be between 1e-05 and 1 metres, got 10.0 (metres, not mm or cm?)" in capsys.readouterr().err
    assert not (tmp_path / "T.yaml").exists()


def test_a_missing_or_misspelled_distortion_is_refused(tmp_path):
    text = (DATA / "d435i_rig.yaml").read_text()
    assert calib_io.read_rig(DATA / "d435i_rig.yaml").color.dist.any()
    bad = tmp_path / "rig.yaml"
    bad.write_text(text.replace("distortion_coefficients:", "distortion:", 1))
    with pytest.raises(FileFormatError, match=r"field 'color.distortion_coefficients' is missing \(found 'distortion': misspelled\?\)"):
        calib_io.read_rig(bad)
    cam = tmp_path / "cam.yaml"
    calib_io.write_camera(cam, calib_io.thesis_p2_d2())
    (tmp_path / "cam_bad.yaml").write_text(cam.read_text().replace("distortion_coefficients", "dist_coeffs"))
    with pytest.raises(FileFormatError, match=r"'distortion_coefficients' is missing \(found 'dist_coeffs'"):
        calib_io.read_camera(tmp_path / "cam_bad.yaml")


@pytest.mark.parametrize("edit, words", [
    (lambda K: K.__setitem__((0, 0), 1.93), "fx = 1.93 px for a 640x480 image"),
    (lambda K: K.__setitem__((0, 2), 3199.0), "principal point (3199"),
    (lambda K: K.__setitem__((0, 1), 500.0), "skew 500 px"),
])
def test_camera_values_no_camera_has_are_refused(tmp_path, edit, words):
    import yaml

    doc = yaml.safe_load((DATA / "d435i_rig.yaml").read_text())
    K = np.array(doc["color"]["camera_matrix"], float)
    edit(K)
    doc["color"]["camera_matrix"] = K.tolist()
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(FileFormatError, match="color camera: " + words.replace("(", r"\(")):
        calib_io.read_rig(p)


def test_photos_keep_the_sensors_orientation_and_unreadable_formats_are_named(tmp_path, capsys):
    from PIL import Image

    a = np.zeros((48, 64), np.uint8)
    a[:10, :10] = 255
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[274] = 6  # "rotate 90 degrees to display": a phone held upright
    im.save(tmp_path / "upright.jpg", exif=exif)
    assert _read_image(tmp_path / "upright.jpg").shape == (48, 64)  # the sensor's grid, not the display's
    (tmp_path / "IMG_0001.HEIC").write_bytes(b"\x00\x00\x00\x18ftypheic")
    assert main(["calibrate", "intrinsics", str(tmp_path), "--board", "9x6", "--square", "0.025",
                 "--out", str(tmp_path / "cam.yaml")]) == 2  # one image, no board: too few views
    err = capsys.readouterr().err
    assert "1 photo(s) left out (e.g. IMG_0001.HEIC): OpenCV cannot read .heic files" in err


def test_text_point_files_with_headers_and_other_separators(tmp_path):
    want = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    for name, text in (("a.csv", "x,y,z\n1,2,3\n4,5,6\n"), ("b.csv", "1;2;3\n4;5;6\n"), ("c.txt", "1,2,3\n4,5,6\n"),
                       ("d.xyz", "# scan 7\nx y z intensity\n1 2 3 9\n4 5 6 9\n")):
        (tmp_path / name).write_text(text)
        assert load_points(tmp_path / name).tolist() == want, name


def test_calibrate_rig_joins_cameras_and_transform_into_what_fuse_reads(tmp_path, capsys):
    out = tmp_path / "rig.yaml"
    assert main(["calibrate", "rig", "--color", str(DATA / "d435i_color_P2_D2.yaml"), "--depth",
                 str(DATA / "d435i_depth_assumed.yaml"), "--T", str(DATA / "d435i_T_depth_to_color.yaml"),
                 "--out", str(out)]) == 0
    assert "baseline 1.48 cm" in capsys.readouterr().out
    rig, ref = calib_io.read_rig(out), CameraRig.thesis_d435i()
    assert np.allclose(rig.color.K, ref.color.K) and np.allclose(rig.depth.K, ref.depth.K)
    assert np.allclose(rig.T_depth_to_color, ref.T_depth_to_color, atol=1e-9)
    assert main(["calibrate", "rig", "--color", str(DATA / "d435i_color_P2_D2.yaml"), "--depth",
                 str(DATA / "d435i_depth_assumed.yaml"), "--identity", "--out", str(out)]) == 2  # kept
    assert "already exists" in capsys.readouterr().err
    # a camera file given as a rig says what it is and how to make one
    with pytest.raises(FileFormatError, match="this is one camera's calibration.*leafkit calibrate rig"):
        calib_io.read_rig(DATA / "d435i_color_P2_D2.yaml")
