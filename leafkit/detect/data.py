"""The YOLO dataset layout, letterboxing, and the data augmentation of Table 3.1.

Layout (what ``leafkit.synth`` writes and what Darknet/Ultralytics tools read)::

    DIR/data.yaml              train: images/train, test: images/test, nc: 1, names: [leaf]
    DIR/images/<split>/NAME.png
    DIR/labels/<split>/NAME.txt    one line per box: "class cx cy w h", normalised to [0, 1]

An image without a label file, or with an empty one, has no boxes (a background image).
What a labelling tool's export may hold (and what is refused) is in docs/detection.md.
Images are handed to the network in RGB order, ``(S, S, 3)`` uint8 after letterboxing
(resize keeping the aspect ratio, pad the short side with grey 114 to a square of side S, or
to a ``(width, height)`` rectangle: ``(384, 288)`` takes a 4:3 image without padding rows).

Augmentation (Table 3.1; no rotation, no hue or saturation change, since the leaf angle
and colour are what the detector must see):

============================  =====  ====================================================
Table 3.1                     value  what is done
============================  =====  ====================================================
Scale of Image Brightness     0.18   HSV value channel x U(1 - 0.18, 1 + 0.18)
Scale of Image Translate      0.12   shift x and y by U(-0.12, 0.12) x S
Image Scaling                 0.16   zoom by U(1 - 0.16, 1 + 0.16) about the centre
Probability of Horizontal     0.5    mirror left-right
Flip
============================  =====  ====================================================

Boxes follow the same affine map, are clipped to the image and dropped when less
than 20 % of their area (or under 2 px of width or height) is left.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter, yaml_problem
from leafkit.fsutil import read_config_text
from leafkit.io.dataset import ROUNDING, UNREADABLE_PHOTO_SUFFIXES, parse_yolo_labels  # noqa: F401 (ROUNDING: read_labels names it)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")

PAD_VALUE = 114
#: network inputs and their channels: the colour image, colour and the horizontality cue, or colour,
#: horizontality and facing (leafkit.detect.cue.CUES)
INPUTS = {"rgb": 3, "rgbh": 4, "rgbhv": 5}
#: the input kind of a network from its input channels
INPUT_OF = {c: k for k, c in INPUTS.items()}


# ---------------------------------------------------------------------------------------------
# Letterbox
# ---------------------------------------------------------------------------------------------


def input_wh(size) -> tuple[int, int]:
    """The network input ``(width, height)`` of ``size``: an int S (the square S x S) or ``(width, height)``."""
    if isinstance(size, (tuple, list)):
        w, h = size
        return int(w), int(h)
    return int(size), int(size)


def input_size(size, low: int = 32, high: float = float("inf")) -> int | tuple[int, int]:
    """``size`` checked as a network input: S, or ``(width, height)`` (a list too, as a saved run holds
    it), each side a multiple of 32 (the network's largest stride) in [low, high]; returned as S when
    square, else ``(width, height)``.  InvalidParameter otherwise."""
    from leafkit.errors import number

    sides = list(size) if isinstance(size, (tuple, list)) else [size]
    if len(sides) not in (1, 2):
        raise InvalidParameter(f"img_size must be S or (width, height), got {size!r}")
    for v in sides:
        if number("img_size", v, low, high, integer=True) % 32:
            raise InvalidParameter(f"img_size must be a multiple of 32 (width and height), got {size!r}")
    w, h = int(sides[0]), int(sides[-1])
    return w if w == h else (w, h)


def letterbox(image: np.ndarray, size, pad_value: int | None = None) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize ``image`` (H, W, C) to fit a ``size`` x ``size`` square (or, with ``size = (width,
    height)``, that rectangle), keeping its aspect ratio.

    The padding is grey 114 in the colour channels and 0 in the others (the depth cues: no
    surface there); ``pad_value`` sets one value for every channel.

    Returns the square image, the scale ``r`` (new = old * r) and the padding ``(px, py)``
    added on the left and top, so that ``x_square = x_image * r + px``.
    """
    import cv2

    h, w = image.shape[:2]
    sw, sh = input_wh(size)
    r = min(sh / h, sw / w)
    nw, nh = max(1, int(round(w * r))), max(1, int(round(h * r)))
    interp = cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR
    if (nw, nh) == (w, h):
        resized = image
    elif image.shape[2] <= 4:
        resized = cv2.resize(image, (nw, nh), interpolation=interp)
    else:  # OpenCV resizes at most 4 channels at a time: colour and cues apart (each channel is its own)
        parts = [cv2.resize(np.ascontiguousarray(image[..., k:k + 3]), (nw, nh), interpolation=interp)
                 for k in range(0, image.shape[2], 3)]
        resized = np.concatenate([q if q.ndim == 3 else q[..., None] for q in parts], axis=2)
    px, py = (sw - nw) // 2, (sh - nh) // 2
    out = np.full((sh, sw, image.shape[2]), PAD_VALUE if pad_value is None else pad_value, dtype=image.dtype)
    if pad_value is None and image.shape[2] > 3:
        out[..., 3:] = 0
    out[py : py + nh, px : px + nw] = resized
    return out, r, (float(px), float(py))


def boxes_to_letterbox(boxes: np.ndarray, ratio: float, pad: tuple[float, float]) -> np.ndarray:
    """(N, 4) xyxy boxes in image pixels -> letterboxed pixels."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 4) * ratio
    b[:, 0::2] += pad[0]
    b[:, 1::2] += pad[1]
    return b


def boxes_from_letterbox(boxes: np.ndarray, ratio: float, pad: tuple[float, float]) -> np.ndarray:
    """(N, 4) xyxy boxes in letterboxed pixels -> image pixels (inverse of :func:`boxes_to_letterbox`)."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 4).copy()
    b[:, 0::2] -= pad[0]
    b[:, 1::2] -= pad[1]
    return b / ratio


# ---------------------------------------------------------------------------------------------
# Augmentation
# ---------------------------------------------------------------------------------------------


@dataclass
class Augment:
    """Table 3.1 augmentation; every field 0 means no augmentation."""

    brightness: float = 0.18
    translate: float = 0.12
    scale: float = 0.16
    flip: float = 0.5

    def __post_init__(self):
        for name, v in asdict(self).items():
            if not (0.0 <= float(v) < 1.0 or (name == "flip" and float(v) == 1.0)):
                raise InvalidParameter(f"augmentation {name} must be in [0, 1), got {v!r}")

    def __call__(self, image: np.ndarray, boxes: np.ndarray, rng: np.random.Generator):
        """Augment a square (S, S, 3) uint8 RGB image (or (S, S, 4 or 5): RGB and the depth cues) and its (N, 4) xyxy boxes.

        Brightness changes the colour channels only; the geometric changes move every channel.

        Returns ``(image, boxes, keep)``: the new image, the surviving boxes and the boolean
        mask of which input boxes survived (to filter their classes).
        """
        import cv2

        img = image
        boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        if self.brightness > 0:
            gain = 1.0 + rng.uniform(-self.brightness, self.brightness)
            hsv = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2HSV)
            lut = np.clip(np.arange(256) * gain, 0, 255).astype(np.uint8)
            hsv[..., 2] = cv2.LUT(hsv[..., 2], lut)
            rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
            img = np.concatenate((rgb, img[..., 3:]), axis=2) if img.shape[2] > 3 else rgb
        size_h, size_w = img.shape[:2]
        s = 1.0 + rng.uniform(-self.scale, self.scale) if self.scale > 0 else 1.0
        tx = rng.uniform(-self.translate, self.translate) * size_w if self.translate > 0 else 0.0
        ty = rng.uniform(-self.translate, self.translate) * size_h if self.translate > 0 else 0.0
        keep = np.ones(len(boxes), dtype=bool)
        if s != 1.0 or tx != 0.0 or ty != 0.0:
            m = np.array([[s, 0, (1 - s) * size_w / 2 + tx], [0, s, (1 - s) * size_h / 2 + ty]])
            # the colour and each cue warped apart: OpenCV's border value has at most 4 entries (a fifth
            # channel would be padded with grey), and the cues are padded with 0
            parts = [np.ascontiguousarray(img[..., :3])] + [np.ascontiguousarray(img[..., k]) for k in range(3, img.shape[2])]
            warped = [cv2.warpAffine(q, m, (size_w, size_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                     borderValue=(PAD_VALUE,) * 3 if k == 0 else 0)
                      for k, q in enumerate(parts)]
            img = np.concatenate([w if w.ndim == 3 else w[..., None] for w in warped], axis=2)
            moved = boxes * s
            moved[:, 0::2] += m[0, 2]
            moved[:, 1::2] += m[1, 2]
            clipped = moved.copy()
            clipped[:, 0::2] = clipped[:, 0::2].clip(0, size_w)
            clipped[:, 1::2] = clipped[:, 1::2].clip(0, size_h)
            area0 = np.prod(moved[:, 2:] - moved[:, :2], 1)
            wh = clipped[:, 2:] - clipped[:, :2]
            keep = (wh[:, 0] > 2) & (wh[:, 1] > 2) & (wh.prod(1) > 0.2 * np.maximum(area0, 1e-9))
            boxes = clipped
        if self.flip > 0 and rng.random() < self.flip:
            img = img[:, ::-1]
            boxes = np.stack((size_w - boxes[:, 2], boxes[:, 1], size_w - boxes[:, 0], boxes[:, 3]), 1)
        return np.ascontiguousarray(img), boxes[keep], keep


# ---------------------------------------------------------------------------------------------
# Dataset on disk
# ---------------------------------------------------------------------------------------------


def read_data_yaml(root: Path) -> dict:
    """``DIR/data.yaml`` as a dict (empty when absent); FileFormatError when it is not a mapping."""
    import yaml

    path = root / "data.yaml"
    if not path.exists():
        return {}
    try:
        data = yaml.safe_load(read_config_text(path))
    except yaml.YAMLError as exc:
        raise FileFormatError(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
    if not isinstance(data, dict):
        raise FileFormatError(f"{path}: expected a mapping with train/test/nc/names, found {type(data).__name__}")
    return data


def split_dirs(root: str | Path, split: str) -> tuple[Path, Path]:
    """The images and labels folders of ``split`` in a YOLO-layout dataset at ``root``."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise DataNotFound(f"dataset {root} is a file; name the dataset folder (the one holding data.yaml, images/ and labels/)")
    if not root.is_dir():
        raise DataNotFound(f"dataset folder {root} does not exist")
    meta = read_data_yaml(root)
    other = {"test": "val", "val": "test"}.get(split, "")
    rel = meta.get(split) or meta.get(other, None)
    if not rel:
        # no data.yaml entry: DIR/images/<split>, or its partner (a "val" folder serves as the test split)
        rel = next((f"images/{s}" for s in (split, other) if s and (root / "images" / s).is_dir()), f"images/{split}")
    if not isinstance(rel, str):
        raise FileFormatError(f"{root / 'data.yaml'}: '{split}' must name one image folder, found {rel!r}"[:300])
    images = Path(rel) if Path(rel).is_absolute() else root / rel
    if not images.is_dir() and rel.startswith("../") and (root / rel[3:]).is_dir():
        # exports that write "train: ../train/images" next to DIR/train/images (read the Ultralytics way)
        images = root / rel[3:]
    if not images.is_dir() and meta.get("path"):
        # data.yaml's "path" (Ultralytics convention) is where the data lived when written; the folder
        # itself wins when it holds the split, so a moved dataset still reads.
        base = Path(meta["path"]) if Path(meta["path"]).is_absolute() else root / meta["path"]
        images = Path(rel) if Path(rel).is_absolute() else base / rel
    if not images.is_dir():
        raise FileFormatError(
            f"dataset {root}: expected the YOLO layout with images in {images} "
            f"(DIR/images/{split}/*.png and DIR/labels/{split}/*.txt), but that folder does not exist"
        )
    parts = list(images.parts)
    if "images" not in parts:
        raise FileFormatError(f"dataset {root}: image folder {images} has no 'images' component to map to labels")
    i = len(parts) - 1 - parts[::-1].index("images")
    labels = Path(*parts[:i], "labels", *parts[i + 1 :])
    if not labels.is_dir():
        raise FileFormatError(
            f"dataset {root}: expected labels for {images} in {labels} (YOLO layout), but that folder does not exist"
        )
    return images, labels


def read_labels(path: Path, n_classes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A YOLO label file -> classes (N,) int and boxes (N, 4) normalised cx cy w h.

    A missing or empty file means no boxes.  Windows line endings and a UTF-8 byte-order mark
    are read; values at most :data:`ROUNDING` outside [0, 1] are clipped into it; an exact
    duplicate of an earlier line is the same box and counts once.  ``n_classes``: class ids
    must be below it.  Anything else is a FileFormatError naming the file and line.
    """
    return _read_labels(path, n_classes)[:2]


def _read_labels(path: Path, n_classes: int | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`read_labels` plus the number of duplicate lines dropped (the one parser of
    :func:`leafkit.io.dataset.parse_yolo_labels`, also behind ``read_yolo`` and the dataset summary)."""
    return parse_yolo_labels(path, n_classes)


def class_names(meta: dict, where: str | Path = "data.yaml") -> list[str]:
    """The class names of a dataset's ``data.yaml`` (``meta``): ``names`` as a list or as the
    ``{0: name, ...}`` mapping Ultralytics writes, checked against ``nc``; ``["leaf"]`` when it
    names none.  FileFormatError naming ``where`` otherwise."""
    names = meta.get("names")
    nc = meta.get("nc")
    if nc is not None and (isinstance(nc, bool) or not isinstance(nc, int) or nc < 1):
        raise FileFormatError(f"{where}: 'nc' must be the number of classes (a whole number >= 1), found {nc!r}")
    if names is None:
        names = ["leaf"] if nc in (None, 1) else [str(i) for i in range(nc)]
    elif isinstance(names, dict):
        ids = range(len(names))
        if any(isinstance(k, bool) for k in names) or set(names) != set(ids):
            raise FileFormatError(f"{where}: 'names' as a mapping must have the keys 0, 1, ..., found {list(names)!r}"[:300])
        names = [names[k] for k in ids]
    elif not isinstance(names, list):
        raise FileFormatError(f"{where}: 'names' must be a list of class names, e.g. [leaf], found {names!r}"[:300])
    if not names or not all(isinstance(n, str | int) and not isinstance(n, bool) for n in names):
        raise FileFormatError(f"{where}: 'names' must be a list of class names, e.g. [leaf], found {names!r}"[:300])
    names = [str(n) for n in names]
    if nc is not None and nc != len(names):
        raise FileFormatError(f"{where}: 'nc' is {nc} but 'names' lists {len(names)} class(es) ({', '.join(names)})"[:300])
    return names


def yolo_to_pixels(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 4) normalised YOLO boxes (cx, cy, w, h) -> xyxy pixels of a ``width`` x ``height`` image.

    A box drawn past the border (centre inside, an edge outside) is the part inside the image,
    as the detector's boxes are.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if not len(b):
        return np.zeros((0, 4))
    cx, cy, bw, bh = b[:, 0] * width, b[:, 1] * height, b[:, 2] * width, b[:, 3] * height
    xyxy = np.stack((cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2), 1)
    xyxy[:, 0::2] = xyxy[:, 0::2].clip(0, width)
    xyxy[:, 1::2] = xyxy[:, 1::2].clip(0, height)
    return xyxy


def is_synthetic(meta: dict, where: str | Path = "data.yaml") -> bool:
    """``synthetic`` of a ``data.yaml`` (false when absent); FileFormatError unless true or false."""
    value = meta.get("synthetic", False)
    if value is None:
        return False
    if not isinstance(value, bool):
        raise FileFormatError(f"{where}: 'synthetic' must be true or false, found {value!r}"[:300])
    return value


def read_image(path: Path) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB; FileFormatError when it cannot be decoded."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileFormatError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class YoloDataset:
    """One split of a YOLO-layout dataset, letterboxed to ``img_size``.

    Parameters
    ----------
    root : dataset folder (see module docstring)
    split : "train" or "test" (any folder name under images/)
    img_size : side S of the square network input, or ``(width, height)`` of a rectangular one
        (e.g. ``(384, 288)`` for 4:3 images: no padding rows)
    augment : an :class:`Augment`, or None for none (evaluation)
    cache : keep every letterboxed image in memory (600 images at S=320 take ~180 MB, ~300 MB with
        the five channels of rgbhv);
        reading PNGs every epoch would cost more than the training step on a 2-core CPU
    limit : use only the first ``limit`` images (sorted by name)
    input : ``"rgb"`` (the thesis's colour images), ``"rgbh"``: a fourth channel, the
        horizontality of the surface at each pixel from the frame's depth image, or ``"rgbhv"``:
        horizontality and facing, five channels (:mod:`leafkit.detect.cue`; the depth must lie
        beside the images, DIR/depth/SPLIT/NAME.png)
    rig : the :class:`~leafkit.camera.CameraRig` that registers the cue (default: DIR/rig.yaml,
        else the thesis's D435i)
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        img_size: int = 416,
        augment: Augment | None = None,
        cache: bool = True,
        limit: int | None = None,
        input: str = "rgb",
        rig=None,
    ):
        from leafkit.errors import choice

        self.input = choice("input", input, INPUTS)
        self.rig = rig  # of the depth cue; None: DIR/rig.yaml, else the thesis D435i
        self.root = Path(root)
        self.split = split
        self.img_size = input_wh(img_size) if isinstance(img_size, (tuple, list)) else int(img_size)
        self.augment = augment
        self.images_dir, self.labels_dir = split_dirs(self.root, split)
        # sub-folders are read too (their labels sit at the same place under labels/); hidden entries are
        # left out: "._NAME.jpg" is the macOS metadata of NAME.jpg in an unpacked archive
        entries = [p for p in self.images_dir.rglob("*")
                   if not any(part.startswith(".") for part in p.relative_to(self.images_dir).parts)]
        files = sorted(p for p in entries if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        # photos OpenCV cannot read (a phone's HEIC, a camera's raw files): named below, not left out silently
        unread = sorted(p.name for p in entries if p.suffix.lower() in UNREADABLE_PHOTO_SUFFIXES)
        if limit is not None:
            files = files[: int(limit)]
        if not files:
            raise FileFormatError(f"dataset {self.root}: no images ({', '.join(IMAGE_SUFFIXES)}) in {self.images_dir}")
        self.files = files
        yaml_path = self.root / "data.yaml"
        self.names = class_names(read_data_yaml(self.root), yaml_path)
        if len(self.names) != 1:
            shown = ", ".join(self.names[:6]) + (", ..." if len(self.names) > 6 else "")
            raise FileFormatError(
                f"{yaml_path}: {len(self.names)} classes ({shown}), but leafkit's detector finds one, "
                "the target leaf: keep only the leaf boxes, as class 0, and write nc: 1, names: [leaf]"
            )
        self.label_files = [self.label_path(p) for p in files]
        if not any(lab.exists() for lab in self.label_files):
            # images without labels are background, but none of them with any label while the folder
            # holds label files means the names do not pair up (all boxes would be lost)
            stray = sorted(q for q in self.labels_dir.rglob("*.txt") if not q.name.startswith("."))
            if stray:
                raise FileFormatError(
                    f"dataset {self.root}: none of the {len(files)} images in {self.images_dir} has its label file, "
                    f"though {self.labels_dir} holds {len(stray)} .txt file(s) (e.g. {stray[0].name}); the label of "
                    f"{files[0].name} must be {self.label_files[0]}"
                )
        self.unpaired: list[Path] = []  # label files that pair with none of the images (their boxes are lost)
        if limit is None:
            mine = {lab.resolve() for lab in self.label_files}
            self.unpaired = sorted(q for q in self.labels_dir.rglob("*.txt") if not q.name.startswith(".")
                                   and q.resolve() not in mine and q.name != "classes.txt")
            if self.unpaired:
                warnings.warn(f"dataset {self.root}, split {split}: {len(self.unpaired)} label file(s) in "
                              f"{self.labels_dir} pair with no image, so their boxes are not used (e.g. "
                              f"{self.unpaired[0].name}; the label of an image NAME.jpg is NAME.txt)",
                              UserWarning, stacklevel=2)
        if unread:
            warnings.warn(f"dataset {self.root}, split {split}: {len(unread)} image(s) left out (e.g. {unread[0]}): "
                          f"OpenCV cannot read {', '.join(sorted({Path(n).suffix.lower() for n in unread}))} files; "
                          "convert them to JPEG or PNG", UserWarning, stacklevel=2)
        read = [_read_labels(lab, len(self.names)) for lab in self.label_files]
        self._labels = [(cls, boxes) for cls, boxes, _ in read]
        #: label files with exact duplicate lines (counted once) and how many were dropped
        self.duplicates = {lab: n for lab, (_, _, n) in zip(self.label_files, read, strict=True) if n}
        self._shapes: list[tuple[int, int] | None] = [None] * len(files)
        self._cache: list[tuple[np.ndarray, float, tuple[float, float]] | None] = [None] * len(files)
        self._cues: dict[int, np.ndarray] = {}
        self.cache = cache
        if self.input != "rgb":  # every depth image is looked for now, not an epoch into training
            from leafkit.detect.cue import missing_depth

            missing = missing_depth(files)
            if missing:
                raise DataNotFound(
                    f"dataset {self.root}: input {self.input} (colour and depth cues) needs each image's depth image, "
                    f"but {len(missing)} of the {len(files)} in {self.images_dir} have none (e.g. {missing[0]}); "
                    "use input rgb (leafkit train --input rgb) for colour only")

    def __len__(self) -> int:
        return len(self.files)

    def label_path(self, image: Path) -> Path:
        """The label file of an image of this split: same relative path under labels/, suffix .txt."""
        return (self.labels_dir / Path(image).relative_to(self.images_dir)).with_suffix(".txt")

    def image(self, i: int) -> np.ndarray:
        """The original image ``i``, (H, W, 3) uint8 RGB."""
        img = read_image(self.files[i])
        self._shapes[i] = img.shape[:2]
        return img

    def cue(self, i: int) -> np.ndarray:
        """The depth cues of image ``i`` (:func:`leafkit.detect.cue.image_cue`): (H, W) uint8
        horizontality for input ``"rgbh"``, (H, W, 2) horizontality and facing for ``"rgbhv"``."""
        from leafkit.detect.cue import image_cue

        c = self._cues.get(i)
        if c is None:
            # kept also with cache=False (1 byte per pixel; computing it costs ~10 ms): the test split
            # is evaluated every few epochs; with cache=True the letterboxed image holds it instead
            c = self._cues[i] = image_cue(self.files[i], self._shapes[i] or read_image(self.files[i]).shape, self.rig,
                                          self.input)
        return c

    def network_image(self, i: int) -> np.ndarray:
        """Image ``i`` as the network takes it before letterboxing: (H, W, 3) RGB, or RGB and the
        depth cues, (H, W, 4) with ``input="rgbh"`` and (H, W, 5) with ``"rgbhv"``."""
        img = self.image(i)
        if self.input != "rgb":
            c = self.cue(i)
            img = np.concatenate((img, c[..., None] if c.ndim == 2 else c), axis=2)
        return img

    def classes(self, i: int) -> np.ndarray:
        return self._labels[i][0]

    def gt_boxes(self, i: int) -> np.ndarray:
        """Ground-truth boxes of image ``i`` in its own pixels, (N, 4) xyxy."""
        if self._shapes[i] is None:
            self._letterboxed(i)
        h, w = self._shapes[i]
        return yolo_to_pixels(self._labels[i][1], w, h)

    def all_box_sizes(self) -> np.ndarray:
        """(N, 2) widths and heights of every training box in letterboxed input pixels (for anchors)."""
        out = []
        for i in range(len(self)):
            _, r, _ = self._letterboxed(i)
            b = self.gt_boxes(i)
            if len(b):
                out.append((b[:, 2:] - b[:, :2]) * r)
        return np.concatenate(out) if out else np.zeros((0, 2))

    def _letterboxed(self, i: int):
        item = self._cache[i]
        if item is None:
            item = letterbox(self.network_image(i), self.img_size)
            if self.cache:
                self._cache[i] = item
                self._cues.pop(i, None)  # held in the letterboxed image now
        return item

    def load(self, i: int, rng: np.random.Generator | None = None):
        """Image ``i`` letterboxed (and augmented when the dataset has ``augment`` and ``rng`` is given).

        Returns ``(image (H, W, C) uint8 (the input's height and width) (RGB, and the depth cues with input rgbh / rgbhv), boxes (N, 4) xyxy input
        pixels, classes (N,))``.
        """
        img, r, pad = self._letterboxed(i)
        boxes = boxes_to_letterbox(self.gt_boxes(i), r, pad)
        cls = self.classes(i)
        if self.augment is not None and rng is not None:
            img, boxes, keep = self.augment(img, boxes, rng)
            cls = cls[keep]
        return img, boxes, cls

    def batches(self, batch_size: int, rng: np.random.Generator | None = None, shuffle: bool = False,
                as_uint8: bool = False) -> Iterator:
        """Yield ``(images (B, C, H, W) float in [0, 1], targets (N, 6), indices)`` torch batches.

        ``targets`` rows are ``[index in batch, class, cx, cy, w, h]`` normalised by the input's
        width and height, the format :func:`leafkit.detect.loss.yolo_loss` takes.  ``as_uint8``:
        the images as uint8 0..255 instead (a quarter of the bytes to copy to a GPU, which
        divides them by 255 there).
        """
        import torch

        order = rng.permutation(len(self)) if (shuffle and rng is not None) else np.arange(len(self))
        s = np.array(input_wh(self.img_size), dtype=float)
        for start in range(0, len(order), batch_size):
            idx = order[start : start + batch_size]
            imgs, rows = [], []
            for b, i in enumerate(idx):
                img, boxes, cls = self.load(int(i), rng if self.augment is not None else None)
                imgs.append(img)
                if len(boxes):
                    cxcy = (boxes[:, :2] + boxes[:, 2:]) / 2 / s
                    wh = (boxes[:, 2:] - boxes[:, :2]) / s
                    rows.append(np.column_stack((np.full(len(boxes), b), cls, cxcy, wh)))
            x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2)
            if not as_uint8:
                x = x.float().div_(255.0)
            t = torch.from_numpy(np.concatenate(rows)).float() if rows else torch.zeros(0, 6)
            yield x, t, idx


class Prefetch:
    """An iterator over ``items`` produced ``depth`` ahead in a background thread, in the same order.

    For a GPU, which would otherwise wait while the next batch is letterboxed and augmented
    (numpy and OpenCV release the GIL for most of that).  One producer draws from ``items``
    in order, so a seeded augmentation draws exactly as without it.  An exception in the
    producer is raised by ``next``, at the item where it happened.  ``close()`` (or leaving a
    ``with`` block) stops the producer: use it as a context manager, since a step that raises
    leaves a traceback that keeps the iterator, and with it the thread, alive otherwise.
    By hand: neither the standard library nor torch offers this for an iterator (torch's
    DataLoader wants a Dataset and worker processes, whose random streams would change the
    augmentation).
    """

    _DONE = object()

    def __init__(self, items: Iterator, depth: int = 2):
        import queue
        import threading

        self._q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
        self._stop = threading.Event()
        self._finished = False
        self._thread = threading.Thread(target=self._produce, args=(iter(items),), name="leafkit-prefetch",
                                        daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        import queue

        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self, items) -> None:
        try:
            for item in items:
                if not self._put((None, item)):
                    return
            self._put((None, self._DONE))
        except BaseException as exc:  # handed to the consumer, raised there
            self._put((exc, None))

    def __iter__(self) -> Prefetch:
        return self

    def __next__(self):
        if self._finished:
            raise StopIteration
        exc, item = self._q.get()
        if exc is not None:
            self.close()
            raise exc
        if item is self._DONE:
            self.close()
            raise StopIteration
        return item

    def close(self) -> None:
        """Stop the producer (it finishes the item in hand) and wait for it."""
        self._finished = True
        self._stop.set()
        self._thread.join(timeout=5)

    def __enter__(self) -> Prefetch:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # an iterator dropped without close(): the thread still stops
        stop = getattr(self, "_stop", None)
        if stop is not None:
            stop.set()
