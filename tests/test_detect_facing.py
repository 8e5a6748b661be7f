"""The facing cue (cosine of the view angle) and the five-channel rgbhv input (leafkit.detect.cue, data, infer)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.detect.cue import horizontality, image_cue, surface_cues, up_from_truth
from leafkit.errors import InvalidParameter

RIG = CameraRig.thesis_d435i()


def _plane_depth(normal, point, cam=RIG.depth):
    """Depth image (m) of the plane n . p = n . point seen by ``cam`` (NaN where it is behind)."""
    rays = cam.rays(cam.pixel_grid(1).astype(float)).reshape(cam.height, cam.width, 3)
    n = np.asarray(normal, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (n @ np.asarray(point, float)) / (rays @ n)
    z = t * rays[..., 2]
    return np.where((t > 0) & (z < 5), z, np.nan)


def _colour_rays():
    cam = RIG.color
    r = cam.rays(cam.pixel_grid(1).astype(float)).reshape(cam.height, cam.width, 3)
    return r / np.linalg.norm(r, axis=2, keepdims=True)


@pytest.mark.parametrize("stride", [1, 3])
def test_facing_of_a_plane_is_the_cosine_between_its_normal_and_each_line_of_sight(stride):
    """Independent reference: the colour camera's own pixel rays (with its distortion) against the plane's normal."""
    a = np.radians(35.0)
    n = np.array([0.0, np.cos(a), np.sin(a)])
    d = _plane_depth(n, [0, 0, 0.6])
    cues = surface_cues(d, RIG, input="rgbhv", stride=stride)
    assert cues.shape == (480, 640, 2) and cues.dtype == np.uint8
    # the first channel is the horizontality cue, unchanged
    assert np.array_equal(cues[..., 0], horizontality(d, RIG, stride=stride))
    R = np.asarray(RIG.T_depth_to_color)[:3, :3]
    want = 255 * np.abs(_colour_rays() @ (R @ n))
    inner = (slice(40, -40), slice(40, -40))
    err = np.abs(cues[..., 1][inner].astype(float) - want[inner])
    # the plane is seen from 55 deg to 80 deg off its normal across the image: a real spread to follow
    assert want[inner].max() - want[inner].min() > 100
    assert np.median(err) <= 1.0 and np.percentile(err, 99) <= 3.0
    # rgbh asks for horizontality alone, as before
    assert np.array_equal(surface_cues(d, RIG, input="rgbh", stride=stride), horizontality(d, RIG, stride=stride))
    with pytest.raises(InvalidParameter, match="rgbh, rgbhv"):
        surface_cues(d, RIG, input="rgb")


def test_a_wall_seen_face_on_is_255_at_the_centre_and_less_towards_the_corners():
    d = _plane_depth([0.0, 0.0, 1.0], [0, 0, 0.8])
    f = surface_cues(d, RIG, input="rgbhv")[..., 1].astype(float)
    centre = f[230:250, 310:330]
    corner = f[20:40, 20:40]
    cx = RIG.color.rays(np.array([[30.0, 30.0]]))[0]
    assert np.median(centre) >= 252
    assert abs(np.median(corner) - 255 * cx[2] / np.linalg.norm(cx)) <= 2 and np.median(corner) < 235
    assert not surface_cues(np.zeros((480, 640), np.uint16), RIG, input="rgbhv").any()


def test_facing_matches_the_truth_view_angle_of_a_rendered_frame():
    """Independent reference: the renderer's segment normals against the colour camera's rays (its view angle)."""
    from _rendered import rendered_frame, segment_interiors

    f = rendered_frame(5)
    cues = surface_cues(f.depth_mm, RIG, up_from_truth(f.truth), input="rgbhv").astype(float) / 255
    rays = _colour_rays()
    errs = []
    for s, m in segment_interiors(f):
        # beyond 1 m the segments of this frame are strips a few depth pixels wide, partly hidden
        # from the depth camera, which the coarse grid blurs (as it does the horizontality)
        if np.median(f.color_depth_m[m]) < 1.0:
            want = np.abs(rays[m] @ np.asarray(s["normal"]))
            errs.append(np.median(cues[..., 1][m]) - np.median(want))
            # the truth's view angle is that of the segment's centre: the same to within the spread
            assert abs(np.median(want) - np.cos(np.radians(s["view_angle_deg"]))) <= 0.03
    assert len(errs) >= 8
    errs = np.abs(errs)
    assert np.median(errs) <= 0.01 and np.max(errs) <= 0.05


@pytest.fixture(scope="module")
def synth_set(tmp_path_factory):
    from leafkit.synth import ensure_dataset

    return ensure_dataset(tmp_path_factory.mktemp("facing") / "s", n=3, seed=2, split=(2, 1), progress=False)


def test_rgbhv_dataset_has_five_channels_and_augments_them_as_cues(synth_set):
    from leafkit.detect.data import Augment, YoloDataset

    h = YoloDataset(synth_set, "train", 128, cache=False, input="rgbh")
    hv = YoloDataset(synth_set, "train", 128, cache=False, input="rgbhv")
    img4, boxes4, _ = h.load(0)
    img, boxes, _ = hv.load(0)
    assert img.shape == (128, 128, 5) and np.array_equal(img[..., :4], img4) and np.allclose(boxes, boxes4)
    cue = hv.cue(0)
    assert cue.shape == (480, 640, 2) and np.array_equal(cue[..., 0], h.cue(0))
    assert np.array_equal(cue, image_cue(hv.files[0], (480, 640), input="rgbhv"))
    assert np.array_equal(img[16:112, :, 4], cv2.resize(cue[..., 1], (128, 96), interpolation=cv2.INTER_AREA))
    # letterbox and shifts pad both cues with 0 (no surface), the colour with grey
    assert (img[:5, :, 3:] == 0).all() and (img[:5, :, :3] == 114).all()
    rng = np.random.default_rng(3)
    moved, _, _ = Augment(0, 0.12, 0.16, 0)(img, boxes, rng)
    rng = np.random.default_rng(3)
    moved4, _, _ = Augment(0, 0.12, 0.16, 0)(img4, boxes4, rng)
    # the same warp as the 4-channel image: each cue channel is warped on its own
    assert np.array_equal(moved[..., :4], moved4)
    empty = (moved4[..., :3] == 114).all(axis=2) & (moved4[..., 3] == 0)  # pixels the warp brought in
    assert empty.sum() > 100 and (moved[empty, 4] == 0).all()
    bright, _, _ = Augment(0.18, 0, 0, 0)(img, boxes, np.random.default_rng(0))
    assert np.array_equal(bright[..., 3:], img[..., 3:])


def test_rgbhv_detector_takes_both_cues(synth_set):
    import torch

    from leafkit.detect.data import read_image
    from leafkit.detect.infer import Detector
    from leafkit.detect.model import build_model

    torch.manual_seed(0)
    model = build_model("yolov3-tiny", 1, None, 0.25, 1.0, 96, channels=5)
    det = Detector(model, 96, conf_threshold=0.001)
    assert det.input == "rgbhv"
    img_path = sorted((synth_set / "images" / "train").glob("*.png"))[0]
    rgb = read_image(img_path)
    depth = cv2.imread(str(synth_set / "depth" / "train" / img_path.name), cv2.IMREAD_UNCHANGED)
    truth = json.loads((synth_set / "truth" / "train" / (img_path.stem + ".json")).read_text())
    up = up_from_truth(truth)
    cue = det.cue(depth, RIG, up)
    assert cue.shape == (480, 640, 2)
    with pytest.raises(InvalidParameter, match="trained with input rgbhv"):
        det.predict(rgb)
    # the horizontality alone (an rgbh cue) is not enough: named
    with pytest.raises(InvalidParameter, match=r"x 2 channels.*a cue of another kind"):
        det.predict(rgb, cue=cue[..., 0])
    a = det.predict(rgb, cue=cue)
    b = det.predict(rgb, depth=depth, rig=RIG, up=up)
    assert len(a[0]) > 0 and np.array_equal(a[1], b[1])
    other = cue.copy()
    other[..., 1] = 255
    c = det.predict(rgb, cue=other)  # the facing channel reaches the network
    assert len(c[1]) != len(a[1]) or not np.allclose(c[1], a[1])


@pytest.mark.parametrize("input", ["rgbh", "rgbhv"])
def test_round_trips_keep_the_cue_channels(synth_set, tmp_path, input):
    """A leafkit checkpoint and a Darknet cfg/weights pair keep the network's cue channels and its outputs."""
    import torch

    from leafkit.detect.darknet import from_darknet, to_darknet
    from leafkit.detect.data import INPUTS, read_image
    from leafkit.detect.infer import Detector, save_checkpoint
    from leafkit.detect.model import build_model

    torch.manual_seed(0)
    model = build_model("yolov3-tiny", 1, None, 0.25, 1.0, 96, channels=INPUTS[input])
    det = Detector(model, 96, conf_threshold=0.001)
    img_path = sorted((synth_set / "images" / "train").glob("*.png"))[0]
    rgb = read_image(img_path)
    cue = image_cue(img_path, rgb.shape, input=input)
    a = det.predict(rgb, cue=cue)
    assert len(a[0]) > 0
    save_checkpoint(tmp_path / "m.pt", model)
    back = Detector.load(tmp_path / "m.pt", conf_threshold=0.001)
    assert back.input == input and np.array_equal(back.predict(rgb, cue=cue)[1], a[1])
    to_darknet(model, tmp_path / "m.cfg", tmp_path / "m.weights")
    assert f"channels={INPUTS[input]}" in (tmp_path / "m.cfg").read_text()
    dk = Detector(from_darknet(tmp_path / "m.cfg", tmp_path / "m.weights"), 96, conf_threshold=0.001)
    assert dk.input == input and np.allclose(dk.predict(rgb, cue=cue)[1], a[1], atol=1e-5)


