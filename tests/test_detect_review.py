"""Review of the detector area: resume semantics, devices, Darknet files that are not what they claim,
Darknet options leafkit does not implement, and bad images inside a dataset."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest
import torch

from leafkit.cli import main
from leafkit.detect.darknet import from_darknet, parse_cfg, save_weights, write_cfg
from leafkit.detect.infer import Detector, evaluate_dataset, load_checkpoint, resolve_device
from leafkit.detect.model import YOLO, build_model
from leafkit.detect.toy import make_shapes_dataset
from leafkit.detect.train import get_config, train
from leafkit.errors import DataNotFound, DeviceError, FileFormatError, InvalidParameter


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_shapes_dataset(tmp_path_factory.mktemp("toy"), n_train=8, n_test=3, seed=5)


def _cfg(**kw):
    base = dict(epochs=2, img_size=64, width=0.25, batch_size=4, threads=1, eval_every=1)
    base.update(kw)
    return get_config("smoke", **base)


# --- devices -------------------------------------------------------------------------------------


@pytest.mark.skipif(torch.backends.mps.is_available(), reason="this machine has an MPS device")
def test_an_mps_device_this_machine_lacks_is_a_device_error(toy, tmp_path):
    with pytest.raises(DeviceError, match="mps"):
        resolve_device("mps")
    with pytest.raises(DeviceError, match="mps"):
        train(toy, _cfg(epochs=1, device="mps"), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()  # refused before the run folder is made


# --- resume --------------------------------------------------------------------------------------


def _interrupt_after(n_epochs: int):
    """A training log that stops the run (as Ctrl-C would) once ``n_epochs`` epochs are saved."""

    def log(msg: str) -> None:
        if msg.startswith(f"epoch {n_epochs + 1}:"):
            raise KeyboardInterrupt

    return log


def test_resume_with_fewer_epochs_than_trained_is_refused(toy, tmp_path):
    run = tmp_path / "run"
    train(toy, _cfg(epochs=2), run, progress=False)
    before = (run / "model.pt").read_bytes()
    with pytest.raises(InvalidParameter, match="2 epochs.*--epochs 1"):
        train(toy, _cfg(epochs=1), run, resume=True, progress=False)
    assert (run / "model.pt").read_bytes() == before
    # more epochs extend the run, and the log says so
    msgs = []
    train(toy, _cfg(epochs=3), run, resume=True, progress=False, log=msgs.append)
    assert any("epochs (2 -> 3)" in m for m in msgs)


def test_cli_resume_continues_to_the_runs_own_epoch_count(toy, tmp_path, capsys):
    """`--resume` without `--epochs` finishes the interrupted run, not the named config's default
    (smoke's is 1: the interrupted 3-epoch run used to "finish" after its first epoch)."""
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(toy, get_config("smoke", epochs=3, img_size=64, threads=1), run, progress=False,
              log=_interrupt_after(1))
    assert load_checkpoint(run / "last.pt")["epoch"] == 0
    assert main(["train", "--data", str(toy), "--config", "smoke", "--out", str(run), "--img-size", "64",
                 "--threads", "1", "--resume"]) == 0
    rows = list(csv.DictReader(open(run / "curves.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    assert load_checkpoint(run / "model.pt")["config"]["epochs"] == 3


def test_cli_resume_without_last_pt_does_not_replace_a_finished_model(toy, tmp_path, capsys):
    run = tmp_path / "run"
    train(toy, get_config("smoke", img_size=64, threads=1), run, progress=False)
    (run / "last.pt").unlink()
    before = (run / "model.pt").read_bytes()
    capsys.readouterr()
    rc = main(["train", "--data", str(toy), "--config", "smoke", "--out", str(run), "--img-size", "64",
               "--threads", "1", "--resume"])
    err = capsys.readouterr().err
    assert rc == 2 and "last.pt" in err and "--force" in err and err.count("\n") == 1
    assert (run / "model.pt").read_bytes() == before


# --- Darknet files -------------------------------------------------------------------------------


def test_a_weights_file_given_as_the_cfg_is_one_clear_error(tmp_path):
    model = build_model("yolov3-tiny", 1, width=0.125, img_size=64)
    cfg = tmp_path / "m.cfg"
    cfg.write_text(write_cfg(model.sections))
    save_weights(model, tmp_path / "m.weights")
    with pytest.raises(FileFormatError, match=r"m\.weights.*not a Darknet \.cfg text file"):
        from_darknet(tmp_path / "m.weights", cfg)  # arguments swapped
    with pytest.raises(DataNotFound, match="is a folder"):
        from_darknet(tmp_path, tmp_path / "m.weights")
    with pytest.raises(DataNotFound, match="is a folder"):
        from_darknet(cfg, tmp_path)
    # a cfg saved by a Windows editor (byte-order mark, CRLF) reads as the same network
    bom = tmp_path / "bom.cfg"
    bom.write_bytes(b"\xef\xbb\xbf" + write_cfg(model.sections).replace("\n", "\r\n").encode())
    assert len(from_darknet(bom, tmp_path / "m.weights").layers) == len(model.layers)


def test_a_darknet_weights_file_given_to_detect_says_how_to_load_it(tmp_path):
    model = build_model("yolov3-tiny", 1, width=0.125, img_size=64)
    save_weights(model, tmp_path / "yolov3-leaf.weights")
    with pytest.raises(FileFormatError, match="Darknet.*from_darknet"):
        Detector.load(tmp_path / "yolov3-leaf.weights")
    (tmp_path / "yolov3-leaf.cfg").write_text(write_cfg(model.sections))
    with pytest.raises(FileFormatError, match="Darknet.*from_darknet"):
        load_checkpoint(tmp_path / "yolov3-leaf.cfg")


@pytest.mark.parametrize(
    ("kind", "option", "value"),
    [
        ("shortcut", "activation", "leaky"),
        ("route", "groups", 2),
        ("yolo", "new_coords", 1),
        ("upsample", "stride", -2),
        ("upsample", "scale", 2.0),
        ("convolutional", "groups", 2),
        ("convolutional", "dilation", 2),
    ],
)
def test_darknet_options_that_change_the_network_are_refused_not_ignored(kind, option, value):
    sections = build_model("yolov3", 1, width=0.125, depth=0.2, img_size=64).sections
    i = next(k for k, s in enumerate(sections) if s["type"] == kind)
    sections[i] = {**sections[i], option: value}
    with pytest.raises(FileFormatError, match=rf"\[{kind}\].*{option}"):
        YOLO(parse_cfg(write_cfg(sections)))


def test_the_published_values_of_those_options_still_load():
    sections = build_model("yolov3", 1, width=0.125, depth=0.2, img_size=64).sections
    for s in sections:
        if s["type"] == "shortcut":
            s["activation"] = "linear"
        if s["type"] == "yolo":
            s["scale_x_y"] = 1.0
        if s["type"] == "convolutional":
            s["groups"], s["dilation"] = 1, 1
        if s["type"] == "upsample":
            s["scale"] = 1
    with_options = YOLO(parse_cfg(write_cfg(sections)))
    plain = build_model("yolov3", 1, width=0.125, depth=0.2, img_size=64)
    # the defaults written out build the very same network: same layers, same parameter shapes
    assert [type(m).__name__ for m in with_options.layers] == [type(m).__name__ for m in plain.layers]
    assert {k: v.shape for k, v in with_options.state_dict().items()} == {k: v.shape for k, v in plain.state_dict().items()}


# --- bad images inside a dataset -----------------------------------------------------------------


@pytest.fixture
def toy_with_tiny_test_image(toy, tmp_path):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(toy, data)
    cv2.imwrite(str(data / "images" / "test" / "zz_tiny.png"), np.zeros((5, 6, 3), np.uint8))
    return data


def test_evaluation_names_the_image_it_cannot_use(toy_with_tiny_test_image):
    from leafkit.detect.data import YoloDataset

    det = Detector(build_model("yolov3-tiny", 1, width=0.25, img_size=64), conf_threshold=0.01)
    ds = YoloDataset(toy_with_tiny_test_image, "test", 64, cache=False)
    with pytest.raises(InvalidParameter, match=r"zz_tiny\.png is 6 x 5 pixels"):
        evaluate_dataset(det, ds)


def test_training_checks_the_test_images_before_the_first_epoch(toy_with_tiny_test_image, tmp_path):
    msgs = []
    with pytest.raises(InvalidParameter, match=r"zz_tiny\.png"):
        train(toy_with_tiny_test_image, _cfg(epochs=1), tmp_path / "run", progress=False, log=msgs.append)
    assert not any(m.startswith("epoch") for m in msgs)
    assert not (tmp_path / "run" / "last.pt").exists()


def test_a_darknet_model_saved_as_a_checkpoint_runs_in_leafkit_detect(tmp_path, capsys):
    """The route docs/detection.md gives from Darknet's .cfg + .weights to `leafkit detect`."""
    from leafkit.detect.infer import save_checkpoint

    torch.manual_seed(0)
    model = build_model("yolov3-tiny", 80, width=0.125, img_size=64)  # a COCO-like head: 80 classes
    (tmp_path / "m.cfg").write_text(write_cfg(model.sections))
    save_weights(model, tmp_path / "m.weights")
    dn = from_darknet(tmp_path / "m.cfg", tmp_path / "m.weights")
    save_checkpoint(tmp_path / "m.pt", dn)
    img = np.random.default_rng(0).integers(0, 255, (48, 80, 3), dtype=np.uint8)
    want = Detector(dn, img_size=64, conf_threshold=0.001).predict(img)
    got = Detector.load(tmp_path / "m.pt", conf_threshold=0.001).predict(img)
    for a, b in zip(want, got, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-4)
    cv2.imwrite(str(tmp_path / "a.png"), img[..., ::-1])
    capsys.readouterr()
    assert main(["detect", "--weights", str(tmp_path / "m.pt"), str(tmp_path / "a.png"), "--json"]) == 0


def test_force_with_a_mistyped_data_folder_keeps_the_trained_run(toy, tmp_path, capsys):
    run = tmp_path / "run"
    train(toy, get_config("smoke", img_size=64, threads=1), run, progress=False)
    before = (run / "model.pt").read_bytes()
    capsys.readouterr()
    rc = main(["train", "--data", str(tmp_path / "typo"), "--config", "smoke", "--out", str(run), "--img-size", "64",
               "--force"])
    assert rc == 2 and "typo" in capsys.readouterr().err
    assert (run / "model.pt").read_bytes() == before and (run / "last.pt").is_file()
    # with the right folder --force starts over: the old files go before the first epoch
    msgs = []
    train(toy, get_config("smoke", img_size=64, threads=1, seed=1), run, progress=False, start_over=True,
          log=lambda m: msgs.append((m, (run / "model.pt").exists())))
    assert msgs[0][1] is False  # gone by the time training starts
    assert load_checkpoint(run / "model.pt")["config"]["seed"] == 1


def _darknet_maxpool(x: np.ndarray, size: int, stride: int, padding: int | None = None) -> np.ndarray:
    """Darknet's maxpool_layer.c in numpy: output (w + padding - size) // stride + 1 wide, window origin
    -(padding // 2), cells outside the input skipped (padding defaults to size - 1)."""
    padding = size - 1 if padding is None else padding
    c, h, w = x.shape
    oh, ow = (h + padding - size) // stride + 1, (w + padding - size) // stride + 1
    off = -(padding // 2)
    out = np.full((c, oh, ow), -np.inf, np.float32)
    for i in range(oh):
        for j in range(ow):
            for n in range(size):
                for m in range(size):
                    y, xx = off + i * stride + n, off + j * stride + m
                    if 0 <= y < h and 0 <= xx < w:
                        out[:, i, j] = np.maximum(out[:, i, j], x[:, y, xx])
    return out


@pytest.mark.parametrize(("size", "stride", "padding", "side"),
                         [(5, 1, None, 13), (9, 1, None, 13), (13, 1, None, 13), (2, 1, None, 13),
                          (2, 2, None, 13), (2, 2, None, 26), (3, 2, None, 13), (3, 1, 0, 9)])
def test_maxpool_is_darknets(size, stride, padding, side):
    """YOLOv3-SPP's stride-1 pools of size 5, 9 and 13 centre their window (they were shifted by
    (size - 1) / 2 cells); a stride-2 pool of an odd map keeps Darknet's partial last window."""
    from leafkit.detect.model import _MaxPool

    x = np.random.default_rng(side + size).normal(size=(2, side, side)).astype(np.float32)
    pool = _MaxPool(size, stride) if padding is None else _MaxPool(size, stride, padding)
    got = pool(torch.from_numpy(x)[None])[0].numpy()
    np.testing.assert_array_equal(got, _darknet_maxpool(x, size, stride, padding))


def test_a_network_with_yolov3_spps_block_loads_from_cfg_text():
    text = """[net]
width=64
height=64
channels=3
[convolutional]
batch_normalize=1
filters=8
size=3
stride=4
pad=1
activation=leaky
### SPP ###
[maxpool]
stride=1
size=5
[route]
layers=-2
[maxpool]
stride=1
size=9
[route]
layers=-4
[maxpool]
stride=1
size=13
[route]
layers=-1,-3,-5,-6
### End SPP ###
[convolutional]
size=1
stride=1
pad=1
filters=18
activation=linear
[yolo]
mask = 0,1,2
anchors = 10,13,  16,30,  33,23
classes=1
num=3
"""
    model = YOLO(parse_cfg(text)).eval()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        feat = model.layers[0](x)
        (head,) = model(x)
    assert head.shape == (1, 3, 16, 16, 6)
    got = model.layers[1](feat)[0].numpy()
    np.testing.assert_array_equal(got, _darknet_maxpool(feat[0].numpy(), 5, 1))


def test_network_input_not_a_multiple_of_32_is_refused_in_one_line():
    m = build_model("yolov3-tiny", width=0.25, img_size=96).eval()
    with pytest.raises(InvalidParameter, match="multiples of 32"):
        m(torch.zeros(1, 3, 100, 96))
    assert [t.shape[2] for t in m(torch.zeros(1, 3, 96, 96))] == [3, 6]


def test_resume_and_force_together_are_refused_before_anything_is_touched(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "model.pt").write_bytes(b"a trained model")
    assert main(["train", "--data", str(tmp_path / "nodata"), "--config", "smoke", "--out", str(run),
                 "--resume", "--force"]) == 2
    assert "give one of them" in capsys.readouterr().err
    assert (run / "model.pt").read_bytes() == b"a trained model"


def test_resume_from_a_last_pt_without_random_state_goes_on_and_says_so(toy, tmp_path):
    run = tmp_path / "run"
    train(toy, _cfg(epochs=1), run, progress=False)
    state = torch.load(run / "last.pt", weights_only=True)
    del state["torch_rng"]  # an older or hand-made checkpoint
    torch.save(state, run / "last.pt")
    msgs = []
    train(toy, _cfg(epochs=2), run, resume=True, progress=False, log=msgs.append)
    assert any("holds no random state" in m for m in msgs)
    rows = list(csv.DictReader(open(run / "curves.csv")))
    assert [r["epoch"] for r in rows] == ["1", "2"]
