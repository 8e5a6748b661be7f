"""Training end to end on a tiny drawn-shapes set: the loss falls, AP is finite, runs are reproducible."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import torch

from leafkit.detect.data import YoloDataset
from leafkit.detect.infer import Detector, evaluate_dataset
from leafkit.detect.loss import LossConfig, yolo_loss
from leafkit.detect.model import build_model
from leafkit.detect.toy import make_shapes_dataset
from leafkit.detect.train import CONFIGS, TrainConfig, get_config, train
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_shapes_dataset(tmp_path_factory.mktemp("toyset"), n_train=24, n_test=6, seed=3)


def _cfg(**kw):
    base = dict(epochs=2, img_size=96, width=0.25, batch_size=8, lr=0.003, eval_every=1, threads=2)
    base.update(kw)
    return get_config("smoke", **base)


@pytest.fixture(scope="module")
def run2(toy, tmp_path_factory):
    out = tmp_path_factory.mktemp("run2")
    return train(toy, _cfg(), out, progress=False), out


def test_two_epochs_loss_falls_and_ap_is_finite(run2):
    result, out = run2
    rows = list(csv.DictReader(open(out / "curves.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert float(rows[1]["train_loss"]) < float(rows[0]["train_loss"])
    for r in rows:
        assert math.isfinite(float(r["test_ap50"])) and 0.0 <= float(r["test_ap50"]) <= 1.0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("ap50", "precision", "recall", "n_images", "synthetic"):
        assert key in metrics
    assert metrics["n_images"] == 6 and metrics["synthetic"] is True
    assert metrics["ap50"] == pytest.approx(result.metrics["ap50"])


def test_test_loss_is_the_loss_of_the_saved_model_on_the_test_split(run2, toy):
    """curves.csv's test_loss (figure 3.3's held-out curve), recomputed from model.pt with the loss itself."""
    result, out = run2
    rows = list(csv.DictReader(open(out / "curves.csv")))
    assert all(math.isfinite(float(r["test_loss"])) and float(r["test_loss"]) > 0 for r in rows)  # evaluated every epoch
    state = torch.load(result.model_path, weights_only=True)
    cfg = TrainConfig.from_dict(state["config"])
    model = Detector.load(result.model_path).model.eval()
    lc = LossConfig(box=cfg.box_loss, lambda_box=cfg.lambda_box, lambda_noobj=cfg.lambda_noobj,
                    ignore_thresh=cfg.ignore_thresh, multi_anchor_iou=cfg.multi_anchor_iou,
                    obj_iou_target=cfg.obj_iou_target, neighbour_cells=cfg.neighbour_cells)
    totals = []
    with torch.no_grad():
        for x, t, _ in YoloDataset(toy, "test", cfg.img_size, cache=False).batches(cfg.batch_size):
            totals.append(yolo_loss(model(x), t, model.anchors, cfg.img_size, lc, model.scales_xy)[1]["total"])
    assert float(rows[-1]["test_loss"]) == pytest.approx(float(np.mean(totals)), rel=1e-5)
    # the training loss is the augmented batches' in training mode: another number
    assert float(rows[-1]["test_loss"]) != pytest.approx(float(rows[-1]["train_loss"]), rel=1e-3)


def test_a_trained_detector_finds_the_shapes(tmp_path):
    """Training that learns: 200 steps on 16 drawn-shape images (no augmentation) take AP@0.5 from
    ~0.015 (one epoch) to 0.60 on the training images and 0.45 on held-out ones; a falling loss alone
    could be objectness learning that there is little to find."""
    data = make_shapes_dataset(tmp_path / "d", n_train=16, n_test=4, seed=3)
    cfg = get_config("smoke", epochs=50, img_size=96, width=0.5, batch_size=4, lr=0.003, eval_every=0, threads=2,
                     brightness=0, translate=0, scale=0, flip=0)
    result = train(data, cfg, tmp_path / "run", progress=False)
    det = Detector.load(result.model_path)
    on_train = evaluate_dataset(det, YoloDataset(data, "train", 96, cache=False)).ap50
    assert on_train >= 0.4 and result.metrics["ap50"] >= 0.25, (on_train, result.metrics["ap50"])


def test_checkpoint_loads_weights_only_and_predicts(run2, toy):
    result, _ = run2
    state = torch.load(result.model_path, weights_only=True)
    assert {"state_dict", "config", "anchors", "sections"} <= set(state)
    assert len(state["anchors"]) == 6 and state["config"]["name"] == "smoke"
    det = Detector.load(result.model_path, conf_threshold=0.01)
    img = YoloDataset(toy, "test", 96).image(0)
    boxes, scores = det.predict(img)
    assert boxes.shape == (len(scores), 4) and boxes.dtype == np.float32
    assert np.all(np.diff(scores) <= 0)
    if len(boxes):
        assert np.all(boxes[:, 2] >= boxes[:, 0]) and boxes[:, 2].max() <= img.shape[1]
    # Evaluating the loaded detector gives the AP written at the end of training.
    m = evaluate_dataset(det, YoloDataset(toy, "test", 96, cache=False))
    assert m.ap50 == pytest.approx(result.metrics["ap50"], abs=1e-9)


def test_same_seed_same_model_and_resume_matches(toy, tmp_path, run2):
    result, _ = run2
    ref = torch.load(result.model_path, weights_only=True)["state_dict"]
    # Interrupted after one epoch, then resumed to two: the same weights as the uninterrupted run.
    train(toy, _cfg(epochs=1), tmp_path / "r", progress=False)
    resumed = train(toy, _cfg(), tmp_path / "r", resume=True, progress=False)
    got = torch.load(resumed.model_path, weights_only=True)["state_dict"]
    for k in ref:
        torch.testing.assert_close(got[k], ref[k], rtol=1e-5, atol=1e-6)
    rows = list(csv.DictReader(open(tmp_path / "r" / "curves.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2]


def test_resume_with_other_config_is_refused(toy, tmp_path):
    train(toy, _cfg(epochs=1), tmp_path / "x", progress=False)
    with pytest.raises(InvalidParameter, match="different configuration.*changed: lr"):
        train(toy, _cfg(epochs=1, lr=0.1), tmp_path / "x", resume=True, progress=False)
    # where it runs is not part of the experiment: another device or thread count resumes
    # (amp too: "auto" depends on the machine, and a checkpoint from before amp existed reads as "off")
    resumed = train(toy, _cfg(epochs=2, device="cpu", threads=1, amp="bf16"), tmp_path / "x", resume=True,
                    progress=False)
    rows = list(csv.DictReader(open(resumed.curves_path)))
    assert [int(r["epoch"]) for r in rows] == [1, 2]


def test_bad_device_names_are_clear_errors(toy, tmp_path):
    from leafkit.detect.infer import resolve_device
    from leafkit.errors import DeviceError

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(None) == resolve_device("auto")
    for bad in ("gpu", "cuda:x", "tpu:0"):
        with pytest.raises(InvalidParameter, match="device must be"):
            resolve_device(bad)
    if not torch.cuda.is_available():
        with pytest.raises(DeviceError, match="no CUDA GPU"):
            resolve_device("cuda")
        with pytest.raises(DeviceError, match="no CUDA GPU"):
            train(toy, _cfg(epochs=1, device="cuda"), tmp_path / "c", progress=False)
    else:
        with pytest.raises(DeviceError, match="CUDA device"):
            resolve_device(f"cuda:{torch.cuda.device_count()}")


def test_loss_is_lower_for_the_right_answer():
    """The loss of a head that predicts the target box exactly is below that of one that does not."""
    torch.manual_seed(0)
    model = build_model("yolov3-tiny", 1, [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)], 0.25, img_size=64)
    heads = [torch.zeros(1, 3, 2, 2, 6), torch.zeros(1, 3, 4, 4, 6)]
    heads[0][..., 4] = -8.0
    heads[1][..., 4] = -8.0
    target = torch.tensor([[0, 0, 24 / 64, 24 / 64, 16 / 64, 16 / 64]])  # centre of cell (1, 1) at stride 16
    for cfg in (LossConfig(box="mse"), LossConfig(box="giou")):
        bad, _ = yolo_loss(heads, target, model.anchors, 64, cfg)
        good_heads = [h.clone() for h in heads]
        good_heads[1][0, 1, 1, 1, 4] = 8.0  # anchor 1 of the fine head is (16, 16): tw = th = 0, txy = 0.5
        good, parts = yolo_loss(good_heads, target, model.anchors, 64, cfg)
        assert good < bad
        if cfg.box == "giou":
            assert parts["box"] == pytest.approx(0.0, abs=1e-6)
        else:  # the centre term is a cross-entropy (Darknet's gradient): at its minimum, not at 0
            g = good_heads[1].clone().requires_grad_(True)
            loss, _ = yolo_loss([good_heads[0], g], target, model.anchors, 64, LossConfig(box="mse", lambda_obj=0.0))
            loss.backward()
            assert g.grad[0, 1, 1, 1, :4].abs().max() < 1e-6


@pytest.mark.parametrize("s", [1.0, 2.0])
def test_mse_box_loss_has_darknets_gradients(s):
    """Darknet's yolo layer (delta_yolo_box; backward without the logistic's derivative) and the paper:
    d loss / d t = scale * (offset - target) for the centre, scale * (tw - target) for the size, scale = 2 - w h."""
    model = build_model("yolov3-tiny", 1, [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)], 0.25, img_size=64)
    heads = [torch.zeros(1, 3, 2, 2, 6), torch.zeros(1, 3, 4, 4, 6, requires_grad=True)]
    raw = torch.tensor([2.0, -1.0, 0.3, -0.2])
    with torch.no_grad():
        heads[1][0, 1, 1, 1, :4] = raw
    cx, cy, w, h = 0.3, 0.36, 20 / 64, 14 / 64  # centre in cell (1, 1) at stride 16: offsets (0.2, 0.44)
    target = torch.tensor([[0, 0, cx, cy, w, h]])
    cfg = LossConfig(box="mse", lambda_obj=0.0, lambda_noobj=0.0, lambda_cls=0.0)
    loss, _ = yolo_loss(heads, target, model.anchors, 64, cfg, [s, s])
    loss.backward()
    g = heads[1].grad[0, 1, 1, 1, :4]
    scale = 2 - w * h
    offset = torch.sigmoid(raw[:2]) * s - (s - 1) / 2
    want_xy = scale * (offset - torch.tensor([cx * 64 / 16 - 1, cy * 64 / 16 - 1]))
    want_wh = scale * (raw[2:] - torch.log(torch.tensor([20 / 16, 14 / 16])))  # anchor 1 of the fine head: 16 x 16
    torch.testing.assert_close(g[:2], want_xy, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(g[2:], want_wh, rtol=1e-5, atol=1e-6)
    assert heads[1].grad.abs().sum() == pytest.approx(g.abs().sum().item(), rel=1e-6)  # only that prediction


def test_configs_and_schedule():
    thesis = CONFIGS["thesis"]()
    assert (thesis.epochs, thesis.batch_size, thesis.img_size, thesis.optimizer) == (200, 16, 736, "sgd")
    assert (thesis.lr, thesis.momentum, thesis.weight_decay, thesis.step_size, thesis.gamma) == (0.001, 0.9, 0.0005, 10, 0.1)
    assert (thesis.brightness, thesis.translate, thesis.scale, thesis.flip) == (0.18, 0.12, 0.16, 0.5)
    assert thesis.lr_at(0) == 0.001 and thesis.lr_at(10) == pytest.approx(1e-4)
    assert thesis.lr_at(199) == pytest.approx(1e-22, rel=1e-6)
    multi = CONFIGS["thesis-multistep"]()
    assert multi.milestones == (160, 180)
    assert multi.lr_at(100) == pytest.approx(1e-3) and multi.lr_at(185) == pytest.approx(1e-5)
    # fewer epochs move the drops with them (80 % and 90 %), so the rate still falls
    short = get_config("thesis-multistep", epochs=50)
    assert short.milestones == (40, 45) and short.lr_at(49) == pytest.approx(1e-5)
    assert get_config("thesis-multistep", epochs=50, milestones=(10, 20)).milestones == (10, 20)
    with pytest.raises(InvalidParameter, match="never drop"):
        TrainConfig(epochs=50, lr_schedule="multistep", milestones=(160, 180))
    quick = CONFIGS["quick"]()
    assert quick.lr_at(quick.epochs) == pytest.approx(quick.lr * quick.min_lr_ratio)
    with pytest.raises(InvalidParameter, match="img_size"):
        TrainConfig(img_size=100)
    with pytest.raises(InvalidParameter, match="quick"):
        get_config("fast")


def test_bad_checkpoints(tmp_path):
    with pytest.raises(DataNotFound, match="absent.pt"):
        Detector.load(tmp_path / "absent.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(FileFormatError, match="junk.pt"):
        Detector.load(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(FileFormatError, match="other.pt.*leafkit-yolo"):
        Detector.load(tmp_path / "other.pt")


def test_detector_rejects_bad_images(run2):
    det = Detector.load(run2[0].model_path)
    with pytest.raises(InvalidParameter, match="shape"):
        det.predict(np.zeros((10, 10, 5), np.uint8))
    with pytest.raises(InvalidParameter, match="uint8"):
        det.predict(np.zeros((10, 10, 3), np.float32))


def test_weight_ema_follows_its_formula():
    """After each update the average is d * average + (1 - d) * weights, d = decay (1 - exp(-n / ramp))."""
    from leafkit.detect.train import WeightEMA

    torch.manual_seed(1)
    model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
    ema = WeightEMA(model, decay=0.9, ramp=2.0)
    start = {k: v.clone() for k, v in model.state_dict().items()}
    expected = {k: v.clone().double() for k, v in start.items()}
    for n in (1, 2, 3):
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p))
        model.train()(torch.randn(2, 3, 8, 8))  # moves the batch-norm statistics too
        ema.update(model)
        d = 0.9 * (1 - math.exp(-n / 2.0))
        for k, v in model.state_dict().items():
            if v.dtype.is_floating_point:
                expected[k] = d * expected[k] + (1 - d) * v.double()
            else:
                expected[k] = v.clone().double()
    for k, v in ema.model.state_dict().items():
        torch.testing.assert_close(v.double(), expected[k], rtol=1e-5, atol=1e-6)
    assert not torch.allclose(ema.model[0].weight, model[0].weight)
    assert not any(p.requires_grad for p in ema.model.parameters())


def test_resume_with_weight_ema_matches(toy, tmp_path):
    """The averaged weights are part of the resume state: interrupted + resumed == uninterrupted."""
    kw = dict(ema_decay=0.99, ema_ramp=5.0, eval_every=0)
    ref = train(toy, _cfg(**kw), tmp_path / "a", progress=False)
    train(toy, _cfg(epochs=1, **kw), tmp_path / "b", progress=False)
    resumed = train(toy, _cfg(**kw), tmp_path / "b", resume=True, progress=False)
    a = torch.load(ref.model_path, weights_only=True)["state_dict"]
    b = torch.load(resumed.model_path, weights_only=True)["state_dict"]
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-6)
    last = torch.load(tmp_path / "a" / "last.pt", weights_only=True)
    # model.pt holds the average, last.pt the raw weights beside it.
    assert any(not torch.equal(last["state_dict"][k], a[k]) for k in a if a[k].dtype.is_floating_point)
    torch.testing.assert_close(last["ema_state_dict"]["layers.0.conv.weight"], a["layers.0.conv.weight"])


def test_objectness_target_iou_option():
    """With obj_iou_target the responsible cell's objectness target is the IoU of its box, not 1."""
    model = build_model("yolov3-tiny", 1, [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)], 0.25, img_size=64)
    heads = [torch.zeros(1, 3, 2, 2, 6), torch.zeros(1, 3, 4, 4, 6)]
    heads[0][..., 4] = -8.0
    heads[1][..., 4] = -8.0
    target = torch.tensor([[0, 0, 24 / 64, 24 / 64, 8 / 64, 16 / 64]])  # (8, 16) box, anchor (16, 16): IoU 0.5
    base = dict(box="giou", ignore_thresh=1.0)
    for logit in (-2.0, 0.0, 3.0):
        h = [x.clone() for x in heads]
        h[1][0, :, 1, 1, 4] = logit
        _, one = yolo_loss(h, target, model.anchors, 64, LossConfig(**base))
        _, iou = yolo_loss(h, target, model.anchors, 64, LossConfig(**base, obj_iou_target=True))
        p = torch.sigmoid(torch.tensor(logit))
        # The only positive is anchor 1 of the fine head; all other terms are the same in both runs.
        bce = lambda t, p=p: float(-(t * torch.log(p) + (1 - t) * torch.log(1 - p)))  # noqa: E731
        assert iou["obj"] - one["obj"] == pytest.approx(bce(0.5) - bce(1.0), abs=1e-4)


