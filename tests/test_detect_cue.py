"""The detector's depth cue (leafkit.detect.cue) and the rgbh input through data, model, CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.detect.cue import cue_sources, horizontality, image_cue, up_from_pose, up_from_truth, up_vector
from leafkit.errors import DataNotFound, InvalidParameter

RIG = CameraRig.thesis_d435i()


def _plane_depth(normal, point, cam=RIG.depth):
    """Depth image (m) of the plane n . p = n . point seen by ``cam`` (NaN where it is behind)."""
    rays = cam.rays(cam.pixel_grid(1).astype(float)).reshape(cam.height, cam.width, 3)
    n = np.asarray(normal, float)
    with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to the plane
        t = (n @ np.asarray(point, float)) / (rays @ n)
    z = t * rays[..., 2]
    return np.where((t > 0) & (z < 5), z, np.nan)


def test_a_tilted_plane_gives_255_times_the_cosine_to_the_vertical():
    # a plane tilted 35 deg about the camera's x axis, 0.6 m ahead (depth frame ~ colour frame)
    a = np.radians(35.0)
    n = np.array([0.0, np.cos(a), np.sin(a)])  # normal; the vertical is the camera's y axis
    d = _plane_depth(n, [0, 0, 0.6])
    h = horizontality(d, RIG)
    seen = h[40:-40, 40:-40]
    want = 255 * abs(np.cos(a))
    assert seen.size and np.median(np.abs(seen.astype(float) - want)) <= 1.0
    # another vertical: the plane's own normal gives 255, one at right angles 0
    R = np.asarray(RIG.T_depth_to_color)[:3, :3]
    assert np.median(horizontality(d, RIG, up=R @ n)[40:-40, 40:-40]) >= 254
    perp = R @ np.array([1.0, 0.0, 0.0])
    assert np.median(horizontality(d, RIG, up=perp)[40:-40, 40:-40]) <= 1


def test_the_coarse_cue_agrees_with_the_full_resolution_one():
    a = np.radians(20.0)
    d = _plane_depth([0.0, np.cos(a), np.sin(a)], [0, 0, 0.5])
    full = horizontality(d, RIG, stride=1)
    coarse = horizontality(d, RIG)  # every third depth pixel, resized to the colour image
    assert coarse.shape == full.shape == (480, 640)
    inner = (slice(60, -60), slice(60, -60))
    assert np.median(np.abs(coarse[inner].astype(int) - full[inner])) <= 1
    for bad in (0, 9, 2.5, "3"):
        with pytest.raises(InvalidParameter, match="stride"):
            horizontality(d, RIG, stride=bad)
    with pytest.raises(InvalidParameter, match="depth camera's shape"):
        horizontality(d[:100], RIG)


def test_no_depth_gives_zero_and_the_nearer_surface_wins():
    assert not horizontality(np.zeros((480, 640), np.uint16), RIG).any()
    far = _plane_depth([0, 0, 1.0], [0, 0, 0.9])  # a wall facing the camera: vertical, cue 0
    near = _plane_depth([0, 1.0, 0.0], [0, 0.05, 0])  # a horizontal floor 5 cm below the camera
    both = np.fmin(far, near)  # what a depth camera sees: the nearer of the two
    h = horizontality(both, RIG)
    # the floor covers the lower rows near the camera; the wall behind it must not show through
    floor_rows = h[400:470, 100:540]
    wall_rows = h[40:200, 100:540]
    assert np.median(floor_rows) >= 250 and np.median(wall_rows) <= 5


def test_cue_matches_the_truth_tilt_of_a_rendered_frame():
    """Independent reference: the renderer's own segment normals (tilt to the world vertical)."""
    from _rendered import rendered_frame, segment_interiors

    f = rendered_frame(5)
    h = horizontality(f.depth_mm, RIG, up_from_truth(f.truth)).astype(float) / 255
    errs = [np.median(h[m]) - np.cos(np.radians(s["tilt_deg"])) for s, m in segment_interiors(f)]
    assert len(errs) >= 5
    errs = np.abs(errs)
    # the coarse cue (stride 3, 3 px per cell) blurs a thin strip beside a nearer leaf: here one segment, 0.12
    assert np.median(errs) <= 0.01 and np.sum(errs > 0.05) <= 1 and np.max(errs) <= 0.15
    # the camera's -y axis is only the vertical of a level camera: this one is pitched
    pitch = f.truth["camera"]["pose"]["pitch_deg"]
    assert abs(pitch) > 3
    h_cam = horizontality(f.depth_mm, RIG).astype(float)
    assert np.mean(np.abs(h_cam - h * 255)) > 1.0


