"""Camera rigs other than the thesis's D435i at 640x480: other stream sizes, lenses, extrinsics, bad rigs.

Independent references: ``cv2.projectPoints`` / ``cv2.undistortPoints`` for where depth points land in
the colour image, and the synthetic renderer's truth (boxes, rolling angles) for the whole command.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from leafkit import calib_io
from leafkit.camera import CameraModel, CameraRig, make_transform, rotation_about
from leafkit.cli import main
from leafkit.errors import FileFormatError, InvalidParameter
from leafkit.fusion.points import depth_in_metres, points_in_boxes

THESIS = CameraRig.thesis_d435i()


def hd_rig() -> CameraRig:
    """Colour 1280x720 with the thesis lens (D2), depth 848x480: common D435 stream modes."""
    color = CameraModel([[910.0, 0, 641.5], [0, 910.0, 362.3], [0, 0, 1]], THESIS.color.dist, (1280, 720))
    depth = CameraModel([[424.0, 0, 423.5], [0, 424.0, 239.5], [0, 0, 1]], [], (848, 480))
    return CameraRig(color, depth, THESIS.T_depth_to_color)


def odd_rig() -> CameraRig:
    """Rational (8-coefficient) colour lens, distorted depth camera, another baseline and rotation."""
    color = THESIS.color.replace(dist=[0.3, -0.1, 0.001, -0.0005, 0.02, 0.6, -0.05, 0.01])
    depth = THESIS.depth.replace(dist=[-0.05, 0.02, 0.001, 0.0005, 0.0])
    return CameraRig(color, depth, make_transform(rotation_about([0.3, 1, 0.1], 3.0), [0.05, -0.01, 0.004]))


def cv2_box_indices(depth_m, box, rig, max_depth=1.0):
    """Flat depth-pixel indices whose point lands in ``box``, by OpenCV alone."""
    H, W = depth_m.shape
    v, u = np.mgrid[0:H, 0:W]
    px = np.stack([u, v], -1).reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    dd = rig.depth.dist if rig.depth.dist.size else None
    n = cv2.undistortPoints(px, rig.depth.K, dd, criteria=crit).reshape(-1, 2)
    z = depth_m.reshape(-1)
    keep = np.flatnonzero(np.isfinite(z) & (z > 0) & (z <= max_depth))
    P = np.c_[n[keep] * z[keep, None], z[keep]]
    T = rig.T_depth_to_color
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    cd = rig.color.dist if rig.color.dist.size else None
    uv = cv2.projectPoints(P, rvec, T[:3, 3], rig.color.K, cd)[0].reshape(-1, 2)
    inb = (uv[:, 0] >= box[0] - 0.5) & (uv[:, 0] < box[2] - 0.5) & (uv[:, 1] >= box[1] - 0.5) & (uv[:, 1] < box[3] - 0.5)
    return keep[inb], uv[inb]


@pytest.mark.parametrize("make", [hd_rig, odd_rig])
def test_box_points_match_opencv_for_other_rigs(make):
    rig = make()
    rng = np.random.default_rng(3)
    H, W = rig.depth.height, rig.depth.width
    depth = 0.4 + 0.4 * rng.random((H, W))
    cw, ch = rig.color.size
    boxes = np.array([[0, 0, 60, 40], [cw - 50, ch - 40, cw, ch], [cw / 2 - 30, ch / 2 - 20, cw / 2 + 30, ch / 2 + 20]])
    for b, bp in zip(boxes, points_in_boxes(depth, boxes, rig), strict=True):
        idx, uv = cv2_box_indices(depth, b, rig)
        assert idx.size > 0
        assert np.array_equal(bp.index, idx)
        assert np.abs(bp.uv - uv).max() < 1e-3  # cv2 re-orthonormalizes R and iterates the undistortion


def test_points_past_the_lens_fold_are_not_put_in_boxes():
    # a colour lens whose polynomial folds back at r^2 = 1.25, behind a depth camera with a wider view:
    # far off-axis points would be folded by the model into the image, where the lens never shows them
    color = CameraModel([[400.0, 0, 319.5], [0, 400.0, 239.5], [0, 0, 1]], [-0.6, 0.3, 0, 0, -0.08], (640, 480))
    depth_cam = CameraModel([[200.0, 0, 319.5], [0, 200.0, 239.5], [0, 0, 1]], [], (640, 480))
    rig = CameraRig(color, depth_cam, np.eye(4))
    assert color.max_valid_r2 < 1.3
    depth = np.full((480, 640), 0.5)
    P = depth_cam.depth_to_points(depth)
    uv, valid = color.project(P, return_valid=True)
    box = np.array([150.0, 90.0, 170.0, 110.0])
    inb = (uv[:, 0] >= box[0] - 0.5) & (uv[:, 0] < box[2] - 0.5) & (uv[:, 1] >= box[1] - 0.5) & (uv[:, 1] < box[3] - 0.5)
    assert (inb & ~valid).sum() > 100  # the model does fold points into this box
    bp = points_in_boxes(depth, [box], rig, max_depth=2.0)[0]
    assert np.array_equal(bp.index, np.flatnonzero(inb & valid))
    r2 = (bp.points[:, 0] ** 2 + bp.points[:, 1] ** 2) / bp.points[:, 2] ** 2
    assert r2.max() < color.max_valid_r2


@pytest.fixture(scope="module")
def hd_dataset(tmp_path_factory):
    synth = pytest.importorskip("leafkit.synth")
    from leafkit.io.dataset import write_frame

    rig = hd_rig()
    root = tmp_path_factory.mktemp("hd")
    for seed in range(9201, 9231):
        f = synth.render_frame(seed, rig=rig, noise=False)
        if len(f.boxes()) >= 3:
            break
    write_frame(root, "test", "f0", f.rgb, f.depth_mm, f.boxes(), truth=f.truth)
    rig.to_file(root / "rig.yaml")
    return root, f, rig


def test_fuse_cli_on_an_hd_rig_frame_equals_the_library_with_the_truth_boxes(hd_dataset, capsys, tmp_path):
    root, f, rig = hd_dataset
    frame = str(root / "images" / "test" / "f0.png")
    assert f.rgb.shape[:2] == (720, 1280) and f.depth_mm.shape == (480, 848)
    outs = []
    for extra in ([], ["--rig", str(root / "rig.yaml")]):
        assert main(["fuse", frame, "--boxes", "truth", "--json", *extra]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    assert outs[0]["leaves"] == outs[1]["leaves"]
    targets = [lf for lf in f.truth["leaves"] if lf["target"]]
    from leafkit.fusion import fuse
    from leafkit.io.dataset import read_depth_png

    ref = fuse(read_depth_png(root / "depth" / "test" / "f0.png"), f.boxes(), rig)
    for t, e, want in zip(targets, outs[0]["leaves"], ref, strict=True):
        b = e["box"]
        assert b == [float(x) for x in t["box"]]
        assert 0 <= b[0] < b[2] <= 1280 and 0 <= b[1] < b[3] <= 720  # colour-image pixels
        assert e["status"] == want.status
        if want.ok:
            assert np.allclose(e["angles_deg"], want.angles_deg)


@pytest.mark.parametrize("make", [hd_rig, odd_rig])
def test_other_rigs_estimate_the_synthetic_rolling_angles(make):
    """Scored as the accuracy checks score the thesis rig (tests/test_fusion_synthetic.py: candidate
    leaves, measurable parts, each part against its box's angles), noise-free, seeds 9201-9208.
    The thesis rig on the same seeds: 19 parts, RMSE 0.37 deg, median 0.05 deg given the right cluster;
    the HD rig 25 parts, 1.66 deg; the odd rig 14 parts, 1.62 deg."""
    synth = pytest.importorskip("leafkit.synth")
    from leafkit.fusion import fuse
    from leafkit.fusion.synthetic import MEASURABLE, segment_errors, select_leaves, summarize

    rig = make()
    rows = []
    for seed in range(9201, 9209):
        f = synth.render_frame(seed, rig=rig, noise=False)
        leaves = select_leaves(f.truth)
        if leaves:
            est = fuse(f.depth_mm, [lf["box"] for lf in leaves], rig)
            rows += segment_errors(f.depth_leaf, leaves, est, frame=seed, depth_segment=f.depth_segment, **MEASURABLE)
    s = summarize(rows)
    assert s["segments"] >= 10 and s["unmatched"] == 0
    assert s["cluster_is_leaf_rate"] >= 0.7
    assert s["right_cluster"]["median_abs_deg"] <= 0.5 and s["all"]["rmse_deg"] <= 4.0, s


def test_fuse_refuses_a_rig_of_another_image_size(hd_dataset, capsys, tmp_path):
    root, _, _ = hd_dataset
    frame = str(root / "images" / "test" / "f0.png")
    # the colour image (1280x720) and the rig's colour camera (640x480) disagree; the depth sizes agree,
    # so without the check every box would be read in the wrong camera
    other = CameraRig(THESIS.color, hd_rig().depth, THESIS.T_depth_to_color)
    other.to_file(tmp_path / "r1.yaml")
    # and a rig whose depth camera disagrees with the depth image (640x480 against 848x480)
    CameraRig(hd_rig().color, THESIS.depth, THESIS.T_depth_to_color).to_file(tmp_path / "r2.yaml")
    for name, words in (("r1.yaml", ("colour image is 1280x720", "640x480")),
                        ("r2.yaml", ("depth image is 848x480", "640x480"))):
        assert main(["fuse", frame, "--boxes", "truth", "--json", "--rig", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("leafkit fuse: error:")
        assert all(w in err for w in words) and name in err


def test_fuse_refuses_depth_in_whole_metres(hd_dataset, capsys, tmp_path):
    from leafkit.io.dataset import write_frame

    _, f, rig = hd_dataset
    root = tmp_path / "m"
    metres = np.rint(f.depth_mm / 1000.0).astype(np.uint16)  # 0, 1 (2, 3): metres where millimetres belong
    write_frame(root, "test", "f0", f.rgb, metres, f.boxes(), truth=f.truth)
    rig.to_file(root / "rig.yaml")
    assert main(["fuse", str(root / "images" / "test" / "f0.png"), "--boxes", "truth"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "median" in err and "millimetres" in err and "f0.png" in err


def test_depth_in_metres_unit_mistakes():
    d_m = np.full((48, 64), 0.6)
    assert np.allclose(depth_in_metres((d_m * 1000).astype(np.uint16)), 0.6)
    with pytest.raises(InvalidParameter, match="whole metres"):
        depth_in_metres(np.rint(d_m + 0.5).astype(np.uint16))  # metres as uint16 (1) -> 1 mm
    with pytest.raises(InvalidParameter, match="depth_scale=0.001"):
        depth_in_metres(d_m * 1000)  # millimetres as float
    assert np.allclose(depth_in_metres(np.full((48, 64), 2, np.uint16), depth_scale=1.0), 2.0)


def test_read_rig_refuses_a_translation_in_millimetres(tmp_path):
    T = THESIS.T_depth_to_color.copy()
    T[:3, 3] *= 1000  # 14.8 "m": the 14.8 mm baseline written in millimetres
    doc = yaml.safe_load(open(calib_io.write_rig(tmp_path / "ok.yaml", THESIS)))
    doc["T_depth_to_color"] = T.tolist()
    (tmp_path / "mm.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(FileFormatError, match="millimetres"):
        CameraRig.from_file(tmp_path / "mm.yaml")
    calib_io.write_transform(tmp_path / "T.yaml", T)
    with pytest.raises(FileFormatError, match="millimetres"):
        calib_io.read_transform(tmp_path / "T.yaml")
    assert CameraRig.from_file(tmp_path / "ok.yaml").T_depth_to_color[0, 3] == pytest.approx(0.0147790554911)


@pytest.mark.parametrize("mutate, word", [
    (lambda d: d.pop("depth"), "depth"),
    (lambda d: d["color"].pop("camera_matrix"), "camera_matrix"),
    (lambda d: d.__setitem__("T_depth_to_color", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]]), "rigid"),
    (lambda d: d.__setitem__("T_depth_to_color", [[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]), "rigid"),
    (lambda d: d.__setitem__("T_depth_to_color", [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "rigid"),
    (lambda d: d["color"]["camera_matrix"][0].__setitem__(0, -612.0), "focal"),
    (lambda d: d["depth"].__setitem__("image_width", -848), "image_width"),
])
def test_bad_rig_files_give_one_line(tmp_path, capsys, mutate, word):
    doc = yaml.safe_load(open(calib_io.write_rig(tmp_path / "ok.yaml", THESIS)))
    mutate(doc)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    assert main(["synth", "--n", "2", "--workers", "1", "--rig", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and word in err and "bad.yaml" in err
    assert not (tmp_path / "o").exists()