def test_bfloat16_autocast_trains_like_float32(toy, tmp_path, run2):
    """amp="bf16": the same first-epoch loss to bfloat16's precision, the loss falls, weights stay float32."""
    from leafkit.detect.train import amp_enabled

    dev = torch.device("cpu")
    assert amp_enabled("off", dev) is False and amp_enabled("bf16", dev) is True
    assert amp_enabled("auto", dev) is bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    with pytest.raises(InvalidParameter, match="amp"):
        _cfg(amp="fp8")
    result, out = train(toy, _cfg(amp="bf16"), tmp_path / "bf16", progress=False), tmp_path / "bf16"
    rows = list(csv.DictReader(open(out / "curves.csv")))
    ref = list(csv.DictReader(open(run2[1] / "curves.csv")))
    assert float(rows[1]["train_loss"]) < float(rows[0]["train_loss"])
    assert float(rows[0]["train_loss"]) == pytest.approx(float(ref[0]["train_loss"]), rel=0.05)
    assert float(rows[0]["train_loss"]) != float(ref[0]["train_loss"])  # it did run in bfloat16
    state = torch.load(result.model_path, weights_only=True)
    assert all(v.dtype in (torch.float32, torch.int64) for v in state["state_dict"].values())
    assert math.isfinite(result.metrics["ap50"])