def test_up_vectors():
    assert np.allclose(up_vector(None), [0, -1, 0])
    assert np.allclose(up_vector([0, 0, 2]), [0, 0, 1])
    for bad in ([0, 0, 0], [1, 2], [np.nan, 0, 1], "up"):
        with pytest.raises(InvalidParameter, match="up must be"):
            up_vector(bad)
    # a camera looking along the world's +y, level: its -y axis (image up) is the world's +z
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # columns: camera x, y, z in the world
    assert np.allclose(up_from_pose(T), [0, -1, 0])
    assert up_from_truth({}) is None and up_from_truth(None) is None
    with pytest.raises(InvalidParameter):
        up_from_pose(np.eye(3))


def test_cue_sources_follow_the_dataset_layout(tmp_path):
    d, t, r = cue_sources(tmp_path / "images" / "test" / "a.jpg")
    assert d == tmp_path / "depth" / "test" / "a.png" and t == tmp_path / "truth" / "test" / "a.json"
    assert r == tmp_path / "rig.yaml"
    with pytest.raises(DataNotFound, match="dataset layout"):
        cue_sources(tmp_path / "a.png")
    (tmp_path / "images" / "test").mkdir(parents=True)
    with pytest.raises(DataNotFound, match="depth image .*a.png"):
        image_cue(tmp_path / "images" / "test" / "a.png")


# ------------------------------------------------------------------ the rgbh input


@pytest.fixture(scope="module")
def synth_set(tmp_path_factory):
    from leafkit.synth import ensure_dataset

    return ensure_dataset(tmp_path_factory.mktemp("cue") / "s", n=3, seed=2, split=(2, 1), progress=False)


def test_rgbh_dataset_adds_the_cue_as_a_fourth_channel(synth_set):
    from leafkit.detect.data import Augment, YoloDataset

    rgb = YoloDataset(synth_set, "train", 128, cache=False)
    ds = YoloDataset(synth_set, "train", 128, cache=False, input="rgbh")
    img, boxes, _ = ds.load(0)
    img3, boxes3, _ = rgb.load(0)
    assert img.shape == (128, 128, 4) and img3.shape == (128, 128, 3)
    assert np.array_equal(img[..., :3], img3) and np.allclose(boxes, boxes3)
    cue = ds.cue(0)
    # the fourth channel is the cue, resized as the colour is (640 x 480 -> 128 x 96, 16 px bands)
    assert np.array_equal(img[16:112, :, 3], cv2.resize(cue, (128, 96), interpolation=cv2.INTER_AREA))
    assert cue.shape == (480, 640) and cue.dtype == np.uint8 and 0 < (cue > 0).mean() < 1
    # the letterbox pads the cue with 0 (no surface), the colour with grey
    top = img[:5, :, :]
    assert (top[..., 3] == 0).all() and (top[..., :3] == 114).all()
    # brightness changes colour only; a flip mirrors the cue as well
    rng = np.random.default_rng(0)
    bright, _, _ = Augment(0.18, 0, 0, 0)(img, boxes, rng)
    assert np.array_equal(bright[..., 3], img[..., 3]) and not np.array_equal(bright[..., :3], img[..., :3])
    flipped, _, _ = Augment(0, 0, 0, 1.0)(img, boxes, rng)
    assert np.array_equal(flipped[..., 3], img[:, ::-1, 3])
    moved, _, _ = Augment(0, 0.12, 0.16, 0)(img, boxes, np.random.default_rng(3))
    assert moved.shape == img.shape


def test_rgbh_dataset_without_depth_is_refused_up_front(synth_set, tmp_path):
    import shutil

    from leafkit.detect.data import YoloDataset

    copy = tmp_path / "nodepth"
    shutil.copytree(synth_set, copy)
    victim = sorted((copy / "depth" / "train").glob("*.png"))[1]
    victim.unlink()
    YoloDataset(copy, "train", 128, input="rgb")  # colour only: fine
    with pytest.raises(DataNotFound, match=r"1 of the 2 .*" + victim.name):
        YoloDataset(copy, "train", 128, input="rgbh")
    with pytest.raises(InvalidParameter, match="input must be one of"):
        YoloDataset(copy, "train", 128, input="rgbd")


