"""Darknet interop: read and write ``.cfg`` network descriptions and ``.weights`` files.

So that a user of an original Darknet model (``yolov3.cfg`` + ``yolov3_final.weights``)
can bring it to leafkit::

    from leafkit.detect.darknet import from_darknet
    model = from_darknet("yolov3-leaf.cfg", "yolov3-leaf_final.weights")

The ``.weights`` layout (Darknet ``src/parser.c``, ``save_weights``/``load_weights``):

* header: int32 major, int32 minor, int32 revision, then ``seen`` (images trained on),
  int64 when ``major * 10 + minor >= 2`` and int32 before that;
* then, for every ``[convolutional]`` layer in cfg order, float32 little-endian:
  with batch normalisation ``beta (bias), gamma (scale), running mean, running variance``
  (``filters`` values each), without it the ``filters`` biases; then the kernel
  ``filters x channels x size x size`` in C order (the same as torch's ``Conv2d.weight``).

No other layer type stores weights in YOLOv3/YOLOv3-tiny.  Reading checks that the
file holds exactly as many values as the network needs.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

from leafkit.detect.model import YOLO, Section
from leafkit.errors import DataNotFound, FileFormatError

_LIST_KEYS = {"mask", "layers", "anchors", "steps", "scales", "from"}


def _value(key: str, text: str):
    text = text.strip()
    if key in _LIST_KEYS or "," in text:
        items = [t for t in (s.strip() for s in text.split(",")) if t]
        try:
            nums = [float(t) if re.search(r"[.eE]", t) else int(t) for t in items]
        except ValueError:
            return text
        if key == "anchors":
            if len(nums) % 2:
                raise FileFormatError(f"cfg anchors must come in (w, h) pairs, found {len(nums)} numbers")
            return [(float(nums[i]), float(nums[i + 1])) for i in range(0, len(nums), 2)]
        return nums
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_cfg(source: str | Path) -> list[Section]:
    """A Darknet ``.cfg`` (path or text) -> list of sections (dicts with a ``type`` key)."""
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source and source.endswith(".cfg")):
        path = Path(source)
        if path.is_dir():
            raise DataNotFound(f"Darknet cfg file {path} is a folder; name the .cfg file in it")
        if not path.is_file():
            raise DataNotFound(f"Darknet cfg file {path} does not exist")
        raw = path.read_bytes()
        if b"\0" in raw:
            raise FileFormatError(f"{path}: not a Darknet .cfg text file (binary data; is it the .weights file?)")
        # utf-8-sig: a byte-order mark written by a Windows editor is not part of "[net]"; a comment in
        # another encoding is still only a comment
        text, where = raw.decode("utf-8-sig", errors="replace"), str(path)
    else:
        text, where = str(source).removeprefix("\ufeff"), "cfg text"
    sections: list[Section] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].split(";", 1)[0].strip()
        if not line:
            continue
        if line.startswith("["):
            if not line.endswith("]"):
                raise FileFormatError(f"{where}:{lineno}: malformed section header {raw.strip()!r}")
            sections.append({"type": line[1:-1].strip().lower()})
        elif "=" in line:
            if not sections:
                raise FileFormatError(f"{where}:{lineno}: option before the first [section]: {raw.strip()!r}")
            key, val = line.split("=", 1)
            sections[-1][key.strip()] = _value(key.strip(), val)
        else:
            raise FileFormatError(f"{where}:{lineno}: expected 'key=value' or '[section]', found {raw.strip()!r}")
    if not sections or sections[0]["type"] not in ("net", "network"):
        raise FileFormatError(f"{where}: a Darknet cfg starts with [net], found {sections[0]['type'] if sections else 'nothing'!r}")
    sections[0]["type"] = "net"
    return sections


def _fmt(v) -> str:
    if isinstance(v, (list, tuple)):
        if v and isinstance(v[0], (list, tuple)):
            return ",  ".join(f"{_fmt(a[0])},{_fmt(a[1])}" for a in v)
        return ",".join(_fmt(x) for x in v)
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def write_cfg(sections: list[Section]) -> str:
    """Sections -> Darknet ``.cfg`` text (what :func:`parse_cfg` reads back)."""
    out = []
    for sec in sections:
        out.append(f"[{sec['type']}]")
        out.extend(f"{k}={_fmt(v)}" for k, v in sec.items() if k != "type")
        out.append("")
    return "\n".join(out)


def _conv_layers(model: YOLO):
    for i, sec in enumerate(model.sections[1:]):
        if sec["type"] == "convolutional":
            yield model.layers[i]


def load_weights(model: YOLO, path: str | Path) -> dict:
    """Read Darknet ``.weights`` into ``model`` (built from the matching cfg); returns the header."""
    path = Path(path)
    if path.is_dir():
        raise DataNotFound(f"Darknet weights file {path} is a folder; name the .weights file in it")
    if not path.is_file():
        raise DataNotFound(f"Darknet weights file {path} does not exist")
    with open(path, "rb") as fh:
        head = np.fromfile(fh, dtype="<i4", count=3)
        if head.size < 3:
            raise FileFormatError(f"{path}: too short for a Darknet weights header")
        major, minor, revision = (int(v) for v in head)
        seen_arr = np.fromfile(fh, dtype="<i8" if major * 10 + minor >= 2 else "<i4", count=1)
        values = np.fromfile(fh, dtype="<f4")
    if seen_arr.size != 1:
        raise FileFormatError(f"{path}: too short for a Darknet weights header")
    need = 0
    for seq in _conv_layers(model):
        need += seq.conv.weight.numel() + (4 * seq.bn.weight.numel() if hasattr(seq, "bn") else seq.conv.bias.numel())
    if values.size != need:
        raise FileFormatError(
            f"{path}: the network described by its cfg needs {need} float32 values after the header, "
            f"the file holds {values.size} (wrong cfg for these weights?)"
        )
    bad = int(np.count_nonzero(~np.isfinite(values)))
    if bad:  # a damaged file: a network with one NaN weight detects nothing, without a word
        raise FileFormatError(f"{path}: {bad} of its {values.size} weights are NaN or infinite (a damaged file?)")
    pos = 0

    def take(t: torch.Tensor) -> None:
        nonlocal pos
        n = t.numel()
        with torch.no_grad():
            t.copy_(torch.from_numpy(values[pos : pos + n].copy()).view_as(t))
        pos += n

    for seq in _conv_layers(model):
        if hasattr(seq, "bn"):
            take(seq.bn.bias)
            take(seq.bn.weight)
            take(seq.bn.running_mean)
            take(seq.bn.running_var)
        else:
            take(seq.conv.bias)
        take(seq.conv.weight)
    return {"major": major, "minor": minor, "revision": revision, "seen": int(seen_arr[0])}


def save_weights(model: YOLO, path: str | Path, seen: int = 0) -> Path:
    """Write ``model``'s convolution weights in Darknet's ``.weights`` layout (version 0.2.0)."""
    from leafkit.fsutil import atomic_write

    path = Path(path)
    with atomic_write(path, "wb") as fh:
        np.array([0, 2, 0], dtype="<i4").tofile(fh)
        np.array([seen], dtype="<i8").tofile(fh)
        for seq in _conv_layers(model):
            parts = [seq.bn.bias, seq.bn.weight, seq.bn.running_mean, seq.bn.running_var] if hasattr(seq, "bn") else [seq.conv.bias]
            for t in [*parts, seq.conv.weight]:
                t.detach().cpu().numpy().astype("<f4").ravel().tofile(fh)
    return path


def from_darknet(cfg: str | Path, weights: str | Path | None = None) -> YOLO:
    """A :class:`YOLO` from a Darknet ``.cfg`` and (optionally) its ``.weights``, in eval mode."""
    model = YOLO(parse_cfg(Path(cfg)))
    if weights is not None:
        load_weights(model, weights)
    return model.eval()


def to_darknet(model: YOLO, cfg_path: str | Path, weights_path: str | Path) -> None:
    """Write ``model`` as a Darknet ``.cfg`` + ``.weights`` pair."""
    from leafkit.fsutil import atomic_write

    with atomic_write(cfg_path) as fh:
        fh.write(write_cfg(model.sections))
    save_weights(model, weights_path)