def test_thesis_multistep_run_can_be_extended_and_old_checkpoints_load(toy, tmp_path):
    """Resuming a thesis-multistep run with more epochs keeps the drops it was trained with (a longer
    --epochs would move them to 80 % / 90 % of the new count), and a saved config whose drops lie
    beyond its epochs (written before that was refused) still reads."""
    kw = dict(epochs=3, img_size=64, width=0.125, depth=0.1, batch_size=4, eval_every=3, threads=1, arch="yolov3-tiny")
    first = get_config("thesis-multistep", **kw)
    assert first.milestones == (2, 2)
    train(toy, first, tmp_path / "m", progress=False)
    longer = get_config("thesis-multistep", **{**kw, "epochs": 5})
    assert longer.milestones == (4, 4)
    res = train(toy, longer, tmp_path / "m", resume=True, progress=False)
    rows = list(csv.DictReader(open(res.curves_path)))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4, 5]
    saved = torch.load(tmp_path / "m" / "last.pt", weights_only=True)["config"]
    assert saved["milestones"] == [2, 2] and saved["epochs"] == 5
    old = TrainConfig.from_dict({**first.to_dict(), "epochs": 20, "milestones": [160, 180]})
    assert old.lr_schedule == "multistep" and old.milestones == (160, 180)


