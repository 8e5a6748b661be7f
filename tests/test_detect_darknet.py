"""Darknet .cfg / .weights interop: weights written in Darknet's layout load into the right tensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from leafkit.detect.darknet import from_darknet, load_weights, parse_cfg, to_darknet, write_cfg
from leafkit.detect.model import YOLO, build_model
from leafkit.errors import DataNotFound, FileFormatError

# Darknet's yolov3-tiny.cfg as published (comments, spacing and all), with the channel counts
# divided by 8 and one class, so the test network is small.
TINY_CFG = """
[net]
# Testing
batch=1
subdivisions=1
# Training
# batch=64
# subdivisions=2
width=64
height=64
channels=3
momentum=0.9
decay=0.0005
angle=0
saturation = 1.5
exposure = 1.5
hue=.1

learning_rate=0.001
burn_in=1000
max_batches = 500200
policy=steps
steps=400000,450000
scales=.1,.1

[convolutional]
batch_normalize=1
filters=2
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=4
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=8
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=16
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=32
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=64
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=1

[convolutional]
batch_normalize=1
filters=128
size=3
stride=1
pad=1
activation=leaky

###########

[convolutional]
batch_normalize=1
filters=32
size=1
stride=1
pad=1
activation=leaky

[convolutional]
batch_normalize=1
filters=64
size=3
stride=1
pad=1
activation=leaky

[convolutional]
size=1
stride=1
pad=1
filters=18
activation=linear



[yolo]
mask = 3,4,5
anchors = 10,14,  23,27,  37,58,  81,82,  135,169,  344,319
classes=1
num=6
jitter=.3
ignore_thresh = .7
truth_thresh = 1
random=1

[route]
layers = -4

[convolutional]
batch_normalize=1
filters=16
size=1
stride=1
pad=1
activation=leaky

[upsample]
stride=2

[route]
layers = -1, 8

[convolutional]
batch_normalize=1
filters=32
size=3
stride=1
pad=1
activation=leaky

[convolutional]
size=1
stride=1
pad=1
filters=18
activation=linear

[yolo]
mask = 0,1,2
anchors = 10,14,  23,27,  37,58,  81,82,  135,169,  344,319
classes=1
num=6
jitter=.3
ignore_thresh = .7
truth_thresh = 1
random=1
"""


def _write_darknet_weights(path, sections, rng, version=(0, 2, 0)):
    """Independent writer of Darknet's layout (src/parser.c save_convolutional_weights)."""
    arrays = []
    channels = [3]
    outs = []
    for i, sec in enumerate(sections[1:]):
        t = sec["type"]
        cin = outs[-1] if outs else channels[0]
        if t == "convolutional":
            f, k = sec["filters"], sec["size"]
            layer = {}
            if sec.get("batch_normalize"):
                layer["beta"] = rng.normal(0, 0.1, f)
                layer["gamma"] = rng.uniform(0.5, 1.5, f)
                layer["mean"] = rng.normal(0, 0.1, f)
                layer["var"] = rng.uniform(0.5, 2.0, f)
            else:
                layer["bias"] = rng.normal(0, 0.1, f)
            layer["kernel"] = rng.normal(0, 0.2, (f, cin, k, k))
            arrays.append((i, layer))
            outs.append(f)
        elif t == "route":
            refs = [r if r >= 0 else i + r for r in sec["layers"]]
            outs.append(sum(outs[r] for r in refs))
        else:
            outs.append(cin)
    with open(path, "wb") as fh:
        np.array(version, dtype="<i4").tofile(fh)
        np.array([12345], dtype="<i8" if version[0] * 10 + version[1] >= 2 else "<i4").tofile(fh)
        for _, layer in arrays:
            for key in ("beta", "gamma", "mean", "var", "bias", "kernel"):
                if key in layer:
                    layer[key].astype("<f4").ravel().tofile(fh)
    return arrays


@pytest.mark.parametrize("version", [(0, 2, 0), (0, 1, 0)])
def test_darknet_layout_lands_in_the_right_tensors(tmp_path, version):
    sections = parse_cfg(TINY_CFG)
    assert sections[0]["steps"] == [400000, 450000] and sections[0]["hue"] == pytest.approx(0.1)
    arrays = _write_darknet_weights(tmp_path / "t.weights", sections, np.random.default_rng(0), version)
    model = YOLO(sections)
    header = load_weights(model, tmp_path / "t.weights")
    assert header["seen"] == 12345 and (header["major"], header["minor"]) == version[:2]
    for i, layer in arrays:
        seq = model.layers[i]
        np.testing.assert_allclose(seq.conv.weight.detach().numpy(), layer["kernel"], rtol=1e-6)
        if "beta" in layer:
            for key, t in (("beta", seq.bn.bias), ("gamma", seq.bn.weight), ("mean", seq.bn.running_mean), ("var", seq.bn.running_var)):
                np.testing.assert_allclose(t.detach().numpy(), layer[key], rtol=1e-6)
        else:
            np.testing.assert_allclose(seq.conv.bias.detach().numpy(), layer["bias"], rtol=1e-6)