def test_rgbhv_training_and_the_cli(synth_set, tmp_path, capsys):
    from leafkit import cli
    from leafkit.detect.infer import Detector
    from leafkit.detect.train import get_config, train

    res = train(synth_set, get_config("smoke", input="rgbhv", img_size=64), tmp_path / "run", progress=False)
    assert np.isfinite(res.metrics["ap50"])
    det = Detector.load(res.model_path)
    assert det.input == "rgbhv" and det.model.in_channels == 5
    assert cli.main(["evaluate-detector", "--weights", str(res.model_path), "--data", str(synth_set), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_images"] == 1
    img = sorted((synth_set / "images" / "test").glob("*.png"))[0]
    assert cli.main(["detect", "--weights", str(res.model_path), str(img), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["images"][0]["path"] == str(img)
    assert cli.main(["fuse", str(img), "--boxes", str(res.model_path), "--score-threshold", "0.0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["boxes"] == "detector"
    lone = tmp_path / "lone.png"
    lone.write_bytes(img.read_bytes())
    assert cli.main(["detect", "--weights", str(res.model_path), str(lone)]) != 0
    assert "rgbhv" in capsys.readouterr().err
    assert cli.main(["train", "--data", str(synth_set), "--config", "smoke", "--input", "rgbhv", "--img-size", "64",
                     "--out", str(tmp_path / "cli"), "--json"]) == 0
    assert Detector.load(tmp_path / "cli" / "model.pt").input == "rgbhv"


# --- review: upgrading from rgbh / the earlier quick configuration --------------------------------


def test_resuming_a_last_pt_without_its_config_in_another_input_is_one_line(synth_set, tmp_path):
    """A hand-made or older last.pt (no saved configuration) of an rgbh run, resumed as rgbhv: the
    network's input channels differ; that is named, not a raw torch size-mismatch traceback."""
    import torch

    from leafkit.detect.train import get_config, train

    run = tmp_path / "run"
    train(synth_set, get_config("smoke", input="rgbh", img_size=64), run, progress=False)
    state = torch.load(run / "last.pt", weights_only=True)
    del state["config"]
    torch.save(state, run / "last.pt")
    with pytest.raises(InvalidParameter, match=r"4 input channels \(input rgbh\).*rgbhv.*--input rgbh"):
        train(synth_set, get_config("smoke", input="rgbhv", img_size=64, epochs=2), run, resume=True, progress=False)


def test_resuming_a_quick_run_from_before_the_facing_cue_says_how(synth_set, tmp_path):
    """An interrupted run of the earlier quick (YOLOv3-tiny x0.5, rgbh): today's quick differs in arch,
    width and depth too, none of which leafkit train takes, so --input alone cannot resume it; the
    refusal says how to resume it with its own settings, and that way works."""
    from dataclasses import replace

    from leafkit.detect.infer import load_checkpoint
    from leafkit.detect.train import TrainConfig, get_config, train

    now = dict(img_size=64, epochs=1, threads=1, amp="off", eval_every=1)
    old = replace(get_config("quick", **now), arch="yolov3-tiny", width=0.5, depth=1.0, input="rgbh")
    run = tmp_path / "run"
    train(synth_set, old, run, progress=False)
    with pytest.raises(InvalidParameter, match=r"changed: arch, depth, input, width\).*--resume without --config.*"
                                               r"TrainConfig\.from_dict"):
        train(synth_set, get_config("quick", **{**now, "epochs": 2}), run, resume=True, progress=False)
    saved = load_checkpoint(run / "last.pt")["config"]
    res = train(synth_set, TrainConfig.from_dict({**saved, "epochs": 2}), run, resume=True, progress=False)
    assert res.metrics["epochs"] == 2
    # the command line: --resume without --config continues the run with the settings it was trained with
    from leafkit import cli
    from leafkit.detect.infer import Detector

    assert cli.main(["train", "--data", str(synth_set), "--out", str(run), "--resume", "--epochs", "3", "--json"]) == 0
    back = Detector.load(run / "model.pt")
    assert back.input == "rgbh" and back.meta["config"]["arch"] == "yolov3-tiny" and back.meta["config"]["epochs"] == 3
    # a named --config is still the one used (and refused here, as above)
    assert cli.main(["train", "--data", str(synth_set), "--out", str(run), "--resume", "--config", "quick",
                     "--epochs", "4"]) == 2


def test_the_training_configurations_table_describes_quick_as_it_is():
    from pathlib import Path

    from leafkit.detect.train import get_config

    q = get_config("quick")
    text = (Path(__file__).resolve().parents[1] / "docs" / "detection.md").read_text()
    (row,) = [line for line in text.splitlines() if line.startswith("| `quick` |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert "YOLOv3 x0.25" in cells[1] and "depth 0.5" in cells[1] and "tiny" not in cells[1]
    assert f'input="{q.input}"' in cells[1]
    assert cells[2] == str(q.img_size) and cells[3] == str(q.epochs)
    assert ("neighbour cells" in cells[4]) == q.neighbour_cells and (f"`scale_xy` {q.scale_xy:g}" in cells[4]) == (q.scale_xy != 1)


def test_bench_detector_reports_the_depth_of_the_quick_network(capsys):
    """quick is YOLOv3 x0.25 at depth 0.5; the full depth at the same width times differently
    (docs/detection.md), so the record names the depth as well as the arch and width."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_detector.py"
    spec = importlib.util.spec_from_file_location("_bench_detector_facing", path)
    bd = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = bd
    spec.loader.exec_module(bd)
    assert bd.main(["--repeat", "1", "--no-thesis-size", "--threads", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["quick"]["arch"] == "yolov3" and res["quick"]["width"] == 0.25 and res["quick"]["depth"] == 0.5
    assert res["quick"]["input"] == "rgbhv"