def test_boxes_that_clip_to_nothing_are_dropped(monkeypatch):
    """A box wholly in the letterbox padding clips to zero area in the image: it is not a detection."""
    from leafkit.detect import infer

    model = build_model("yolov3-tiny", 1, [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)], 0.25, img_size=64)
    det = Detector(model, img_size=64, conf_threshold=0.01)
    # 64 x 32 image -> letterbox 64 x 64 with 16 px of padding above and below
    fake = [(torch.tensor([[10.0, 20.0, 30.0, 40.0], [5.0, 50.0, 40.0, 60.0], [0.0, 2.0, 10.0, 14.0]]),
             torch.tensor([0.9, 0.8, 0.7]), torch.zeros(3))]
    monkeypatch.setattr(infer, "postprocess", lambda *a, **k: fake)
    boxes, scores = det.predict(np.zeros((32, 64, 3), np.uint8))
    assert boxes.tolist() == [[10.0, 4.0, 30.0, 24.0]]  # the two boxes in the padding (below, above) are gone
    assert scores.tolist() == pytest.approx([0.9])


def _positives(heads, target, cfg, scales):
    """Cells whose objectness the loss pushes up: the gradient of BCE(0.5 -> 1) is negative there."""
    heads = [h.clone().requires_grad_(True) for h in heads]
    model = build_model("yolov3-tiny", 1, [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)], 0.25, img_size=64)
    loss, _ = yolo_loss(heads, target, model.anchors, 64, cfg, scales)
    loss.backward()
    return [{tuple(int(v) for v in idx) for idx in torch.nonzero(h.grad[..., 4] < 0)} for h in heads]


