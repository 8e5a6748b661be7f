"""Bad input to the Python API: a LeafkitError naming it, not a numpy traceback, a hang or a wrong answer."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.errors import InvalidParameter


@pytest.fixture(scope="module")
def frame():
    synth = pytest.importorskip("leafkit.synth")
    f = synth.render_frame(7)
    return f, f.boxes()[:2], CameraRig.thesis_d435i()


def test_fuse_refuses_depth_in_the_wrong_unit_or_type(frame):
    from leafkit.fusion import fuse

    f, boxes, rig = frame
    depth_m = f.depth_mm.astype(np.float64) / 1000
    ok = fuse(depth_m, boxes, rig)
    assert all(e.ok for e in ok)
    with pytest.raises(InvalidParameter, match=r"median of .* m, more than a depth camera sees .* depth_scale=0.001"):
        fuse(f.depth_mm.astype(np.float32), boxes, rig)  # millimetres as float, read as metres
    with pytest.raises(InvalidParameter, match=r"is depth_scale=1.0 right"):
        fuse(f.depth_mm, boxes, rig, depth_scale=1.0)
    with pytest.raises(InvalidParameter, match="depth must be numbers"):
        fuse(f.depth_mm > 0, boxes, rig)
    # the same frame in millimetres with the scale said is the metre result
    again = fuse(f.depth_mm.astype(np.float32), boxes, rig, depth_scale=0.001)
    assert [e.angles_deg.round(6).tolist() for e in again] == [e.angles_deg.round(6).tolist() for e in ok]


@pytest.mark.parametrize("kwargs, needle", [
    ({"rig": None}, "rig must be a leafkit.camera.CameraRig"),
    ({"rig": "color"}, "rig must be a leafkit.camera.CameraRig"),
    ({"params": "x"}, "params must be a FusionParams"),
    ({"boxes": np.zeros(8)}, "boxes must be an (N, 4) xyxy array"),
    ({"boxes": [[1, 2, 3, "a"]]}, "array of xyxy pixel numbers"),
    ({"workers": 2.7}, "workers must be an integer"),
    ({"workers": "a"}, "workers must be an integer"),
    ({"reference": "y"}, "reference must be a direction of 3 finite numbers"),
    ({"reference": (0, 0, 0)}, "reference must be a direction"),
    ({"random_state": -1}, "random_state must be an integer"),
    ({"random_state": "a"}, "random_state must be an integer"),
    ({"max_components": 8.5}, "max_components must be an integer"),
])
def test_fuse_names_bad_arguments(frame, kwargs, needle):
    from leafkit.fusion import fuse

    f, boxes, rig = frame
    args = {"depth": f.depth_mm, "boxes": boxes, "rig": rig} | kwargs
    with pytest.raises(InvalidParameter) as ei:
        fuse(args.pop("depth"), args.pop("boxes"), args.pop("rig"), **args)
    assert needle in str(ei.value)


def test_whole_float_counts_and_an_array_reference_are_taken(frame):
    from leafkit.fusion import FusionParams, fuse

    p = FusionParams(fit_samples=2000.0, max_components=8.0, reference=np.array([0, 1, 0]))
    assert (p.fit_samples, p.max_components, p.reference) == (2000, 8, (0.0, 1.0, 0.0))
    assert isinstance(p.fit_samples, int) and p == FusionParams()  # the defaults, spelt otherwise
    f, boxes, rig = frame
    a = fuse(f.depth_mm, boxes, rig, fit_samples=2000.0)  # numpy took 2000.0 as a count and failed before
    b = fuse(f.depth_mm, boxes, rig)
    assert [e.angles_deg.tolist() for e in a] == [e.angles_deg.tolist() for e in b]


def test_fuse_takes_one_box_and_params_as_a_dict(frame):
    from leafkit.fusion import FusionParams, fuse

    f, boxes, rig = frame
    one = fuse(f.depth_mm, boxes[0], rig)  # a single box of four numbers
    assert len(one) == 1 and one[0].ok
    a = fuse(f.depth_mm, boxes, rig, params={"eps": 0.01})
    b = fuse(f.depth_mm, boxes, rig, params=FusionParams(eps=0.01))
    assert [e.angles_deg.tolist() for e in a] == [e.angles_deg.tolist() for e in b]


def test_estimate_leaf_wants_n_by_3_points():
    from leafkit.fusion import estimate_leaf

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.05, 0.05, (1600, 2))
    leaf = np.c_[xy[:, 0], 0.3 + 0.0 * xy[:, 1], 0.5 + xy[:, 1]]  # a horizontal patch below the camera
    assert estimate_leaf(leaf).ok
    with pytest.raises(InvalidParameter, match=r"points must be an \(N, 3\) array, got shape \(3, 1600\)"):
        estimate_leaf(leaf.T)
    with pytest.raises(InvalidParameter, match=r"normals must have one row per point \(1600\), got 5"):
        estimate_leaf(leaf, normals=np.zeros((5, 3)))
    with pytest.raises(InvalidParameter, match="viewpoint must be 3 finite coordinates"):
        estimate_leaf(leaf, viewpoint="o")
    same = estimate_leaf(np.zeros((100, 3)))
    assert same.status == "empty" and "one place" in same.reason


@pytest.mark.parametrize("kwargs, needle", [
    ({"plant_spacing": (0.0, 0.0)}, "plant_spacing must be lengths in metres > 0"),  # looped for ever
    ({"leaf_length": (400, 750)}, "leaf_length is in metres, got (400, 750) (millimetres?)"),
    ({"row_distance": (0.62, 0.42)}, "low <= high"),
    ({"segment_probs": (0.5, 0.5)}, "segment_probs must be 3 probabilities"),
    ({"segment_probs": (0.5, 0.5, 0.5)}, "add up to 1"),
    ({"n_rows": 0}, "n_rows must be an integer"),
    ({"n_rows": 2.5}, "n_rows must be an integer"),
    ({"stalk_height": (float("nan"), 2.0)}, "stalk_height"),
    ({"roll_sd": -5}, "roll_sd"),
    ({"leaf_width": 0.07}, "leaf_width must be a (low, high) pair"),
])
def test_scene_parameters_are_checked(kwargs, needle):
    from leafkit.synth.scene import SceneParams

    with pytest.raises(InvalidParameter) as ei:
        SceneParams(**kwargs)
    assert needle in str(ei.value)


def test_render_frame_takes_scene_parameters_as_a_dict_and_checks_the_rig():
    synth = pytest.importorskip("leafkit.synth")
    from leafkit.synth.scene import SceneParams, as_scene_params

    assert as_scene_params({"n_rows": 1}) == SceneParams(n_rows=1)
    with pytest.raises(InvalidParameter, match="scene parameters must be a SceneParams or a dict"):
        as_scene_params("x")
    with pytest.raises(InvalidParameter, match="unknown"):
        synth.render_frame(1, params={"no_such": 1})
    with pytest.raises(InvalidParameter, match="rig must be a leafkit.camera.CameraRig"):
        synth.render_frame(1, rig="x")


def test_depth_to_points_refuses_a_millimetre_image():
    from leafkit.camera import CameraModel

    cam = CameraModel([[385.0, 0, 320], [0, 385.0, 240], [0, 0, 1]], None, (640, 480))
    mm = np.full((480, 640), 500, np.uint16)
    with pytest.raises(InvalidParameter, match=r"depth_m must be float metres, got a uint16 image \(millimetres"):
        cam.depth_to_points(mm)
    pts = cam.depth_to_points(mm / 1000.0)
    assert np.allclose(pts[:, 2], 0.5)


def test_chessboard_images_in_other_ranges():
    from leafkit import calibration as cal
    from leafkit.camera import CameraModel

    cam = CameraModel([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], None, (640, 480))
    board = cal.Chessboard(7, 5, 0.03)
    T = cal.random_board_poses(cam, board, 1, rng=3)[0]
    gray = cal.render_chessboard(cam, board, T, rng=3)
    ref = cal.detect_chessboard(gray, board)
    assert ref.found
    bgr01 = np.repeat(gray[..., None], 3, axis=2).astype(np.float32) / 255.0  # colour floats in 0..1
    got = cal.detect_chessboard(bgr01, board)
    assert got.found and np.abs(got.corners - ref.corners).max() < 0.05
    with pytest.raises(InvalidParameter, match="values up to .*scale a 16-bit image"):
        cal.detect_chessboard(gray.astype(np.uint16) * 256, board)
    with pytest.raises(InvalidParameter, match="one path"):
        cal.calibrate_intrinsics("/data/boards/a.png", board)
    with pytest.raises(InvalidParameter, match="one image of shape"):
        cal.calibrate_intrinsics(gray, board)
    with pytest.raises(InvalidParameter, match="min_parallel_angle_deg"):
        cal.calibrate_intrinsics([gray] * 3, board, min_parallel_angle_deg=float("nan"))
    with pytest.raises(InvalidParameter, match="board must be a leafkit.calibration.Chessboard"):
        cal.calibrate_intrinsics([gray] * 3, None)


def test_detector_settings_are_checked(tmp_path):
    torch = pytest.importorskip("torch")
    from leafkit.detect.infer import Detector, save_checkpoint
    from leafkit.detect.model import build_model

    torch.manual_seed(0)
    model = build_model("yolov3-tiny", 1, [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)], 0.25, img_size=64)
    path = save_checkpoint(tmp_path / "m.pt", model, {"synthetic": True})
    for kw, needle in [({"conf_threshold": 1.5}, "conf_threshold"), ({"conf_threshold": "0.5"}, "conf_threshold"),
                       ({"iou_threshold": 1.5}, "iou_threshold"), ({"max_det": 0}, "max_det"),
                       ({"img_size": -32}, "img_size"), ({"names": "leaf"}, "names must be a list"),
                       ({"bogus": 1}, "unexpected keyword")]:
        with pytest.raises(InvalidParameter) as ei:
            Detector.load(path, **kw)
        assert needle in str(ei.value), (kw, str(ei.value))
    det = Detector.load(path)
    assert det.iou_threshold == 0.45  # a checkpoint without a training configuration: Darknet's NMS
    trained = save_checkpoint(tmp_path / "t.pt", model, {"synthetic": True, "config": {"nms_iou": 0.6}})
    assert Detector.load(trained).iou_threshold == 0.6  # the NMS it was trained and evaluated with
    assert Detector.load(trained, iou_threshold=0.3).iou_threshold == 0.3
    img = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(InvalidParameter, match=r"conf_threshold must be a number in \[0, 1\)"):
        det.predict(img, conf_threshold=50)
    with pytest.raises(InvalidParameter, match="use predict for one"):
        det.predict_batch(img)
    assert len(det.predict_batch(im for im in [img, img])) == 2  # a generator of images


def test_sampling_counts_and_holes_are_whole_numbers(tmp_path):
    from leafkit.device.link import EndEffector
    from leafkit.device.run import run_samples
    from leafkit.device.samplelog import SampleLog

    ee = EndEffector(f"sim://?state={tmp_path / 'dev.json'}")
    log = SampleLog(tmp_path / "s.sqlite")
    with pytest.raises(InvalidParameter, match="samples must be an integer"):
        run_samples(ee, log, 2.7)
    for bad in (-1, 0, 21, "a", None):
        with pytest.raises(InvalidParameter, match="hole must be an integer from 1 to 20"):
            ee.punch(bad)
    assert log.samples() == []  # nothing was logged or punched


def test_batch_takes_one_path_as_one_input(tmp_path):
    synth = pytest.importorskip("leafkit.synth")
    from leafkit import batch
    from leafkit.io.dataset import write_frame

    f = synth.render_frame(7)
    write_frame(tmp_path / "ds", "test", "f0", f.rgb, f.depth_mm, f.boxes(), truth=f.truth)
    one = batch.discover_frames(str(tmp_path / "ds"))
    assert [r.frame for r in one] == [r.frame for r in batch.discover_frames([tmp_path / "ds"])] and len(one) == 1
    with pytest.raises(InvalidParameter, match="batch inputs must be paths"):
        batch.discover_frames([None])


def test_point_cloud_headers_are_checked_against_the_file(tmp_path):
    from leafkit.errors import FileFormatError
    from leafkit.io.pointclouds import read_point_cloud, write_point_cloud

    pts = np.random.default_rng(0).normal(size=(50, 3))
    for suffix in (".ply", ".pcd"):
        for binary in (True, False):
            good = write_point_cloud(tmp_path / f"good{int(binary)}{suffix}", pts, binary=binary)
            assert np.allclose(read_point_cloud(good).points, pts, atol=1e-5)
    header_only = tmp_path / "h.pcd"  # open3d read 62 million garbage points from this
    header_only.write_text("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n")
    with pytest.raises(FileFormatError, match="no DATA line"):
        read_point_cloud(header_only)
    no_count = tmp_path / "n.pcd"
    no_count.write_text("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nDATA ascii\n1 2 3\n")
    with pytest.raises(FileFormatError, match="declares no point count"):
        read_point_cloud(no_count)
    data = (tmp_path / "good1.ply").read_bytes()
    short = tmp_path / "short.ply"
    short.write_bytes(data[: len(data) - 300])  # the last 25 points cut off
    with pytest.raises(FileFormatError, match=r"short.ply: .*vertex.*row 37: early end-of-file; truncated"):
        read_point_cloud(short)
    with pytest.raises(InvalidParameter, match="colors must be finite numbers in 0..1"):
        write_point_cloud(tmp_path / "c.ply", pts, colors=np.full((50, 3), np.nan))
    assert not (tmp_path / "c.ply").exists()


def test_numpy_scalars_are_numbers_and_nan_is_not():
    from leafkit.calibration import Chessboard
    from leafkit.fusion.gmeans import GMeans
    from leafkit.fusion.mixture import GaussianMixtureEM

    assert Chessboard(9, 6, np.float32(0.025)).square == pytest.approx(0.025)
    x = np.r_[np.random.default_rng(0).normal(20, 2, 300), np.random.default_rng(1).normal(60, 2, 300)][:, None]
    ref = GMeans(alpha=0.01).fit(x)
    assert GMeans(alpha=np.float32(0.01)).fit(x).n_clusters_ == ref.n_clusters_ == 2
    em = GaussianMixtureEM(n_components=2, tol=np.float32(1e-3)).fit(x)
    assert sorted(np.round(em.means_.ravel())) == [20.0, 60.0]
    for bad in (np.nan, np.inf, -1.0):
        with pytest.raises(InvalidParameter, match="reg_covar must be a number >= 0"):
            GaussianMixtureEM(n_components=2, reg_covar=bad).fit(x)
    with pytest.raises(InvalidParameter, match="alpha must be a significance level"):
        GMeans(alpha=True).fit(x)


def test_targets_take_numpy_coordinates_and_point_clouds_read_only_their_header(tmp_path, monkeypatch):
    from leafkit.device.run import Target
    from leafkit.io import pointclouds

    t = Target(np.float32(12.5), tuple(np.array([0.1, -0.2, 0.5])))
    assert t.leaf_angle_deg == 12.5 and t.grasp == pytest.approx((0.1, -0.2, 0.5))
    with pytest.raises(InvalidParameter, match="grasp point"):
        Target(grasp=(0.0, True, 1.0))
    pts = np.random.default_rng(2).normal(size=(5000, 3))
    path = pointclouds.write_point_cloud(tmp_path / "big.ply", pts)
    monkeypatch.setattr(type(path), "read_bytes", lambda self: pytest.fail("the whole file was read in Python"))
    assert np.allclose(pointclouds.read_point_cloud(path).points, pts)


def test_a_rig_with_its_translation_in_millimetres_is_refused(tmp_path):
    rig = CameraRig.thesis_d435i()
    T = np.array(rig.T_depth_to_color)
    T[:3, 3] *= 1000  # the D435i's 15 mm written as 15: every depth point 15 m off, fuse would find none
    with pytest.raises(InvalidParameter, match=r"puts the cameras 14\.78\d* m apart .*millimetres / 1000"):
        CameraRig(rig.color, rig.depth, T)
    T[:3, 3] /= 1000
    assert np.allclose(CameraRig(rig.color, rig.depth, T).T_depth_to_color, rig.T_depth_to_color)


def _calls():
    import torch

    from leafkit import evaluate, sizing
    from leafkit.detect.boxes import box_area, elementwise_iou
    from leafkit.fusion import estimate_normals
    from leafkit.fusion.points import points_in_boxes
    from leafkit.fusion.select import choose_cluster

    cam = CameraRig.thesis_d435i().color
    pts, lab = np.zeros((3, 3)), np.zeros(3, int)
    return [
        (lambda: cam.unproject([[1.0, 2.0]], "a"), "depth must be numbers"),
        (lambda: cam.depth_to_points(np.full((480, 640), "x")), "depth_m must be an image of float metres"),
        (lambda: cam.scaled("ab"), "size must be"),
        (lambda: cam.scaled((0, 480)), "size must be"),
        (lambda: estimate_normals("abc"), r"points must be an \(N, 3\) array of numbers"),
        (lambda: choose_cluster(pts, lab, viewpoint=(0, 0)), "viewpoint must be 3 finite coordinates"),
        (lambda: choose_cluster(pts, lab, size_power="a"), "size_power must be a number"),
        (lambda: points_in_boxes(np.zeros((480, 640)), [[0, 0, 9, 9]], CameraRig.thesis_d435i(), max_depth="a"),
         "max_depth must be a positive distance"),
        (lambda: evaluate.match_boxes([[0, 0, 1, 1]], [[0, 0, 1, 1]], iou_threshold=None), "iou_threshold"),
        (lambda: sizing.torque_grid(["a"], [1.0]), "frictions and masses must be numbers"),
        (lambda: elementwise_iou(torch.zeros(2, 4), torch.zeros(3, 4)), "matching rows"),
        (lambda: box_area(torch.zeros(3)), r"shape \(\.\.\., 4\)"),
    ]


@pytest.mark.parametrize("i", range(12))
def test_wrongly_typed_arguments_are_named_in_one_line(i):
    """Each was a raw ValueError, TypeError, IndexError or torch RuntimeError."""
    call, needle = _calls()[i]
    with pytest.raises(InvalidParameter, match=needle):
        call()


def test_a_single_number_is_a_torque_grid_of_one():
    from leafkit import sizing

    grid = sizing.torque_grid(0.5, [1.0, 2.0])
    assert grid.shape == (1, 2) and np.allclose(grid[0], [sizing.tray_torque(0.5, 1.0), sizing.tray_torque(0.5, 2.0)])


def test_group_labels_of_two_kinds_and_iterables_of_detections():
    from leafkit import evaluate
    from leafkit.detect.metrics import evaluate_detections

    with pytest.raises(InvalidParameter, match="groups must be labels of one kind"):
        evaluate.bootstrap_ci([1.0, 2.0, 3.0], [1.5, 2.0, 2.5], groups=[None, 1, 1])
    rng = np.random.default_rng(0)
    gt = [rng.uniform(0, 50, (3, 2)) for _ in range(4)]
    gt = [np.c_[g, g + 20] for g in gt]
    pred = [g + rng.normal(0, 3, g.shape) for g in gt]
    scores = [rng.uniform(0, 1, len(p)) for p in pred]
    lists = evaluate_detections(pred, scores, gt)
    gens = evaluate_detections((p for p in pred), iter(scores), (g for g in gt))  # a generator each
    assert 0 < lists.ap50 <= 1 and gens.ap50 == lists.ap50 and gens.recall == lists.recall