def test_rgbh_detector_needs_the_cue(synth_set):
    import torch

    from leafkit.detect.data import read_image
    from leafkit.detect.infer import Detector
    from leafkit.detect.model import build_model

    torch.manual_seed(0)
    model = build_model("yolov3-tiny", 1, None, 0.25, 1.0, 96, channels=4)
    det = Detector(model, 96, conf_threshold=0.001)
    assert det.input == "rgbh" and Detector(build_model("yolov3-tiny", 1, None, 0.25, 1.0, 96), 96).input == "rgb"
    img_path = sorted((synth_set / "images" / "train").glob("*.png"))[0]
    rgb = read_image(img_path)
    depth = cv2.imread(str(synth_set / "depth" / "train" / img_path.name), cv2.IMREAD_UNCHANGED)
    with pytest.raises(InvalidParameter, match="depth cue"):
        det.predict(rgb)
    with pytest.raises(InvalidParameter, match="uint8 channel"):
        det.predict(rgb, cue=np.zeros((10, 10), np.uint8))
    truth = json.loads((synth_set / "truth" / "train" / (img_path.stem + ".json")).read_text())
    cue = det.cue(depth, RIG, up_from_truth(truth))
    # the dataset's reading (depth PNG as float32 metres) gives the same cue but for rounding
    assert np.abs(image_cue(img_path, rgb.shape).astype(int) - cue).max() <= 1
    a = det.predict(rgb, cue=cue)
    b = det.predict(rgb, depth=depth, rig=RIG, up=up_from_truth(truth))
    assert len(a[0]) > 0 and np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # the cue matters to the network: another cue, other scores
    c = det.predict(rgb, cue=np.full_like(cue, 255))
    assert len(c[1]) != len(a[1]) or not np.allclose(c[1], a[1])
    # checkpoint and Darknet round trips: test_detect_facing.test_round_trips_keep_the_cue_channels
    with pytest.raises(InvalidParameter, match="channels must be 3"):
        build_model("yolov3-tiny", 1, None, 0.25, 1.0, 96, channels=1)