def test_neighbour_cells_match_the_geometric_rule():
    """YOLOv5's assignment: a box is learnt by every cell (of its anchor) whose centre lies within one
    cell along one axis and half a cell along the other of the box's centre -- its own cell and the
    two neighbours across the nearer edges -- checked against that rule cell by cell."""
    gen = torch.Generator().manual_seed(4)
    for _ in range(20):
        heads = [torch.zeros(2, 3, 2, 2, 6), torch.zeros(2, 3, 4, 4, 6)]
        # one box per image, shaped like anchor 1 of the fine head (16 x 16): only that anchor learns it
        c = torch.rand(2, 2, generator=gen) * 0.96 + 0.02
        target = torch.tensor([[b, 0, float(c[b, 0]), float(c[b, 1]), 0.25, 0.25] for b in range(2)])
        cfg = LossConfig(box="giou", ignore_thresh=1.0, neighbour_cells=True)
        coarse, fine = _positives(heads, target, cfg, [2.0, 2.0])
        assert coarse == set()
        want = set()
        for b in range(2):
            cx, cy = float(c[b, 0]) * 4, float(c[b, 1]) * 4  # in fine-head cells
            for j in range(4):
                for i in range(4):
                    dx, dy = abs(cx - (i + 0.5)), abs(cy - (j + 0.5))
                    if (dx < 1.0 and dy < 0.5) or (dx < 0.5 and dy < 1.0):
                        want.add((b, 1, j, i))
        assert fine == want
        # without the option only the cell holding the centre learns the box
        _, own = _positives(heads, target, LossConfig(box="giou", ignore_thresh=1.0), [2.0, 2.0])
        assert own == {(b, 1, int(c[b, 1] * 4), int(c[b, 0] * 4)) for b in range(2)}