def test_first_layer_output_matches_darknet_formula(tmp_path):
    """Darknet's conv layer: leaky(gamma * (conv(x) - mean) / sqrt(var + eps) + beta), computed here in numpy."""
    sections = parse_cfg(TINY_CFG)
    arrays = _write_darknet_weights(tmp_path / "t.weights", sections, np.random.default_rng(1))
    model = from_darknet_from_sections(sections, tmp_path / "t.weights")
    x = np.random.default_rng(2).uniform(0, 1, (1, 3, 64, 64)).astype(np.float32)
    with torch.no_grad():
        got = model.layers[0](torch.from_numpy(x)).numpy()
    layer = arrays[0][1]
    k = layer["kernel"]
    xp = np.pad(x[0], ((0, 0), (1, 1), (1, 1)))
    conv = np.zeros((k.shape[0], 64, 64))
    for dy in range(3):
        for dx in range(3):
            conv += np.einsum("oc,chw->ohw", k[:, :, dy, dx], xp[:, dy : dy + 64, dx : dx + 64])
    y = layer["gamma"][:, None, None] * (conv - layer["mean"][:, None, None]) / np.sqrt(layer["var"][:, None, None] + 1e-5)
    y = y + layer["beta"][:, None, None]
    y = np.where(y > 0, y, 0.1 * y)
    np.testing.assert_allclose(got[0], y, atol=1e-4)


def from_darknet_from_sections(sections, weights):
    model = YOLO(sections)
    load_weights(model, weights)
    return model.eval()


@pytest.mark.parametrize("arch", ["yolov3", "yolov3-spp", "yolov3-tiny", "yolov3-tiny-3l"])
def test_save_load_round_trip_gives_identical_outputs(tmp_path, arch):
    torch.manual_seed(0)
    model = build_model(arch, 1, width=0.125, depth=0.2, img_size=64).eval()
    for m in model.modules():  # non-trivial batch-norm statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 2.0)
    to_darknet(model, tmp_path / "m.cfg", tmp_path / "m.weights")
    again = from_darknet(tmp_path / "m.cfg", tmp_path / "m.weights")
    assert [s["type"] for s in again.sections] == [s["type"] for s in model.sections]
    assert again.yolo_indices == model.yolo_indices
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        for a, b in zip(model(x), again(x), strict=True):
            torch.testing.assert_close(a, b)
    torch.testing.assert_close(torch.cat(again.anchors), torch.cat(model.anchors))
    assert write_cfg(parse_cfg(write_cfg(model.sections))) == write_cfg(model.sections)


def test_tiny_3l_heads_and_strides():
    model = build_model("yolov3-tiny-3l", 1, width=0.25, img_size=64)
    assert model.yolo_indices == [16, 23, 30] and model.strides() == [32, 16, 8]
    assert [len(a) for a in model.anchors] == [3, 3, 3]


def test_full_yolov3_has_darknet_layer_numbering():
    model = build_model("yolov3", 80, width=0.125, img_size=64)
    assert model.yolo_indices == [82, 94, 106]
    routes = [(i, m.sources) for i, m in enumerate(model.layers) if hasattr(m, "sources") and type(m).__name__ == "_Route"]
    assert routes == [(83, [79]), (86, [85, 61]), (95, [91]), (98, [97, 36])]


def test_yolov3_spp_has_the_layers_of_darknets_yolov3_spp_cfg():
    """yolov3-spp.cfg: 1x1, 3x3, 1x1 after the backbone (layers 75-77), max-pools of 5, 9, 13 at 78,
    80, 82 with routes back to 77 at 79 and 81, their join at 83, then 1x1, 3x3, 1x1, 3x3 and the
    output (84-88); [yolo] at 89, 101 and 113, and the later heads route as in yolov3.cfg, 7 on."""
    model = build_model("yolov3-spp", 80, width=0.125, img_size=64)
    assert model.yolo_indices == [89, 101, 113]
    sec = model.sections[1:]  # Darknet numbers the layers after [net]
    assert [(sec[i]["size"], sec[i]["stride"]) for i in (78, 80, 82)] == [(5, 1), (9, 1), (13, 1)]
    routes = [(i, m.sources) for i, m in enumerate(model.layers) if hasattr(m, "sources") and type(m).__name__ == "_Route"]
    assert routes == [(79, [77]), (81, [77]), (83, [82, 80, 78, 77]), (90, [86]), (93, [92, 61]), (102, [98]),
                      (105, [104, 36])]
    assert [sec[i]["size"] for i in range(75, 78)] + [sec[i]["size"] for i in range(84, 89)] == [1, 3, 1, 1, 3, 1, 3, 1]
    # the pools keep the map's size (stride 1, centred), so the join has 4 x 256 channels at width 0.5
    half = build_model("yolov3-spp", 1, width=0.5, img_size=64)
    assert half.layers[84].conv.in_channels == 4 * 256 and half.strides() == [32, 16, 8]


