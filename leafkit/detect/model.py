"""YOLOv3 (Darknet-53 backbone, three scales) and YOLOv3-tiny, built from Darknet sections.

The networks are described the way Darknet describes them: a list of sections
(``[net]``, ``[convolutional]``, ``[shortcut]``, ``[route]``, ``[upsample]``,
``[maxpool]``, ``[yolo]``), each a dict of options.  :func:`yolov3_sections`
and :func:`yolov3_tiny_sections` generate the sections of Darknet's
``yolov3.cfg`` and ``yolov3-tiny.cfg`` (with a width multiplier that scales
every channel count, and for YOLOv3 a depth multiplier that scales the number
of residual blocks); :class:`YOLO` turns any such list into a torch module.
Because the module follows the sections one to one, a ``.cfg`` written by
Darknet can be loaded and its ``.weights`` read in file order
(:mod:`leafkit.detect.darknet`).

Shapes: the network takes ``(B, C, S, S)`` float images in [0, 1] (C = 3: RGB; C = 4:
RGB and the horizontality cue of :mod:`leafkit.detect.cue`, ``[net] channels=4``; C = 5: RGB,
horizontality and facing, ``channels=5``) and
returns one raw tensor per ``[yolo]`` section, ``(B, A, S/stride, S/stride,
5 + num_classes)`` holding (tx, ty, tw, th, objectness, class logits).
:func:`decode` turns them into boxes in input pixels (Redmon & Farhadi 2018):
``x = (sigmoid(tx) + col) * stride``, ``w = anchor_w * exp(tw)``; a ``[yolo]`` section's
``scale_x_y = s`` (YOLOv4's option) widens the centre's reach to ``sigmoid(tx) * s - (s - 1) / 2``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Any, Sequence

import torch
from torch import nn
from torch.nn import functional as F

from leafkit.detect.data import input_wh
from leafkit.errors import FileFormatError, InvalidParameter

# Darknet's COCO anchors (pixels at 416 x 416), used until anchors are fitted to a dataset.
YOLOV3_ANCHORS = [(10, 13), (16, 30), (33, 23), (30, 61), (62, 45), (59, 119), (116, 90), (156, 198), (373, 326)]
YOLOV3_TINY_ANCHORS = [(10, 14), (23, 27), (37, 58), (81, 82), (135, 169), (344, 319)]

Section = dict[str, Any]


def _ch(c: int, width: float) -> int:
    """Channel count scaled by the width multiplier, rounded to a multiple of 8 (at least 8)."""
    return max(8, int(round(c * width / 8.0)) * 8)


def _conv(filters: int, size: int, stride: int = 1, bn: bool = True, activation: str = "leaky") -> Section:
    return {
        "type": "convolutional",
        "batch_normalize": int(bn),
        "filters": filters,
        "size": size,
        "stride": stride,
        "pad": 1,
        "activation": activation,
    }


def _yolo(mask: Sequence[int], anchors: Sequence[tuple[float, float]], num_classes: int) -> Section:
    return {
        "type": "yolo",
        "mask": list(mask),
        "anchors": [tuple(map(float, a)) for a in anchors],
        "classes": num_classes,
        "num": len(anchors),
        "jitter": 0.3,
        "ignore_thresh": 0.7,
        "truth_thresh": 1,
        "random": 0,
    }


def _net(img_size) -> Section:
    """Darknet's ``[net]`` of an input ``img_size`` (S, or ``(width, height)``)."""
    w, h = input_wh(img_size)
    return {"type": "net", "batch": 16, "subdivisions": 1, "width": w, "height": h, "channels": 3}