def test_neighbour_cells_need_wide_centres_and_the_giou_loss(toy, tmp_path):
    heads = [torch.zeros(1, 3, 2, 2, 6), torch.zeros(1, 3, 4, 4, 6)]
    target = torch.tensor([[0, 0, 0.4, 0.4, 0.25, 0.25]])
    anchors = build_model("yolov3-tiny", 1, width=0.25, img_size=64).anchors
    with pytest.raises(InvalidParameter, match="scale_x_y >= 2"):
        yolo_loss(heads, target, anchors, 64, LossConfig(box="giou", neighbour_cells=True))
    with pytest.raises(InvalidParameter, match="giou"):
        yolo_loss(heads, target, anchors, 64, LossConfig(box="mse", neighbour_cells=True), [2.0, 2.0])
    for bad in (dict(neighbour_cells=True), dict(neighbour_cells=True, scale_xy=2.0, box_loss="mse"),
                dict(scale_xy=0.5), dict(scale_xy=5.0)):
        with pytest.raises(InvalidParameter, match="scale_xy|neighbour_cells"):
            TrainConfig(**bad)
    # a run with both trains, and its checkpoint decodes as it was trained
    result = train(toy, _cfg(scale_xy=2.0, neighbour_cells=True, box_loss="giou"), tmp_path / "n", progress=False)
    rows = list(csv.DictReader(open(result.curves_path)))
    assert float(rows[1]["train_loss"]) < float(rows[0]["train_loss"]) and math.isfinite(result.metrics["ap50"])
    assert Detector.load(tmp_path / "n" / "model.pt").model.scales_xy == [2.0, 2.0]


def _copy_toy(toy, dst):
    import shutil

    shutil.copytree(toy, dst)
    return dst


def test_force_keeps_the_old_run_until_the_new_one_can_start(toy, run2, tmp_path):
    import shutil

    _, old = run2
    run = tmp_path / "run"
    shutil.copytree(old, run)
    before = (run / "model.pt").read_bytes()
    bad = _copy_toy(toy, tmp_path / "bad")
    (bad / "images" / "train" / "train_0005.png").write_bytes(b"not a png")  # an unreadable training image
    with pytest.raises(FileFormatError, match="train_0005.png"):
        train(bad, _cfg(), run, progress=False, start_over=True)
    assert (run / "model.pt").read_bytes() == before and (run / "last.pt").exists()


