"""The YOLO dataset layout, letterboxing, and the data augmentation of Table 3.1.

Layout (what ``leafkit.synth`` writes and what Darknet/Ultralytics tools read)::

    DIR/data.yaml              train: images/train, test: images/test, nc: 1, names: [leaf]
    DIR/images/<split>/NAME.png
    DIR/labels/<split>/NAME.txt    one line per box: "class cx cy w h", normalised to [0, 1]

An image without a label file, or with an empty one, has no boxes (a background image).
Images are handed to the network in RGB order, ``(S, S, 3)`` uint8 after letterboxing
(resize keeping the aspect ratio, pad the short side with grey 114 to a square of side S).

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

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
PAD_VALUE = 114


# ---------------------------------------------------------------------------------------------
# Letterbox
# ---------------------------------------------------------------------------------------------


def letterbox(image: np.ndarray, size: int, pad_value: int = PAD_VALUE) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize ``image`` (H, W, 3) to fit a ``size`` x ``size`` square, keeping its aspect ratio.

    Returns the square image, the scale ``r`` (new = old * r) and the padding ``(px, py)``
    added on the left and top, so that ``x_square = x_image * r + px``.
    """
    import cv2

    h, w = image.shape[:2]
    r = min(size / h, size / w)
    nw, nh = max(1, int(round(w * r))), max(1, int(round(h * r)))
    interp = cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR
    resized = cv2.resize(image, (nw, nh), interpolation=interp) if (nw, nh) != (w, h) else image
    px, py = (size - nw) // 2, (size - nh) // 2
    out = np.full((size, size, image.shape[2]), pad_value, dtype=image.dtype)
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
        """Augment a square (S, S, 3) uint8 RGB image and its (N, 4) xyxy boxes.

        Returns ``(image, boxes, keep)``: the new image, the surviving boxes and the boolean
        mask of which input boxes survived (to filter their classes).
        """
        import cv2

        img = image
        boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        if self.brightness > 0:
            gain = 1.0 + rng.uniform(-self.brightness, self.brightness)
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
            lut = np.clip(np.arange(256) * gain, 0, 255).astype(np.uint8)
            hsv[..., 2] = cv2.LUT(hsv[..., 2], lut)
            img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        size_h, size_w = img.shape[:2]
        s = 1.0 + rng.uniform(-self.scale, self.scale) if self.scale > 0 else 1.0
        tx = rng.uniform(-self.translate, self.translate) * size_w if self.translate > 0 else 0.0
        ty = rng.uniform(-self.translate, self.translate) * size_h if self.translate > 0 else 0.0
        keep = np.ones(len(boxes), dtype=bool)
        if s != 1.0 or tx != 0.0 or ty != 0.0:
            m = np.array([[s, 0, (1 - s) * size_w / 2 + tx], [0, s, (1 - s) * size_h / 2 + ty]])
            img = cv2.warpAffine(
                img, m, (size_w, size_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                borderValue=(PAD_VALUE,) * 3,
            )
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
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        raise FileFormatError(f"{path}: not valid YAML{at} ({getattr(exc, 'problem', None) or type(exc).__name__})") from None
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
    rel = meta.get(split) or meta.get({"test": "val", "val": "test"}.get(split, ""), None) or f"images/{split}"
    images = Path(rel) if Path(rel).is_absolute() else root / rel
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


def read_labels(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A YOLO label file -> classes (N,) int and boxes (N, 4) normalised cx cy w h.

    A missing or empty file means no boxes.
    """
    if not path.exists():
        return np.zeros(0, dtype=int), np.zeros((0, 4))
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: not a text file (expected 'class cx cy w h' lines)") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        fields = line.split()
        try:
            values = [float(v) for v in fields]
        except ValueError:
            values = []
        if len(values) != 5 or not all(np.isfinite(values)) or values[0] < 0 or values[0] != int(values[0]):
            raise FileFormatError(f"{path}:{lineno}: expected 'class cx cy w h' (5 numbers), found {line!r}")
        if not all(0.0 <= v <= 1.0 for v in values[1:]) or values[3] <= 0 or values[4] <= 0:
            raise FileFormatError(f"{path}:{lineno}: box values must be normalised to [0, 1] with w, h > 0, found {line!r}")
        rows.append(values)
    if not rows:
        return np.zeros(0, dtype=int), np.zeros((0, 4))
    arr = np.array(rows)
    return arr[:, 0].astype(int), arr[:, 1:]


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
    img_size : side S of the square network input
    augment : an :class:`Augment`, or None for none (evaluation)
    cache : keep every letterboxed image in memory (600 images at S=320 take ~180 MB);
        reading PNGs every epoch would cost more than the training step on a 2-core CPU
    limit : use only the first ``limit`` images (sorted by name)
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        img_size: int = 416,
        augment: Augment | None = None,
        cache: bool = True,
        limit: int | None = None,
    ):
        self.root = Path(root)
        self.split = split
        self.img_size = int(img_size)
        self.augment = augment
        self.images_dir, self.labels_dir = split_dirs(self.root, split)
        files = sorted(p for p in self.images_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if limit is not None:
            files = files[: int(limit)]
        if not files:
            raise FileFormatError(f"dataset {self.root}: no images ({', '.join(IMAGE_SUFFIXES)}) in {self.images_dir}")
        self.files = files
        self.names = list(read_data_yaml(self.root).get("names", ["leaf"]))
        self._labels = [read_labels(self.labels_dir / (p.stem + ".txt")) for p in files]
        for p, (cls, _) in zip(files, self._labels, strict=True):
            if len(cls) and cls.max() >= len(self.names):
                raise FileFormatError(
                    f"{self.labels_dir / (p.stem + '.txt')}: class {int(cls.max())} but {self.root / 'data.yaml'} "
                    f"names {len(self.names)} class(es) ({', '.join(map(str, self.names))}); classes count from 0"
                )
        self._shapes: list[tuple[int, int] | None] = [None] * len(files)
        self._cache: list[tuple[np.ndarray, float, tuple[float, float]] | None] = [None] * len(files)
        self.cache = cache

    def __len__(self) -> int:
        return len(self.files)

    def image(self, i: int) -> np.ndarray:
        """The original image ``i``, (H, W, 3) uint8 RGB."""
        img = read_image(self.files[i])
        self._shapes[i] = img.shape[:2]
        return img

    def classes(self, i: int) -> np.ndarray:
        return self._labels[i][0]

    def gt_boxes(self, i: int) -> np.ndarray:
        """Ground-truth boxes of image ``i`` in its own pixels, (N, 4) xyxy."""
        if self._shapes[i] is None:
            self._letterboxed(i)
        h, w = self._shapes[i]
        b = self._labels[i][1]
        cx, cy, bw, bh = b[:, 0] * w, b[:, 1] * h, b[:, 2] * w, b[:, 3] * h
        return np.stack((cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2), 1) if len(b) else np.zeros((0, 4))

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
            item = letterbox(self.image(i), self.img_size)
            if self.cache:
                self._cache[i] = item
        return item

    def load(self, i: int, rng: np.random.Generator | None = None):
        """Image ``i`` letterboxed (and augmented when the dataset has ``augment`` and ``rng`` is given).

        Returns ``(image (S, S, 3) uint8 RGB, boxes (N, 4) xyxy input pixels, classes (N,))``.
        """
        img, r, pad = self._letterboxed(i)
        boxes = boxes_to_letterbox(self.gt_boxes(i), r, pad)
        cls = self.classes(i)
        if self.augment is not None and rng is not None:
            img, boxes, keep = self.augment(img, boxes, rng)
            cls = cls[keep]
        return img, boxes, cls

    def batches(self, batch_size: int, rng: np.random.Generator | None = None, shuffle: bool = False) -> Iterator:
        """Yield ``(images (B, 3, S, S) float in [0, 1], targets (N, 6), indices)`` torch batches.

        ``targets`` rows are ``[index in batch, class, cx, cy, w, h]`` normalised by S, the
        format :func:`leafkit.detect.loss.yolo_loss` takes.
        """
        import torch

        order = rng.permutation(len(self)) if (shuffle and rng is not None) else np.arange(len(self))
        s = float(self.img_size)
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
            x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float().div_(255.0)
            t = torch.from_numpy(np.concatenate(rows)).float() if rows else torch.zeros(0, 6)
            yield x, t, idx
