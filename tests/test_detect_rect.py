"""Rectangular network inputs, ``img_size=(width, height)``: letterbox, labels, loss, decoding,
training, checkpoints, Darknet description and the CLI flag, checked against the geometry
(not against the square code path they share)."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest
import torch

from leafkit.commands._args import img_size as parse_img_size
from leafkit.detect.data import YoloDataset, boxes_from_letterbox, boxes_to_letterbox, input_wh, letterbox
from leafkit.detect.infer import Detector, load_checkpoint
from leafkit.detect.loss import LossConfig, yolo_loss
from leafkit.detect.model import build_model, decode
from leafkit.detect.toy import make_shapes_dataset
from leafkit.detect.train import TrainConfig, get_config, train
from leafkit.errors import InvalidParameter


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    # 128 x 96 images (4:3), as a (128, 96) input takes them without padding
    return make_shapes_dataset(tmp_path_factory.mktemp("toyrect"), n_train=16, n_test=4, seed=5)


def test_letterbox_to_a_rectangle():
    img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    out, r, pad = letterbox(img, (384, 288))
    assert out.shape == (288, 384, 3) and r == pytest.approx(0.6) and pad == (0.0, 0.0)  # 4:3 fills it
    out, r, pad = letterbox(img, (384, 320))  # 32 rows of padding, 16 above and 16 below
    assert out.shape == (320, 384, 3) and pad == (0.0, 16.0)
    assert (out[:16] == 114).all() and (out[-16:] == 114).all() and not (out[16:-16] == 114).all()
    portrait = img.transpose(1, 0, 2).copy()  # 480 wide, 640 high, into 384 x 288: limited by the height
    out, r, pad = letterbox(portrait, (384, 288))
    assert out.shape == (288, 384, 3) and r == pytest.approx(288 / 640)
    assert pad[0] == pytest.approx((384 - round(480 * 288 / 640)) // 2) and pad[1] == 0.0
    boxes = np.array([[10.0, 20.0, 300.0, 600.0]])
    np.testing.assert_allclose(boxes_from_letterbox(boxes_to_letterbox(boxes, r, pad), r, pad), boxes)
    assert input_wh(320) == (320, 320) and input_wh((384, 288)) == (384, 288)


def test_batch_targets_are_normalised_by_width_and_height(toy):
    ds = YoloDataset(toy, "train", img_size=(128, 64))  # 128 x 96 images: r = 2/3, 10.67 px side bands
    x, t, idx = next(ds.batches(4))
    assert x.shape == (4, 3, 64, 128)
    for b, i in enumerate(idx):
        _, r, pad = ds._letterboxed(int(i))
        rows = t[t[:, 0] == b, 2:].numpy().astype(float)
        cxcywh = rows * [128, 64, 128, 64]
        xyxy = np.column_stack((cxcywh[:, :2] - cxcywh[:, 2:] / 2, cxcywh[:, :2] + cxcywh[:, 2:] / 2))
        np.testing.assert_allclose(boxes_from_letterbox(xyxy, r, pad), ds.gt_boxes(int(i)), atol=1e-3)


def test_loss_learns_a_box_at_its_own_cell_of_a_rectangular_grid():
    """A 96 x 64 input has a 3 x 2 map at stride 32 and a 6 x 4 one at stride 16.  Heads whose raw
    outputs decode to the target box at the cell holding its centre have a box term of 0 there, and
    the objectness gradient pushes up that cell only (height 64 read as 96 would pick another row)."""
    model = build_model("yolov3-tiny", 1, [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)], 0.25,
                        img_size=(96, 64))
    heads = model(torch.zeros(1, 3, 64, 96))
    assert [tuple(h.shape[2:4]) for h in heads] == [(2, 3), (4, 6)]
    assert model.strides() == [32, 16] and model.img_size == (96, 64)
    cx, cy, w, h = 0.7, 0.8, 16 / 96, 16 / 64  # pixels (67.2, 51.2), 16 x 16: anchor 1 of the fine head
    raw = [torch.zeros(1, 3, 2, 3, 6), torch.zeros(1, 3, 4, 6, 6)]
    gi, gj = int(cx * 96 // 16), int(cy * 64 // 16)  # cell (4, 3) of the fine head
    fx, fy = cx * 96 / 16 - gi, cy * 64 / 16 - gj
    raw[1][0, 1, gj, gi, 0] = math.log(fx / (1 - fx))
    raw[1][0, 1, gj, gi, 1] = math.log(fy / (1 - fy))
    decoded = decode(raw, model, (96, 64))[0]
    k = 3 * 2 * 3 + (1 * 4 + gj) * 6 + gi  # the fine head's anchor 1 at (gj, gi), after the coarse head
    np.testing.assert_allclose(decoded[k, :4].numpy(), [67.2, 51.2, 16.0, 16.0], atol=1e-4)
    target = torch.tensor([[0, 0, cx, cy, w, h]])
    raw = [r.requires_grad_(True) for r in raw]
    _, parts = yolo_loss(raw, target, model.anchors, (96, 64), LossConfig(box="giou", ignore_thresh=1.0))
    assert parts["box"] == pytest.approx(0.0, abs=1e-5)
    loss, _ = yolo_loss(raw, target, model.anchors, (96, 64), LossConfig(box="giou", ignore_thresh=1.0))
    loss.backward()
    assert raw[0].grad[..., 4].lt(0).sum() == 0
    assert {tuple(int(v) for v in i) for i in torch.nonzero(raw[1].grad[..., 4] < 0)} == {(0, 1, gj, gi)}
    # the same box read as if the input were 96 x 96: another row, and a box term > 0
    _, square = yolo_loss(raw, target, model.anchors, 96, LossConfig(box="giou", ignore_thresh=1.0))
    assert square["box"] > 0.1


def test_config_sizes_are_checked_and_saved_as_lists():
    assert TrainConfig(img_size=(320, 320)).img_size == 320
    cfg = get_config("smoke", img_size=[384, 288])
    assert cfg.img_size == (384, 288) and cfg.to_dict()["img_size"] == [384, 288]
    assert TrainConfig.from_dict(cfg.to_dict()).img_size == (384, 288)
    for bad in ((384, 290), (384,) * 3, (32, 64), 100):
        with pytest.raises(InvalidParameter, match="img_size"):
            TrainConfig(img_size=bad)
    with pytest.raises(InvalidParameter, match="multiple of 32"):
        Detector(build_model("yolov3-tiny", 1, width=0.25, img_size=(96, 64)), img_size=(96, 70))


def test_cli_size_parses_square_and_rectangle():
    assert parse_img_size("320") == 320 and parse_img_size("384x288") == (384, 288)
    assert parse_img_size("384X288") == (384, 288) and parse_img_size("320x320") == 320
    for bad in ("384x290", "384x288x3", "x", "big"):
        with pytest.raises(argparse.ArgumentTypeError, match="WIDTHxHEIGHT"):
            parse_img_size(bad)


def test_training_at_a_rectangle_saves_and_loads_it(toy, tmp_path):
    from leafkit.detect.darknet import from_darknet, to_darknet

    cfg = get_config("smoke", epochs=2, img_size=(128, 96), width=0.25, batch_size=8, lr=0.003, eval_every=1)
    result = train(toy, cfg, tmp_path / "run", progress=False)
    rows = (tmp_path / "run" / "curves.csv").read_text().splitlines()[1:]
    losses = [float(r.split(",")[2]) for r in rows]
    assert len(losses) == 2 and losses[1] < losses[0] and math.isfinite(result.metrics["ap50"])
    state = load_checkpoint(result.model_path)
    assert (state["img_size"], state["img_height"]) == (128, 96) and state["config"]["img_size"] == [128, 96]
    det = Detector.load(result.model_path, conf_threshold=0.001)
    assert det.img_size == (128, 96) and det.model.img_size == (128, 96)
    img = YoloDataset(toy, "test", (128, 96)).image(0)
    boxes, _ = det.predict(img)
    assert len(boxes) and (boxes[:, 2] <= 128).all() and (boxes[:, 3] <= 96).all()
    to_darknet(det.model, tmp_path / "m.cfg", tmp_path / "m.weights")
    text = (tmp_path / "m.cfg").read_text()
    assert "width=128" in text and "height=96" in text
    # a checkpoint from before rectangular inputs (no img_height) is square
    old = {k: v for k, v in state.items() if k != "img_height"}
    torch.save(old, tmp_path / "old.pt")
    assert Detector.load(tmp_path / "old.pt").img_size == 128
    back = Detector(from_darknet(tmp_path / "m.cfg", tmp_path / "m.weights"), conf_threshold=0.001)
    assert back.img_size == (128, 96)
    np.testing.assert_allclose(back.predict(img)[0], boxes, atol=1e-3)


def test_cli_trains_and_evaluates_at_a_rectangle(toy, tmp_path, capsys):
    import json

    from leafkit.cli import main

    run = tmp_path / "run"
    assert main(["train", "--data", str(toy), "--config", "smoke", "--out", str(run), "--img-size", "128x96"]) == 0
    assert load_checkpoint(run / "model.pt")["img_height"] == 96
    capsys.readouterr()
    assert main(["evaluate-detector", "--weights", str(run / "model.pt"), "--data", str(toy), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_images"] == 4
    with pytest.raises(SystemExit) as exc:  # a usage error
        main(["train", "--data", str(toy), "--config", "smoke", "--out", str(tmp_path / "r2"), "--img-size", "128x90"])
    assert exc.value.code == 2 and "WIDTHxHEIGHT" in capsys.readouterr().err


def test_set_parses_a_field_of_two_types_by_the_first_that_fits():
    """``--set`` reads a field annotated ``int | tuple[int, int]`` (TrainConfig.img_size) as either, and a
    value neither parses as is a usage error, not a traceback."""
    from leafkit.commands._args import setting

    parse = setting(lambda: TrainConfig)
    assert parse("img_size=320") == ("img_size", 320)
    assert parse("img_size=384,288") == ("img_size", (384, 288))
    assert TrainConfig(img_size=parse("img_size=384,288")[1]).img_size == (384, 288)
    with pytest.raises(argparse.ArgumentTypeError, match="img_size"):
        parse("img_size=big")
    assert parse("ema_decay=none") == ("ema_decay", None) and parse("ema_decay=0.9") == ("ema_decay", 0.9)