@pytest.mark.parametrize("kw, words", [
    ({"lr": -1}, "lr must be a number in (0, 1]"), ({"momentum": 2}, "momentum"), ({"step_size": 0}, "step_size"),
    ({"gamma": -1}, "gamma"), ({"weight_decay": -1}, "weight_decay"), ({"ignore_thresh": 5}, "ignore_thresh"),
    ({"min_lr_ratio": -5}, "min_lr_ratio"), ({"warmup_epochs": -3}, "warmup_epochs"), ({"width": 0}, "width"),
    ({"score_threshold": 1.5}, "score_threshold"), ({"nms_iou": 0}, "nms_iou"),
])
def test_settings_out_of_range_are_refused_before_training(kw, words):
    with pytest.raises(InvalidParameter, match=words.replace("(", r"\(").replace("]", r"\]")):
        _cfg(**kw)


def test_label_files_that_pair_with_no_image_are_named(toy, tmp_path):
    ds = _copy_toy(toy, tmp_path / "pm")
    (ds / "labels" / "train" / "train_0001.txt").rename(ds / "labels" / "train" / "train_0001.png.txt")
    with pytest.warns(UserWarning, match=r"1 label file\(s\) in .* pair with no image.*train_0001\.png\.txt"):
        YoloDataset(ds, "train", 96)
    (ds / "images" / "train" / "IMG_7.HEIC").write_bytes(b"\x00\x00\x00\x18ftypheic")
    with pytest.warns(UserWarning, match=r"1 image\(s\) left out \(e\.g\. IMG_7\.HEIC\): OpenCV cannot read \.heic"):
        YoloDataset(ds, "train", 96)


def test_resume_refuses_other_data_and_counts_every_session(toy, tmp_path):
    run = tmp_path / "r"
    train(toy, _cfg(epochs=1), run, progress=False)
    first = torch.load(run / "last.pt", weights_only=True)["train_seconds"]
    other = _copy_toy(toy, tmp_path / "other")
    lab = other / "labels" / "train" / "train_0000.txt"
    lab.write_text(lab.read_text() + "0 0.5 0.5 0.1 0.1\n")  # one more box: other labels
    with pytest.raises(InvalidParameter, match="it was trained on other data"):
        train(other, _cfg(), run, resume=True, progress=False)
    moved = _copy_toy(toy, tmp_path / "moved")  # the same data elsewhere resumes
    logs = []
    res = train(moved, _cfg(), run, resume=True, progress=False, log=logs.append)
    assert res.metrics["train_seconds"] > first and res.metrics["epochs"] == 2
    logs.clear()
    train(moved, _cfg(), run, resume=True, progress=False, log=logs.append)  # finished: nothing to train
    assert any("has trained all 2 epochs: nothing to train" in m for m in logs)


def test_a_test_split_without_boxes_is_said(toy, tmp_path):
    ds = _copy_toy(toy, tmp_path / "nogt")
    for p in (ds / "labels" / "test").iterdir():
        p.unlink()
    logs = []
    train(ds, _cfg(epochs=1), tmp_path / "r", progress=False, log=logs.append)
    assert any("has no labelled box: its AP@0.5 is not defined" in m for m in logs)


def test_resuming_a_run_of_the_earlier_mse_box_loss_is_said(toy, tmp_path):
    from leafkit.detect.infer import load_checkpoint, model_from_checkpoint, save_checkpoint
    from leafkit.detect.loss import MSE_BOX_LOSS_VERSION

    out = tmp_path / "mse"
    train(toy, _cfg(epochs=1, box_loss="mse"), out, progress=False)
    state = load_checkpoint(out / "last.pt")
    assert state["mse_box_loss_version"] == MSE_BOX_LOSS_VERSION == 2
    said = []
    train(toy, _cfg(epochs=2, box_loss="mse"), out, resume=True, progress=False, log=said.append)
    assert not any("earlier form" in m for m in said)
    # a last.pt written before the version was recorded: the box loss then was version 1
    state = load_checkpoint(out / "last.pt")
    old = {k: v for k, v in state.items() if k not in ("state_dict", "sections", "anchors", "mse_box_loss_version")}
    old["epoch"] = 0
    save_checkpoint(out / "last.pt", model_from_checkpoint(state, out / "last.pt"), old)
    said.clear()
    train(toy, _cfg(epochs=2, box_loss="mse"), out, resume=True, progress=False, log=said.append)
    assert any("earlier form of the mse box loss (version 1; now 2" in m for m in said), said