def yolov3_sections(
    num_classes: int = 1,
    anchors: Sequence[tuple[float, float]] = YOLOV3_ANCHORS,
    width: float = 1.0,
    depth: float = 1.0,
    img_size: int | tuple[int, int] = 416,
    spp: bool = False,
) -> list[Section]:
    """Sections of Darknet's ``yolov3.cfg`` (Darknet-53 + three-scale head), or with ``spp`` of
    ``yolov3-spp.cfg`` (spatial pyramid pooling in the first head: stride-1 max-pools of 5, 9 and
    13 cells beside the input, joined, before its last four convolutions).

    ``width`` scales every channel count and ``depth`` the residual repeats
    (1, 2, 8, 8, 4); width = depth = 1 is exactly the published network.
    Needs 9 anchors (3 per scale, smallest first).
    """
    if len(anchors) != 9:
        raise InvalidParameter(f"YOLOv3 needs 9 anchors (3 per scale), got {len(anchors)}")
    s: list[Section] = [_net(img_size)]
    c = lambda n: _ch(n, width)  # noqa: E731
    out = 3 * (5 + num_classes)
    s.append(_conv(c(32), 3))
    taps = []  # layer index (Darknet numbering, [net] excluded) of each stage's last shortcut
    for base, reps in zip((64, 128, 256, 512, 1024), (1, 2, 8, 8, 4), strict=True):
        s.append(_conv(c(base), 3, 2))
        for _ in range(max(1, int(round(reps * depth)))):
            s.append(_conv(c(base // 2), 1))
            s.append(_conv(c(base), 3))
            s.append({"type": "shortcut", "from": -3, "activation": "linear"})
        taps.append(len(s) - 2)  # layer index of the last shortcut of this stage
    for k, (base, mask) in enumerate(((512, (6, 7, 8)), (256, (3, 4, 5)), (128, (0, 1, 2)))):
        if k > 0:
            s.append({"type": "route", "layers": [-4]})
            s.append(_conv(c(base), 1))
            s.append({"type": "upsample", "stride": 2})
            s.append({"type": "route", "layers": [-1, taps[4 - k]]})
        for _ in range(2):
            s.append(_conv(c(base), 1))
            s.append(_conv(c(base * 2), 3))
        if spp and k == 0:  # yolov3-spp.cfg: 1x1, 3x3, 1x1, SPP, then 1x1, 3x3 before the usual 1x1, 3x3, output
            s.pop()
            for size, back in ((5, -2), (9, -4), (13, None)):
                s.append({"type": "maxpool", "size": size, "stride": 1})
                if back is not None:
                    s.append({"type": "route", "layers": [back]})
            s.append({"type": "route", "layers": [-1, -3, -5, -6]})
            s.append(_conv(c(base), 1))
            s.append(_conv(c(base * 2), 3))
        s.append(_conv(c(base), 1))
        s.append(_conv(c(base * 2), 3))
        s.append(_conv(out, 1, bn=False, activation="linear"))
        s.append(_yolo(mask, anchors, num_classes))
    return s


def yolov3_tiny_sections(
    num_classes: int = 1,
    anchors: Sequence[tuple[float, float]] = YOLOV3_TINY_ANCHORS,
    width: float = 1.0,
    img_size: int | tuple[int, int] = 416,
) -> list[Section]:
    """Sections of Darknet's ``yolov3-tiny.cfg`` (two scales, strides 32 and 16), width-scaled.

    Needs 6 anchors (3 per scale, smallest first).  Darknet's published cfg
    gives the stride-16 head anchors 1,2,3; we use 0,1,2 so each anchor is used once.
    """
    if len(anchors) != 6:
        raise InvalidParameter(f"YOLOv3-tiny needs 6 anchors (3 per scale), got {len(anchors)}")
    c = lambda n: _ch(n, width)  # noqa: E731
    out = 3 * (5 + num_classes)
    s: list[Section] = [_net(img_size)]
    for i, f in enumerate((16, 32, 64, 128, 256, 512)):
        s.append(_conv(c(f), 3))
        s.append({"type": "maxpool", "size": 2, "stride": 1 if i == 5 else 2})
    s.append(_conv(c(1024), 3))
    s.append(_conv(c(256), 1))
    s.append(_conv(c(512), 3))
    s.append(_conv(out, 1, bn=False, activation="linear"))
    s.append(_yolo((3, 4, 5), anchors, num_classes))
    s.append({"type": "route", "layers": [-4]})
    s.append(_conv(c(128), 1))
    s.append({"type": "upsample", "stride": 2})
    s.append({"type": "route", "layers": [-1, 8]})
    s.append(_conv(c(256), 3))
    s.append(_conv(out, 1, bn=False, activation="linear"))
    s.append(_yolo((0, 1, 2), anchors, num_classes))
    return s


def yolov3_tiny_3l_sections(
    num_classes: int = 1,
    anchors: Sequence[tuple[float, float]] = YOLOV3_ANCHORS,
    width: float = 1.0,
    img_size: int | tuple[int, int] = 416,
) -> list[Section]:
    """Sections of Darknet's ``yolov3-tiny_3l.cfg``: YOLOv3-tiny with a third, stride-8 head.

    The extra head (route back, 1x1 conv, upsample, join the stride-8 backbone layer 6) finds
    small boxes that the stride-16 head of YOLOv3-tiny misses.  Needs 9 anchors.
    """
    if len(anchors) != 9:
        raise InvalidParameter(f"YOLOv3-tiny-3l needs 9 anchors (3 per scale), got {len(anchors)}")
    c = lambda n: _ch(n, width)  # noqa: E731
    out = 3 * (5 + num_classes)
    s = yolov3_tiny_sections(num_classes, anchors[:6], width, img_size)
    s[16 + 1] = _yolo((6, 7, 8), anchors, num_classes)
    s[23 + 1] = _yolo((3, 4, 5), anchors, num_classes)
    s.append({"type": "route", "layers": [-3]})
    s.append(_conv(c(128), 1))
    s.append({"type": "upsample", "stride": 2})
    s.append({"type": "route", "layers": [-1, 6]})
    s.append(_conv(c(128), 3))
    s.append(_conv(out, 1, bn=False, activation="linear"))
    s.append(_yolo((0, 1, 2), anchors, num_classes))
    return s


def build_sections(arch: str, num_classes: int, anchors, width: float = 1.0, depth: float = 1.0, img_size: int | tuple[int, int] = 416):
    """Sections for ``arch`` in {"yolov3", "yolov3-spp", "yolov3-tiny", "yolov3-tiny-3l"} (``"tiny"`` is an alias)."""
    if arch in ("yolov3", "yolov3-spp"):
        return yolov3_sections(num_classes, anchors, width, depth, img_size, spp=arch == "yolov3-spp")
    if arch in ("yolov3-tiny", "tiny"):
        return yolov3_tiny_sections(num_classes, anchors, width, img_size)
    if arch == "yolov3-tiny-3l":
        return yolov3_tiny_3l_sections(num_classes, anchors, width, img_size)
    raise InvalidParameter(f"model architecture must be 'yolov3', 'yolov3-spp', 'yolov3-tiny' or 'yolov3-tiny-3l', "
                           f"got {arch!r}")


def num_anchors(arch: str) -> int:
    """Anchors an architecture needs (3 per head)."""
    return 6 if arch in ("yolov3-tiny", "tiny") else 9


class _Shortcut(nn.Module):
    def __init__(self, source: int):
        super().__init__()
        self.source = source


class _Route(nn.Module):
    def __init__(self, sources: list[int]):
        super().__init__()
        self.sources = sources


class _Upsample(nn.Module):
    def __init__(self, stride: int):
        super().__init__()
        self.stride = stride

    def forward(self, x):
        return F.interpolate(x, scale_factor=self.stride, mode="nearest")


class _MaxPool(nn.Module):
    """Darknet's ``[maxpool]``: ``padding`` (default ``size - 1``) cells around the input, ``padding // 2``
    of them before it, the rest after; the output is ``(w + padding - size) // stride + 1`` wide and padded
    cells never win the max (Darknet's ``maxpool_layer.c``).  So a stride-1 pool keeps the size, with its
    window centred for the odd sizes of YOLOv3-SPP (5, 9, 13) and reaching right/down for YOLOv3-tiny's 2."""

    def __init__(self, size: int, stride: int, padding: int | None = None):
        super().__init__()
        self.size, self.stride = size, stride
        self.padding = size - 1 if padding is None else padding

    def forward(self, x):
        h, w = x.shape[-2:]
        lo, hi = self.padding // 2, self.padding - self.padding // 2
        plain = lo == 0 and all((n + self.padding - self.size) // self.stride == (n - self.size) // self.stride
                                for n in (h, w))
        if not plain:  # (a stride-2 pool of an even map never reaches the padding: no copy then)
            x = F.pad(x, (lo, hi, lo, hi), value=float("-inf"))
        return F.max_pool2d(x, self.size, self.stride)


class _YoloLayer(nn.Module):
    def __init__(self, anchors: torch.Tensor, num_classes: int, scale_xy: float = 1.0):
        super().__init__()
        self.register_buffer("anchors", anchors.float())  # (A, 2) pixels at the network input size
        self.num_classes = num_classes
        self.scale_xy = float(scale_xy)  # Darknet's scale_x_y (YOLOv4): centre = sigmoid * s - (s - 1) / 2

    def forward(self, x):
        b, _, h, w = x.shape
        a = self.anchors.shape[0]
        return x.view(b, a, 5 + self.num_classes, h, w).permute(0, 1, 3, 4, 2).contiguous()


#: Darknet options that change what a layer computes, with the only value leafkit builds.  A cfg
#: that sets another value (YOLOv4's grouped routes, a leaky shortcut, a downsampling
#: upsample...) is refused: ignoring the option would load the weights into a different network.
_FIXED_OPTIONS: dict[str, dict[str, Any]] = {
    "convolutional": {"groups": 1, "dilation": 1, "binary": 0, "xnor": 0, "antialiasing": 0, "deform": 0},
    "shortcut": {"activation": "linear", "weights_type": "none"},
    "route": {"groups": 1, "group_id": 0},
    "upsample": {"scale": 1},
    "maxpool": {"maxpool_depth": 0, "antialiasing": 0},
    "yolo": {"new_coords": 0},
}


def _same(value, fixed) -> bool:
    if isinstance(fixed, str):
        return str(value).strip().lower() == fixed
    try:
        return float(value) == float(fixed)
    except (TypeError, ValueError):
        return False


def _check_options(i: int, sec: Section) -> None:
    """FileFormatError for a Darknet option whose value this module does not implement."""
    kind = sec.get("type")

    def refuse(key: str, what: str) -> None:
        raise FileFormatError(f"Darknet layer {i}: [{kind}] option {key}={_shown(sec[key])} is not supported ({what})")

    for key, fixed in _FIXED_OPTIONS.get(kind, {}).items():
        if key in sec and not _same(sec[key], fixed):
            refuse(key, f"leafkit builds only {key}={fixed}")
    if kind == "convolutional":
        for key in ("stride_x", "stride_y"):
            if key in sec and not _same(sec[key], sec.get("stride", 1)):
                refuse(key, "leafkit builds only equal strides in x and y")
    elif kind == "upsample" and not int(sec.get("stride", 2)) > 0:
        refuse("stride", "a negative stride downsamples; leafkit builds only upsampling")
    elif kind == "shortcut" and len(_as_list(sec.get("from", [0]))) != 1:
        refuse("from", "leafkit builds only shortcuts from one layer")


def _at_least(**values) -> None:
    """ValueError naming the first option below its least value: ``size=(0, 1)`` is size 0, at least 1."""
    for key, (value, least) in values.items():
        if value < least:
            raise ValueError(f"{key}={value} must be >= {least}")


def _shown(v) -> str:
    return ",".join(map(str, v)) if isinstance(v, (list, tuple)) else str(v)


def _layer_ref(i: int, ref: int) -> int:
    return ref if ref >= 0 else i + ref


class YOLO(nn.Module):
    """A Darknet network built from sections (see module docstring).

    Attributes
    ----------
    sections : the Darknet sections, ``sections[0]`` is ``[net]``
    layers : one module per non-``[net]`` section, in order (Darknet's layer numbering)
    yolo_indices : layer indices of the ``[yolo]`` heads, coarse to fine as in the cfg
    """

    def __init__(self, sections: list[Section]):
        super().__init__()
        if not sections or sections[0].get("type") != "net":
            raise FileFormatError("Darknet sections must start with a [net] section")
        self.sections = [dict(s) for s in sections]
        net = self.sections[0]
        try:  # what img_size, in_channels and strides() read later: whole numbers >= 1, or one line now
            for key, default in (("channels", 3), ("width", 416), ("height", net.get("width", 416))):
                if int(net.get(key, default)) < 1:
                    raise ValueError(f"{key}={net.get(key)} must be >= 1")
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"Darknet [net] section has a malformed option ({exc})") from None
        channels = [int(net.get("channels", 3))]  # channels[-1] is the input of the next layer
        out_ch: list[int] = []
        self.layers = nn.ModuleList()
        self.yolo_indices: list[int] = []
        self.num_classes = None
        for i, sec in enumerate(self.sections[1:]):
            try:
                kind = sec.get("type")
                _check_options(i, sec)
                cin = out_ch[-1] if out_ch else channels[0]
                if kind == "convolutional":
                    bn = bool(int(sec.get("batch_normalize", 0)))
                    size, stride, f = int(sec["size"]), int(sec.get("stride", 1)), int(sec["filters"])
                    pad = size // 2 if int(sec.get("pad", 0)) else int(sec.get("padding", 0))
                    _at_least(size=(size, 1), stride=(stride, 1), filters=(f, 1), padding=(pad, 0))
                    mods = OrderedDict(conv=nn.Conv2d(cin, f, size, stride, pad, bias=not bn))
                    if bn:
                        # Darknet's batch norm: eps 1e-5 (its normalize_cpu uses .000001; the difference
                        # is below float32 noise for real variances), momentum as torch's default.
                        mods["bn"] = nn.BatchNorm2d(f, eps=1e-5, momentum=0.03)
                    act = sec.get("activation", "linear")
                    if act == "leaky":
                        # in place: the batch norm's output is read by nothing else, and the backward pass
                        # needs only the activation's output (its sign); a fifth less memory kept for backward (docs/detection.md)
                        mods["act"] = nn.LeakyReLU(0.1, inplace=True)
                    elif act == "relu":
                        mods["act"] = nn.ReLU()
                    elif act == "mish":
                        mods["act"] = nn.Mish()
                    elif act != "linear":
                        raise FileFormatError(f"Darknet layer {i}: activation {act!r} is not supported")
                    self.layers.append(nn.Sequential(mods))
                    out_ch.append(f)
                elif kind == "shortcut":
                    src = _layer_ref(i, int(_first(sec["from"])))
                    if not 0 <= src < i:
                        raise FileFormatError(f"Darknet layer {i}: shortcut from={_shown(sec['from'])} points outside 0..{i - 1}")
                    if out_ch[src] != cin:
                        raise FileFormatError(f"Darknet layer {i}: shortcut adds layer {src}'s {out_ch[src]} channels "
                                              f"to the previous layer's {cin}")
                    self.layers.append(_Shortcut(src))
                    out_ch.append(out_ch[src])
                elif kind == "route":
                    refs = [_layer_ref(i, int(r)) for r in _as_list(sec["layers"]) if str(r).strip()]
                    if not refs:
                        raise ValueError("layers= names no layer")
                    if any(r < 0 or r >= i for r in refs):
                        raise FileFormatError(f"Darknet layer {i}: route {sec['layers']} points outside 0..{i - 1}")
                    self.layers.append(_Route(refs))
                    out_ch.append(sum(out_ch[r] for r in refs))
                elif kind == "upsample":
                    self.layers.append(_Upsample(int(sec.get("stride", 2))))
                    out_ch.append(cin)
                elif kind == "maxpool":
                    size, stride = int(sec.get("size", 2)), int(sec.get("stride", 2))
                    pad = int(sec.get("padding", size - 1))
                    _at_least(size=(size, 1), stride=(stride, 1), padding=(pad, 0))
                    self.layers.append(_MaxPool(size, stride, pad))
                    out_ch.append(cin)
                elif kind == "yolo":
                    all_anchors = [tuple(a) for a in sec["anchors"]]
                    mask = [int(m) for m in _as_list(sec.get("mask", list(range(len(all_anchors)))))]
                    nc = int(sec["classes"])
                    if cin != len(mask) * (5 + nc):
                        raise FileFormatError(
                            f"Darknet layer {i}: [yolo] expects {len(mask) * (5 + nc)} input channels "
                            f"({len(mask)} anchors x (5 + {nc} classes)), the previous layer gives {cin}"
                        )
                    self.num_classes = nc
                    sxy = float(sec.get("scale_x_y", 1.0))
                    if not 1.0 <= sxy <= 4.0:
                        raise FileFormatError(f"Darknet layer {i}: [yolo] scale_x_y={sec['scale_x_y']} lies outside "
                                              "[1, 4] (1: YOLOv3; YOLOv4 uses 1.05-1.2, YOLOv5's layout 2)")
                    self.layers.append(_YoloLayer(torch.tensor([all_anchors[m] for m in mask]), nc, sxy))
                    self.yolo_indices.append(i)
                    out_ch.append(cin)
                else:
                    raise FileFormatError(f"Darknet layer {i}: section [{kind}] is not supported")
            except KeyError as exc:
                raise FileFormatError(f"Darknet layer {i}: [{sec.get('type')}] has no {exc.args[0]!r} option") from None
            except IndexError:
                raise FileFormatError(f"Darknet layer {i}: [{sec.get('type')}] names an anchor (mask) or layer that "
                                      "does not exist") from None
            except (TypeError, ValueError) as exc:
                raise FileFormatError(f"Darknet layer {i}: [{sec.get('type')}] has a malformed option ({exc})") from None
        if not self.yolo_indices:
            raise FileFormatError("Darknet sections contain no [yolo] layer")
        self._keep = {r for layer in self.layers for r in _refs(layer)}

    @property
    def img_size(self):
        """The input size of the ``[net]`` section: S when square, else ``(width, height)``."""
        w = int(self.sections[0].get("width", 416))
        h = int(self.sections[0].get("height", w))
        return w if w == h else (w, h)

    @property
    def in_channels(self) -> int:
        """Input channels: 3 (RGB), 4 (RGB and horizontality) or 5 (and facing; leafkit.detect.cue)."""
        return int(self.sections[0].get("channels", 3))

    @property
    def anchors(self) -> list[torch.Tensor]:
        """Per head, (A, 2) anchor sizes in input pixels."""
        return [self.layers[i].anchors for i in self.yolo_indices]

    @property
    def scales_xy(self) -> list[float]:
        """Per head, Darknet's ``scale_x_y`` (1 for YOLOv3: the centre stays inside its cell)."""
        return [self.layers[i].scale_xy for i in self.yolo_indices]

    def set_anchors(self, anchors: Sequence[tuple[float, float]]) -> None:
        """Replace every head's anchors (all anchors, smallest first; heads pick theirs by mask)."""
        anchors = [tuple(map(float, a)) for a in anchors]
        for i in self.yolo_indices:
            sec = self.sections[i + 1]
            mask = [int(m) for m in _as_list(sec["mask"])]
            if len(anchors) != len(sec["anchors"]):
                raise InvalidParameter(f"expected {len(sec['anchors'])} anchors, got {len(anchors)}")
            sec["anchors"] = anchors
            self.layers[i].anchors.copy_(torch.tensor([anchors[m] for m in mask]))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(B, C, S, S) -> list of raw head outputs (B, A, S/stride, S/stride, 5 + nc).

        S must be a multiple of 32, the network's largest stride (as in Darknet); leafkit's
        Detector letterboxes any image to such a size.
        """
        if x.ndim != 4 or x.shape[-1] % 32 or x.shape[-2] % 32:
            raise InvalidParameter(f"the network takes (B, C, H, W) input with H and W multiples of 32, "
                                   f"got shape {tuple(x.shape)}")
        cache: dict[int, torch.Tensor] = {}
        heads = []
        for i, layer in enumerate(self.layers):
            if isinstance(layer, _Shortcut):
                x = x + cache[layer.source]
            elif isinstance(layer, _Route):
                x = torch.cat([cache[r] for r in layer.sources], dim=1) if len(layer.sources) > 1 else cache[layer.sources[0]]
            elif isinstance(layer, _YoloLayer):
                heads.append(layer(x))
            else:
                x = layer(x)
            if i in self._keep:
                cache[i] = x
        return heads

    def strides(self, img_size=None) -> list[int]:
        """Stride of each head for an input of ``img_size`` (S or ``(width, height)``; computed by a dry run)."""
        w, h = input_wh(img_size or self.img_size)
        was = self.training
        self.eval()
        with torch.no_grad():
            outs = self.forward(torch.zeros(1, self.in_channels, h, w, device=self.anchors[0].device))
        self.train(was)
        return [w // o.shape[3] for o in outs]


def _as_list(v) -> list:
    if isinstance(v, (list, tuple)):
        return list(v)
    return [x for x in str(v).split(",") if x.strip()]


def _first(v):
    return _as_list(v)[0]


def _refs(layer: nn.Module) -> list[int]:
    if isinstance(layer, _Shortcut):
        return [layer.source]
    if isinstance(layer, _Route):
        return list(layer.sources)
    return []


def build_model(
    arch: str = "yolov3",
    num_classes: int = 1,
    anchors: Sequence[tuple[float, float]] | None = None,
    width: float = 1.0,
    depth: float = 1.0,
    img_size=416,
    channels: int = 3,
    scale_xy: float = 1.0,
) -> YOLO:
    """A freshly initialised YOLOv3 (``arch="yolov3"``) or YOLOv3-tiny (``"yolov3-tiny"``).

    ``channels``: 3 for RGB input, 4 for RGB and the horizontality cue, 5 for RGB, horizontality
    and facing (leafkit.detect.cue).  ``scale_xy``: every head's Darknet ``scale_x_y`` (see
    :func:`cell_offset`; 1 is YOLOv3's own decoding, and the option is then left out of the cfg).

    The objectness bias starts low (prior probability ~1 %), as in RetinaNet and most YOLO
    code bases: without it the first iterations are spent unlearning "object everywhere".
    """
    if anchors is None:
        anchors = YOLOV3_TINY_ANCHORS if num_anchors(arch) == 6 else YOLOV3_ANCHORS
    if channels not in (3, 4, 5):
        raise InvalidParameter(f"channels must be 3 (RGB), 4 (RGB and horizontality) or 5 (RGB, horizontality and "
                               f"facing), got {channels!r}")
    sections = build_sections(arch, num_classes, anchors, width, depth, img_size)
    sections[0]["channels"] = int(channels)
    if float(scale_xy) != 1.0:
        for sec in sections:
            if sec["type"] == "yolo":
                sec["scale_x_y"] = float(scale_xy)
    model = YOLO(sections)
    init_heads(model)
    return model


def init_heads(model: YOLO, prior: float = 0.01) -> None:
    """Set the output convolutions' objectness and class biases to ``log(prior / (1 - prior))``."""
    for i in model.yolo_indices:
        conv = model.layers[i - 1].conv
        a = model.layers[i].anchors.shape[0]
        with torch.no_grad():
            b = conv.bias.view(a, -1)
            b[:, 4] = math.log(prior / (1 - prior))
            b[:, 5:] = 0.0


def cell_offset(txy: torch.Tensor, scale_xy: float = 1.0) -> torch.Tensor:
    """A box centre's offset in its grid cell: ``sigmoid(t) * s - (s - 1) / 2`` (Darknet's ``scale_x_y``).

    ``s = 1`` is YOLOv3's ``sigmoid(t)`` in (0, 1); ``s = 2`` reaches (-0.5, 1.5), so a cell can also
    predict a centre that lies just beyond its edge (what the loss's ``neighbour_cells`` asks of it).
    """
    if scale_xy == 1.0:
        return txy.sigmoid()
    return txy.sigmoid() * scale_xy - 0.5 * (scale_xy - 1.0)


def decode(heads: list[torch.Tensor], model: YOLO, img_size) -> torch.Tensor:
    """Raw head outputs -> (B, N, 5 + nc): cx, cy, w, h (input pixels), objectness, class probabilities.

    ``img_size``: the input's S, or its ``(width, height)``.
    """
    in_w = input_wh(img_size)[0]
    out = []
    for raw, anchors, s_xy in zip(heads, model.anchors, model.scales_xy, strict=True):
        b, a, h, w, _ = raw.shape
        stride = in_w / w
        gy, gx = torch.meshgrid(torch.arange(h, device=raw.device), torch.arange(w, device=raw.device), indexing="ij")
        grid = torch.stack((gx, gy), -1).view(1, 1, h, w, 2).to(raw.dtype)
        xy = (cell_offset(raw[..., :2], s_xy) + grid) * stride
        wh = raw[..., 2:4].clamp(max=8.0).exp() * anchors.view(1, a, 1, 1, 2)
        rest = raw[..., 4:].sigmoid()
        out.append(torch.cat((xy, wh, rest), -1).view(b, -1, raw.shape[-1]))
    return torch.cat(out, 1)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