def test_bad_files(tmp_path):
    model = YOLO(parse_cfg(TINY_CFG))
    with pytest.raises(DataNotFound, match="nothere.weights"):
        load_weights(model, tmp_path / "nothere.weights")
    short = tmp_path / "short.weights"
    _write_darknet_weights(short, parse_cfg(TINY_CFG), np.random.default_rng(0))
    short.write_bytes(short.read_bytes()[:-8])
    with pytest.raises(FileFormatError, match="short.weights.*needs"):
        load_weights(model, short)
    nan = tmp_path / "nan.weights"
    _write_darknet_weights(nan, parse_cfg(TINY_CFG), np.random.default_rng(0))
    raw = bytearray(nan.read_bytes())
    raw[-4:] = np.array([np.nan], "<f4").tobytes()  # the last weight
    nan.write_bytes(bytes(raw))
    with pytest.raises(FileFormatError, match="nan.weights: 1 of its .* weights are NaN or infinite"):
        load_weights(model, nan)
    with pytest.raises(FileFormatError, match="key=value"):
        parse_cfg("[net]\nwidth=64\nnonsense line\n")
    with pytest.raises(FileFormatError, match=r"\[net\]"):
        parse_cfg("[convolutional]\nfilters=2\n")
    bad = TINY_CFG.replace("filters=18", "filters=17", 1)
    with pytest.raises(FileFormatError, match="expects 18 input channels"):
        YOLO(parse_cfg(bad))


@pytest.mark.parametrize("old, new, needle", [
    ("channels=3", "channels=abc", r"\[net\] section has a malformed option"),
    ("width=64", "width=abc", r"\[net\] section has a malformed option"),
    ("width=64", "width=0", r"width=0 must be >= 1"),
    ("filters=8", "filters=-8", r"layer 0: \[convolutional\].*filters=-8 must be >= 1"),
    ("size=3", "size=0", r"layer 0: \[convolutional\].*size=0 must be >= 1"),
    ("[maxpool]\nsize=2\nstride=2", "[maxpool]\nsize=2\nstride=0", r"\[maxpool\].*stride=0 must be >= 1"),
    ("layers=-4", "layers=", r"\[route\].*names no layer"),
])
def test_malformed_cfg_values_are_refused_when_read(old, new, needle):
    """Values that torch, strides() or the forward pass would fail on later (a negative size, a zero
    stride, a route to nothing) are one FileFormatError naming the layer when the cfg is read."""
    from leafkit.detect.model import yolov3_tiny_sections

    base = write_cfg(yolov3_tiny_sections(width=0.25, img_size=64))
    assert old in base
    with pytest.raises(FileFormatError, match=needle):
        YOLO(parse_cfg(base.replace(old, new, 1)))
    YOLO(parse_cfg(base))  # the unchanged cfg builds


def test_scale_x_y_is_kept_through_darknet_files_and_decoded_by_its_formula(tmp_path):
    """YOLOv4's ``[yolo] scale_x_y``: centre = (sigmoid(t) * s - (s - 1) / 2 + cell) * stride."""
    from leafkit.detect.model import decode

    torch.manual_seed(0)
    model = build_model("yolov3-tiny", 1, width=0.125, img_size=64, scale_xy=2.0).eval()
    assert model.scales_xy == [2.0, 2.0]
    to_darknet(model, tmp_path / "m.cfg", tmp_path / "m.weights")
    assert (tmp_path / "m.cfg").read_text().count("scale_x_y=2") == 2
    again = from_darknet(tmp_path / "m.cfg", tmp_path / "m.weights")
    assert again.scales_xy == [2.0, 2.0]
    raw = [torch.randn(1, 3, 2, 2, 6) * 3, torch.randn(1, 3, 4, 4, 6) * 3]
    out = decode(raw, again, 64)
    t = raw[1][0, 2, 3, 1, :2]  # fine head (stride 16), anchor 2, row 3, column 1
    want = (torch.sigmoid(t) * 2.0 - 0.5 + torch.tensor([1.0, 3.0])) * 16.0
    torch.testing.assert_close(out[0, 3 * 4 + 2 * 16 + 3 * 4 + 1, :2], want)
    # the default decoding is YOLOv3's and writes no option
    plain = build_model("yolov3-tiny", 1, width=0.125, img_size=64)
    assert plain.scales_xy == [1.0, 1.0] and "scale_x_y" not in write_cfg(plain.sections)
    sections = [dict(s) for s in model.sections]
    for s in sections:
        if s["type"] == "yolo":
            s["scale_x_y"] = 5.0
    with pytest.raises(FileFormatError, match=r"scale_x_y=5.*\[1, 4\]"):
        YOLO(parse_cfg(write_cfg(sections)))
