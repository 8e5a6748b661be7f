"""``leafkit calibrate``: intrinsics and extrinsic on synthetic views written by ``calibrate synth``."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from leafkit import calib_io, cli
from leafkit import calibration as cal


@pytest.fixture(scope="module")
def synth_boards(tmp_path_factory):
    out = tmp_path_factory.mktemp("boards")
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "15", "--seed", "2"]) == 0
    return out


@pytest.fixture(scope="module")
def synth_lidar(tmp_path_factory):
    out = tmp_path_factory.mktemp("lidar")
    assert cli.main(["calibrate", "synth", "--lidar", "--out", str(out), "--n", "8", "--seed", "4"]) == 0
    return out


def test_synth_writes_truth_marked_synthetic(synth_boards):
    truth = json.loads((synth_boards / "truth.json").read_text())
    assert truth["synthetic"] is True and len(truth["views"]) == 15
    assert truth["camera"]["camera_matrix"] == calib_io.THESIS_P2.tolist()
    img = cv2.imread(str(synth_boards / truth["views"][0]["image"]), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (480, 640)


def test_intrinsics_cli_json(synth_boards, tmp_path, capsys):
    (tmp_path / "junk.png").write_bytes(b"not an image")
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 120, np.uint8))
    out = tmp_path / "cam.yaml"
    rc = cli.main(
        [
            "calibrate",
            "intrinsics",
            str(synth_boards),
            str(blank),
            str(tmp_path / "junk.png"),
            "--board",
            "9x6",
            "--square",
            "0.025",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    p2 = calib_io.thesis_p2_d2()
    assert abs(res["fx"] / p2.fx - 1) < 0.005 and abs(res["fy"] / p2.fy - 1) < 0.005
    assert abs(res["cx"] - p2.cx) < 2 and abs(res["cy"] - p2.cy) < 2 and res["rms_px"] < 0.3
    assert len(res["dist"]) == 5 and len(res["views_used"]) == 15
    reasons = {r["view"]: r["reason"] for r in res["views_rejected"]}
    assert set(reasons) == {str(blank), str(tmp_path / "junk.png")}
    assert "not an image" in reasons[str(tmp_path / "junk.png")]
    # the file is what OpenCV's calibration sample writes, and OpenCV reads it
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert fs.getNode("camera_matrix").mat()[0, 0] == pytest.approx(res["fx"])
    assert fs.getNode("avg_reprojection_error").real() == pytest.approx(res["rms_px"])
    assert int(fs.getNode("nframes").real()) == 15
    assert fs.getNode("per_view_reprojection_errors").mat().shape == (15, 1)


def test_intrinsics_cli_bad_input(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 120, np.uint8))
    rc = cli.main(
        [
            "calibrate",
            "intrinsics",
            str(blank),
            "--board",
            "9x6",
            "--square",
            "0.025",
            "--out",
            str(tmp_path / "c.yaml"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "not found in any" in err and "Traceback" not in err
    assert not (tmp_path / "c.yaml").exists()
    rc = cli.main(["calibrate", "intrinsics", str(blank), "--board", "9by6", "--square", "0.025", "--out", "x.yaml"])
    assert rc == 2 and "--board" in capsys.readouterr().err
    rc = cli.main(["calibrate", "intrinsics", str(blank), "--board", "9x6", "--square", "-1", "--out", "x.yaml"])
    assert rc == 2 and "--square" in capsys.readouterr().err
    rc = cli.main(
        [
            "calibrate",
            "intrinsics",
            str(tmp_path / "missing.png"),
            "--board",
            "9x6",
            "--square",
            "0.02",
            "--out",
            "x.yaml",
        ]
    )
    assert rc == 2 and "missing.png" in capsys.readouterr().err


def test_extrinsic_cli(synth_lidar, tmp_path, capsys):
    truth = json.loads((synth_lidar / "truth.json").read_text())
    cam = tmp_path / "cam.yaml"
    calib_io.thesis_p2_d2().to_file(cam)
    images = [str(synth_lidar / v["image"]) for v in truth["views"]]
    clouds = [str(synth_lidar / v["cloud"]) for v in truth["views"]]
    out = tmp_path / "T.yaml"
    rc = cli.main(
        [
            "calibrate",
            "extrinsic",
            "--camera",
            str(cam),
            "--images",
            *images,
            "--clouds",
            *clouds,
            "--board",
            "7x5",
            "--square",
            "0.1",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    T_true = np.array(truth["T_lidar_to_camera"])
    T = calib_io.read_transform(out, field="T_sensor_to_camera")
    np.testing.assert_allclose(T, res["T_sensor_to_camera"])
    rot, trans = cal.transform_error(T, T_true)
    assert rot < 0.5 and trans < 0.01
    assert len(res["views_used"]) == 8 and res["views_rejected"] == []
    rc = cli.main(
        [
            "calibrate",
            "extrinsic",
            "--camera",
            str(cam),
            "--images",
            *images[:3],
            "--clouds",
            *clouds[:2],
            "--board",
            "7x5",
            "--square",
            "0.1",
            "--out",
            str(out),
        ]
    )
    assert rc == 2 and "pair up" in capsys.readouterr().err


def test_console_script_reports_bad_file_in_one_line(tmp_path):
    bad = tmp_path / "cam.yaml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 640\n")
    img = tmp_path / "i.png"
    cv2.imwrite(str(img), np.zeros((480, 640), np.uint8))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "leafkit",
            "calibrate",
            "extrinsic",
            "--camera",
            str(bad),
            "--images",
            str(img),
            "--clouds",
            str(img),
            "--board",
            "7x5",
            "--square",
            "0.1",
            "--out",
            str(tmp_path / "T.yaml"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cam.yaml" in lines[0] and "camera_matrix" in lines[0]