def test_rgbh_training_and_the_cli(synth_set, tmp_path, capsys):
    from leafkit import cli
    from leafkit.detect.infer import Detector
    from leafkit.detect.train import get_config, train

    assert get_config("quick").input == "rgbhv" and get_config("thesis").input == "rgb"
    with pytest.raises(InvalidParameter, match="input must be rgb, rgbh .* or rgbhv"):
        get_config("smoke", input="depth")
    res = train(synth_set, get_config("smoke", input="rgbh", img_size=64), tmp_path / "run", progress=False)
    assert np.isfinite(res.metrics["ap50"])
    det = Detector.load(res.model_path)
    assert det.input == "rgbh" and det.meta["config"]["input"] == "rgbh"
    # resuming with colour only would mix two experiments
    with pytest.raises(InvalidParameter, match=r"changed: input\); resume it with --input rgbh"):
        train(synth_set, get_config("smoke", input="rgb", img_size=64, epochs=2), tmp_path / "run", resume=True,
              progress=False)
    assert cli.main(["evaluate-detector", "--weights", str(res.model_path), "--data", str(synth_set), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["n_images"] == 1 and np.isfinite(m["ap50"])
    img = sorted((synth_set / "images" / "test").glob("*.png"))[0]
    assert cli.main(["detect", "--weights", str(res.model_path), str(img), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["images"][0]["path"] == str(img)
    # an image outside the dataset layout has no depth to read: one clear line, nothing written
    lone = tmp_path / "lone.png"
    lone.write_bytes(img.read_bytes())
    code = cli.main(["detect", "--weights", str(res.model_path), str(lone), "--save-overlays", str(tmp_path / "ov")])
    assert code != 0 and "depth" in capsys.readouterr().err and not (tmp_path / "ov").exists()
    # fuse with detector boxes reads the frame's depth for the cue as well
    assert cli.main(["fuse", str(img), "--boxes", str(res.model_path), "--score-threshold", "0.0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["boxes"] == "detector"


def _sphere(cam, centre, radius):
    """(H, W, 3) points where ``cam``'s pixel rays first meet a sphere (NaN where they miss) and the ray z."""
    rays = cam.rays(cam.pixel_grid(1).astype(float)).reshape(cam.height, cam.width, 3)
    b, a = rays @ centre, (rays * rays).sum(-1)
    disc = b * b - a * (centre @ centre - radius**2)
    t = (b - np.sqrt(np.where(disc > 0, disc, np.nan))) / a
    return rays * t[..., None], t * rays[..., 2]


@pytest.mark.parametrize("stride", [1, 3])
def test_the_cue_sits_where_the_colour_camera_sees_the_surface(stride):
    """Independent reference: a sphere ray-cast from the colour camera itself (with its distortion);
    the cue's offset from it, fitted along the reference's gradient, is under a third of a pixel
    (drawing each point over the 2 x 2 pixels left of and above it shifted the cue by half a pixel
    of the grid it is drawn on: 0.5 px at stride 1, 1.5 px at stride 3)."""
    T = np.asarray(RIG.T_depth_to_color, float)
    centre_c, radius = np.array([0.02, -0.01, 0.8]), 0.3
    Ti = np.linalg.inv(T)
    _, depth = _sphere(RIG.depth, Ti[:3, :3] @ centre_c + Ti[:3, 3], radius)
    P, _ = _sphere(RIG.color, centre_c, radius)
    normals = (P - centre_c) / radius
    inner = np.isfinite(normals).all(-1).astype(np.uint8)
    inner = cv2.erode(inner, np.ones((25, 25), np.uint8)).astype(bool)  # away from the rim
    for axis, up in ((0, np.array([1.0, 0.0, 0.0])), (1, np.array([0.0, -1.0, 0.0]))):
        ref = 255 * np.abs(normals @ up)
        h = horizontality(depth, RIG, up=up, stride=stride).astype(float)
        gy, gx = np.gradient(ref)
        m = inner & np.isfinite(gx) & np.isfinite(gy) & (ref > 40)  # and away from the fold of |.|
        shift = np.linalg.lstsq(-np.stack([gx[m], gy[m]], 1), h[m] - ref[m], rcond=None)[0]
        assert abs(shift[axis]) <= 0.3, (axis, shift)


def test_a_depth_image_the_rig_cannot_take_is_named_before_anything_is_written(synth_set, tmp_path, capsys):
    import shutil

    import torch

    from leafkit import cli
    from leafkit.detect.data import YoloDataset
    from leafkit.detect.infer import save_checkpoint
    from leafkit.detect.model import build_model
    from leafkit.detect.train import get_config, train

    copy = tmp_path / "halfdepth"
    shutil.copytree(synth_set, copy)
    good, bad = sorted((copy / "images" / "train").glob("*.png"))
    bad_depth = copy / "depth" / "train" / bad.name
    d = cv2.imread(str(bad_depth), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(bad_depth), cv2.resize(d, (320, 240), interpolation=cv2.INTER_NEAREST))  # another stream mode
    with pytest.raises(InvalidParameter, match=r"depth image .*" + bad.name + ".*depth camera's shape"):
        image_cue(bad)
    with pytest.raises(InvalidParameter, match=bad.name):
        YoloDataset(copy, "train", 64, input="rgbh").load(1)
    # leafkit detect: one line naming the file, no overlay of the good image left behind
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "m.pt", build_model("yolov3-tiny", 1, None, 0.25, 1.0, 64, channels=4))
    ov = tmp_path / "ov"
    code = cli.main(["detect", "--weights", str(tmp_path / "m.pt"), str(good), str(bad), "--save-overlays", str(ov)])
    assert code != 0 and bad.name in capsys.readouterr().err and not ov.exists()
    # leafkit train --force: the old run is kept, as for any data that cannot be read
    run = tmp_path / "run"
    run.mkdir()
    for name in ("model.pt", "last.pt", "curves.csv", "metrics.json"):
        (run / name).write_text("old")
    with pytest.raises(InvalidParameter, match=bad.name):
        train(copy, get_config("smoke", input="rgbh", img_size=64), run, progress=False, start_over=True)
    assert sorted(p.name for p in run.iterdir()) == ["curves.csv", "last.pt", "metrics.json", "model.pt"]


def test_predict_takes_the_depth_scale_and_cues_from_a_generator(synth_set):
    import torch

    from leafkit.detect.data import read_image
    from leafkit.detect.infer import Detector
    from leafkit.detect.model import build_model

    torch.manual_seed(0)
    det = Detector(build_model("yolov3-tiny", 1, None, 0.25, 1.0, 96, channels=4), 96, conf_threshold=0.001)
    img_path = sorted((synth_set / "images" / "train").glob("*.png"))[0]
    rgb = read_image(img_path)
    depth = cv2.imread(str(synth_set / "depth" / "train" / img_path.name), cv2.IMREAD_UNCHANGED)
    a = det.predict(rgb, depth=depth)
    # float millimetres: the unit check's advice (depth_scale=0.001) is an argument predict takes
    with pytest.raises(InvalidParameter, match="depth_scale=0.001"):
        det.predict(rgb, depth=depth.astype(np.float32))
    b = det.predict(rgb, depth=depth.astype(np.float32), depth_scale=0.001)
    assert np.array_equal(a[1], b[1])
    c = det.predict_batch([rgb], cues=(det.cue(x) for x in [depth]))[0]
    assert np.array_equal(a[1], c[1])
    with pytest.raises(InvalidParameter, match="got 2 for 1 image"):
        det.predict_batch([rgb], cues=[det.cue(depth)] * 2)


def test_rig_option_of_detect_and_evaluate_detector(synth_set, tmp_path, capsys):
    """--rig registers the cue with another camera: another rig gives other boxes, a missing file one line."""
    import torch

    from leafkit import cli
    from leafkit.detect.infer import save_checkpoint
    from leafkit.detect.model import build_model

    torch.manual_seed(0)
    weights = tmp_path / "m.pt"
    save_checkpoint(weights, build_model("yolov3-tiny", 1, None, 0.25, 1.0, 96, channels=4),
                    {"config": {"score_threshold": 0.001}})
    img = sorted((synth_set / "images" / "test").glob("*.png"))[0]
    base = ["detect", "--weights", str(weights), "--conf", "0.001", str(img), "--json"]
    assert cli.main(base) == 0
    own = json.loads(capsys.readouterr().out)["images"][0]
    # the same rig given explicitly: the same boxes
    assert cli.main(base + ["--rig", str(synth_set / "rig.yaml")]) == 0
    assert json.loads(capsys.readouterr().out)["images"][0]["scores"] == own["scores"]
    # the rig given is the one used: a colour camera of another size cannot register this image's cue
    small = CameraRig(color=RIG.color.scaled((320, 240)), depth=RIG.depth, T_depth_to_color=RIG.T_depth_to_color)
    small.to_file(tmp_path / "small.yaml")
    assert cli.main(base + ["--rig", str(tmp_path / "small.yaml")]) == 2
    assert "320 x 240" in capsys.readouterr().err
    assert cli.main(base + ["--rig", str(tmp_path / "none.yaml")]) == 2
    assert "--rig" in capsys.readouterr().err
    ev = ["evaluate-detector", "--weights", str(weights), "--data", str(synth_set), "--json"]
    assert cli.main(ev + ["--rig", str(tmp_path / "small.yaml")]) == 2
    assert "320 x 240" in capsys.readouterr().err
    assert cli.main(ev + ["--rig", str(synth_set / "rig.yaml")]) == 0
    assert json.loads(capsys.readouterr().out)["n_images"] == 1
    # a depth camera with other intrinsics (same size) moves the cue the dataset gives
    from leafkit.detect.data import YoloDataset

    other = CameraRig(color=RIG.color, depth=RIG.depth.replace(K=np.array([[300.0, 0, 300], [0, 300, 230], [0, 0, 1]])),
                      T_depth_to_color=RIG.T_depth_to_color)
    a = YoloDataset(synth_set, "test", 96, input="rgbh").cue(0)
    b = YoloDataset(synth_set, "test", 96, input="rgbh", rig=other).cue(0)
    assert a.shape == b.shape and np.mean(a != b) > 0.1


def test_a_checkpoint_with_another_channel_count_is_named(tmp_path):
    from leafkit.detect.infer import Detector, save_checkpoint
    from leafkit.detect.model import YOLO, YOLOV3_TINY_ANCHORS, build_sections
    from leafkit.errors import FileFormatError

    sections = build_sections("yolov3-tiny", 1, YOLOV3_TINY_ANCHORS, 0.25, 1.0, 96)
    sections[0]["channels"] = 1  # a grey Darknet network, say
    save_checkpoint(tmp_path / "grey.pt", YOLO(sections))
    with pytest.raises(FileFormatError, match=r"grey\.pt.*1 input channels"):
        Detector.load(tmp_path / "grey.pt")


def test_rig_of_reads_each_rig_file_once(tmp_path):
    from leafkit.camera import rig_of

    assert rig_of(None) is rig_of(None)
    assert rig_of(RIG) is RIG
    RIG.to_file(tmp_path / "r.yaml")
    a = rig_of(tmp_path / "r.yaml")
    assert a is rig_of(str(tmp_path / "r.yaml")) and a is not RIG
    assert np.allclose(a.color.K, RIG.color.K) and np.allclose(a.T_depth_to_color, RIG.T_depth_to_color)
    assert np.allclose(rig_of(None).color.K, CameraRig.thesis_d435i().color.K)
