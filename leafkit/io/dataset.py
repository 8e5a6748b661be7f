"""RGB-D datasets on disk: the layout the detector, fusion and evaluation share.

::

    DIR/images/<split>/NAME.png   colour image, 8-bit, written from BGR by cv2.imwrite
                                  (so cv2.imread gives the true colours)
    DIR/depth/<split>/NAME.png    uint16 depth in millimetres, 0 = no measurement, in the
                                  DEPTH camera's frame and pixel grid (unaligned, as a
                                  RealSense records it)
    DIR/labels/<split>/NAME.txt   YOLO labels: "class cx cy w h" per line, normalized to
                                  the colour image size; class 0 = target leaf
    DIR/truth/<split>/NAME.json   synthetic data only: the frame's ground truth
    DIR/data.yaml                 train/test image folders, nc, names (YOLO convention),
                                  "synthetic": true|false
    DIR/rig.yaml                  optional: the camera rig (leafkit.calib_io.write_rig)

Splits are ``train`` and ``test`` (the thesis's 1000/100).  ``data.yaml`` also
names ``val: images/test`` because YOLO tools expect a validation entry; the
thesis had no separate validation set (section 3.3).
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter, yaml_problem
from leafkit.fsutil import atomic_path, atomic_write, read_config_text

SPLITS = ("train", "test")
CLASS_NAMES = ("leaf",)
DEPTH_SCALE_M = 0.001  # one depth unit = 1 mm


@dataclass
class FrameRecord:
    """One frame read from a dataset.

    rgb : (H, W, 3) uint8 in RGB order.
    depth_m : (Hd, Wd) float32 metres, 0 = missing (None if the frame has no depth file).
    boxes : (N, 4) float xyxy pixels of the labelled (class 0) leaves.
    classes : (N,) int class ids.
    truth : dict or None (synthetic frames only).
    """

    name: str
    split: str
    rgb: np.ndarray
    depth_m: np.ndarray | None
    boxes: np.ndarray
    classes: np.ndarray
    truth: dict | None

    @property
    def depth_mm(self) -> np.ndarray | None:
        if self.depth_m is None:
            return None
        return np.round(self.depth_m / DEPTH_SCALE_M).astype(np.uint16)


# ----------------------------------------------------------------------------- paths


def frame_paths(root: str | PathLike, split: str, name: str) -> dict[str, Path]:
    """The four files of one frame: {"image", "depth", "label", "truth"}."""
    root = Path(root)
    _check_split(split)
    return {
        "image": root / "images" / split / f"{name}.png",
        "depth": root / "depth" / split / f"{name}.png",
        "label": root / "labels" / split / f"{name}.txt",
        "truth": root / "truth" / split / f"{name}.json",
    }


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise InvalidParameter(f"split must be one of {list(SPLITS)}, got {split!r}")


def list_frames(root: str | PathLike, split: str) -> list[str]:
    """Frame names (sorted) that have an image in ``root/images/<split>``."""
    root = Path(root)
    _check_split(split)
    folder = root / "images" / split
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.png") if not p.name.startswith("."))


# ----------------------------------------------------------------------------- YOLO labels


def boxes_to_yolo(boxes: np.ndarray, size: tuple[int, int], classes: Sequence[int] | None = None) -> str:
    """(N, 4) xyxy pixel boxes -> YOLO label text ("class cx cy w h" per line, normalized).

    ``size`` is the image's (width, height).  Boxes are clipped to the image; a box
    that is not four finite numbers, or is empty once clipped, is an InvalidParameter.
    """
    try:
        W, H = (int(v) for v in size)
    except (TypeError, ValueError):
        raise InvalidParameter(f"size must be the image's (width, height), got {size!r}") from None
    if W < 1 or H < 1:
        raise InvalidParameter(f"size must be the image's (width, height) in pixels, got {size!r}")
    try:
        raw = np.asarray(boxes, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(f"boxes must be an (N, 4) array of xyxy pixels, got {boxes!r:.80}") from None
    if raw.size and (raw.ndim != 2 or raw.shape[1] != 4):
        raise InvalidParameter(f"boxes must be an (N, 4) array of xyxy pixels, got shape {raw.shape}")
    b = raw.reshape(-1, 4)
    if not np.isfinite(b).all():
        raise InvalidParameter(f"boxes must be finite numbers, got {b[~np.isfinite(b).all(axis=1)][0].tolist()}")
    if classes is None:
        classes = [0] * len(b)
    cls = list(classes)
    if len(cls) != len(b):
        raise InvalidParameter(f"classes must have one entry per box ({len(b)}), got {len(cls)}")
    for c in cls:
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0:
            raise InvalidParameter(f"classes must be whole numbers >= 0, got {c!r}")
    x1 = np.clip(b[:, 0], 0, W)
    x2 = np.clip(b[:, 2], 0, W)
    y1 = np.clip(b[:, 1], 0, H)
    y2 = np.clip(b[:, 3], 0, H)
    lines = []
    for c, a1, b1, a2, b2 in zip(cls, x1, y1, x2, y2, strict=True):
        if a2 <= a1 or b2 <= b1:
            raise InvalidParameter(f"box {[a1, b1, a2, b2]} is empty inside a {W}x{H} image")
        lines.append(
            f"{int(c)} {(a1 + a2) / 2 / W:.6f} {(b1 + b2) / 2 / H:.6f} {(a2 - a1) / W:.6f} {(b2 - b1) / H:.6f}"
        )
    return "".join(line + "\n" for line in lines)


#: how far outside [0, 1] a label value may be and still count as rounding (clipped to [0, 1]):
#: exporters that compute ``x / width`` in floating point write 1.0000001 or -1e-9 for edge boxes
ROUNDING = 1e-5


def parse_yolo_labels(path: str | PathLike, n_classes: int | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """The one reader of YOLO label files: (classes (N,) int, boxes (N, 4) normalised cx cy w h, duplicates dropped).

    Training (:func:`leafkit.detect.data.read_labels`), :func:`read_yolo`, :func:`read_frame` and
    :func:`dataset_summary` all read labels through it, so a file that trains is a file they read.
    A missing or empty file means no boxes.  Windows line endings and a UTF-8 byte-order mark are
    read; a class written ``0.0`` is class 0; values at most :data:`ROUNDING` outside [0, 1] are
    clipped into it; an exact duplicate of an earlier line is the same box and counts once.
    ``n_classes``: class ids must be below it.  Anything else is a FileFormatError naming the file
    and line.
    """
    path = Path(path)
    if not path.exists():
        return np.zeros(0, dtype=int), np.zeros((0, 4)), 0
    if path.is_dir():
        raise FileFormatError(f"label file {path} is a folder (a YOLO label file has lines 'class cx cy w h')")
    try:
        text = path.read_bytes().decode("utf-8-sig")  # -sig: a byte-order mark of a Windows tool's export
    except UnicodeDecodeError:
        raise FileFormatError(f"label file {path}: not a text file (a YOLO label file has lines 'class cx cy w h')") from None
    rows, seen = [], set()
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        fields = line.split()
        try:
            values = [float(v) for v in fields]
        except ValueError:
            values = []
        if len(values) == 5 and all(np.isfinite(values)) and values[0] < 0:
            raise FileFormatError(f"{path}:{lineno}: the class must be an index >= 0, found {line!r}")
        if len(values) != 5 or not all(np.isfinite(values)) or values[0] != int(values[0]):
            extra = ""
            if len(values) > 5 and all(np.isfinite(values)):
                extra = (" (a polygon, i.e. a segmentation label: export boxes instead)" if len(values) >= 7 and len(values) % 2
                         else " (a sixth column, such as a confidence, is not part of a label)")
            raise FileFormatError(f"{path}:{lineno}: expected 'class cx cy w h' (5 numbers), found {line!r}{extra}")
        if n_classes is not None and values[0] >= n_classes:
            raise FileFormatError(
                f"{path}:{lineno}: class {int(values[0])}, but the dataset has "
                + ("one class, 0 (the target leaf)" if n_classes == 1 else f"{n_classes} classes, 0 to {n_classes - 1}")
            )
        box = values[1:]
        if not all(-ROUNDING <= v <= 1.0 + ROUNDING for v in box) or box[2] <= 0 or box[3] <= 0:
            raise FileFormatError(f"{path}:{lineno}: box values must be normalised to [0, 1] with w, h > 0, found {line!r}")
        values = [values[0], *np.clip(box, 0.0, 1.0).tolist()]
        key = tuple(values)
        if key in seen:
            continue
        seen.add(key)
        rows.append(values)
    n_dup = sum(1 for line in text.splitlines() if line.strip()) - len(rows)
    if not rows:
        return np.zeros(0, dtype=int), np.zeros((0, 4)), n_dup
    arr = np.array(rows)
    return arr[:, 0].astype(int), arr[:, 1:], n_dup


def read_yolo(path: str | PathLike, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A YOLO label file -> (boxes (N, 4) xyxy pixels, classes (N,) int), read by :func:`parse_yolo_labels`.

    ``size`` is the image's (width, height).  A missing file means no objects.
    """
    W, H = size
    classes, norm, _ = parse_yolo_labels(path)
    if not len(classes):
        return np.zeros((0, 4)), np.zeros(0, int)
    cx, cy, w, h = norm.T
    boxes = np.stack([(cx - w / 2) * W, (cy - h / 2) * H, (cx + w / 2) * W, (cy + h / 2) * H], axis=1)
    # six-decimal text rounds edge boxes a hair outside the image
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, W)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, H)
    return boxes, classes


# ----------------------------------------------------------------------------- frames


def write_frame(
    root: str | PathLike,
    split: str,
    name: str,
    rgb: np.ndarray,
    depth_mm: np.ndarray | None = None,
    boxes: np.ndarray | None = None,
    truth: dict | None = None,
    classes: Sequence[int] | None = None,
    png_compression: int = 1,
) -> dict[str, Path]:
    """Write one frame: every input is checked first, then each file is written atomically.

    rgb : (H, W, 3) uint8 RGB.  depth_mm : (Hd, Wd) uint16 millimetres.
    boxes : (N, 4) xyxy colour-image pixels of class ``classes`` (default all 0).
    ``name`` is a file stem (no folder).  The colour image, which makes the frame
    part of the data set (:func:`list_frames`), is written last, so an interrupted
    call never leaves a frame listed without its depth, labels or truth.  Writing a frame again
    replaces all of it: a depth image or truth file of the earlier frame that this call does not
    give is removed.
    """
    import cv2

    from leafkit.fsutil import json_text

    if not isinstance(name, str) or not name or name in (".", "..") or any(c in name for c in "/\\\0"):
        raise InvalidParameter(f"frame name must be a file stem without folders, got {name!r}")
    paths = frame_paths(root, split, name)
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InvalidParameter(f"rgb must be an (H, W, 3) uint8 array, got {rgb.dtype} {rgb.shape}")
    d = None
    if depth_mm is not None:
        d = np.asarray(depth_mm)
        if d.dtype != np.uint16 or d.ndim != 2:
            raise InvalidParameter(f"depth_mm must be an (H, W) uint16 array (millimetres), got {d.dtype} {d.shape}")
    H, W = rgb.shape[:2]
    text = boxes_to_yolo(boxes if boxes is not None else np.zeros((0, 4)), (W, H), classes)
    truth_text = None
    if truth is not None:
        try:
            truth_text = json_text(truth)
        except (TypeError, ValueError) as exc:
            raise InvalidParameter(f"truth of frame {name!r} is not JSON ({exc})") from None
    opts = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
    # a frame written again without depth or truth loses the earlier frame's: read_frame would pair them
    # with the new image
    for key, given in (("depth", d is not None), ("truth", truth_text is not None)):
        if not given:
            paths[key].unlink(missing_ok=True)
    if d is not None:
        _imwrite(paths["depth"], d, opts)
    with atomic_write(paths["label"]) as fh:
        fh.write(text)
    if truth_text is not None:
        with atomic_write(paths["truth"]) as fh:
            fh.write(truth_text)
    _imwrite(paths["image"], np.ascontiguousarray(rgb[..., ::-1]), opts)
    return paths


def _imwrite(path: Path, img: np.ndarray, opts) -> None:
    import cv2

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img, opts):
            raise FileFormatError(f"could not write image {path}")


def read_depth_png(path: str | PathLike, scale_m: float | None = None) -> np.ndarray:
    """A uint16 depth PNG -> (H, W) float32 metres (0 = missing).

    One unit is ``scale_m`` metres; by default the ``depth_units_m`` of the dataset's ``data.yaml``
    when the file sits in the layout (``ROOT/depth/SPLIT/NAME.png``; e.g. 0.0001 for a camera that
    writes tenths of a millimetre), else 1 mm."""
    import cv2

    path = Path(path)
    if not path.exists():
        raise DataNotFound(f"depth image {path} does not exist")
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.dtype != np.uint16 or d.ndim != 2:
        found = "unreadable" if d is None else f"{d.dtype} {d.shape}"
        raise FileFormatError(f"depth image {path}: expected a one-channel 16-bit PNG (millimetres), found {found}")
    return d.astype(np.float32) * np.float32(depth_scale_of(path) if scale_m is None else scale_m)


#: the depth units a data.yaml may give (m per unit): a micrometre to a centimetre
DEPTH_UNITS_RANGE_M = (1e-6, 0.01)


def _layout_root(depth_path: Path) -> Path | None:
    """ROOT of ``ROOT/depth/SPLIT/NAME.png`` (sub-folders of the split too), else None."""
    for parent in depth_path.parents:
        if parent.name == "depth":
            return parent.parent
    return None


#: photo formats a folder of images may hold that OpenCV cannot read: named in a warning, not skipped silently
UNREADABLE_PHOTO_SUFFIXES = (".heic", ".heif", ".avif", ".gif", ".dng", ".cr2", ".cr3", ".nef", ".arw", ".raf",
                             ".orf", ".rw2", ".raw")


def find_file(folder: Path, name: str, suffixes: Sequence[str]) -> Path | None:
    """``folder/NAME.suffix`` for the first suffix that exists, in lower or upper case (``0001.PNG`` as
    some cameras' software writes it)."""
    for s in suffixes:
        for sfx in (s, s.upper()):
            p = folder / f"{name}{sfx}"
            if p.exists():
                return p
    return None


def find_depth(root: str | PathLike, split: str, name: str) -> Path | None:
    """The depth file of a dataset frame: ``depth/SPLIT/NAME.png`` (or ``.PNG``, or ``.npy`` in metres)."""
    return find_file(Path(root) / "depth" / split, name, (".png", ".npy"))


def read_depth_npy(path: str | PathLike) -> np.ndarray:
    """A ``.npy`` depth image in metres as (H, W) float32, checked."""
    try:
        depth = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise FileFormatError(f"depth file {path}: expected a .npy array of metres ({exc})") from None
    if depth.ndim != 2 or depth.dtype.kind not in "fiu":
        raise FileFormatError(f"depth file {path}: expected a 2-D array of metres, found {depth.dtype} {depth.shape}")
    if depth.dtype.kind in "iu" and depth.size and depth.max() > 20:  # whole millimetres, not metres
        raise FileFormatError(f"depth file {path}: integer values up to {depth.max()}: a .npy depth holds float "
                              "metres; write millimetres as a 16-bit PNG (depth/<split>/NAME.png) or divide by 1000")
    return depth.astype(np.float32)


_CACHE: dict[tuple[str, str, int], object] = {}


def _cached(path: Path, parse, absent):
    """``parse(path)``, read again only when the file changes (kept per resolved path and modification
    time); ``absent`` when there is no such file."""
    try:
        key = (parse.__name__, str(path.resolve()), path.stat().st_mtime_ns)
    except OSError:
        return absent
    if key not in _CACHE:
        _CACHE[key] = parse(path)
    return _CACHE[key]


def dataset_info(root: str | PathLike) -> dict:
    """What a dataset's ``data.yaml`` says about reading its frames: ``depth_scale_m`` (its
    ``depth_units_m``, default 0.001), ``rig_note`` (why an extracted recording has no ``rig.yaml``,
    else None) and ``extrinsic_warning`` (the extraction's warning of an identity depth-to-colour
    extrinsic, else None).  A dataset without ``data.yaml`` gets the defaults.  Cached per file
    and modification time."""
    return _cached(Path(root) / "data.yaml", _parse_dataset_info,
                   {"depth_scale_m": DEPTH_SCALE_M, "rig_note": None, "extrinsic_warning": None})


def _parse_dataset_info(path: Path) -> dict:
    import yaml

    try:  # not read_data_yaml: a labelling tool's data.yaml without 'train' (val only) is fine here
        d = yaml.safe_load(read_config_text(path))
    except yaml.YAMLError as exc:
        raise FileFormatError(f"{path} is not valid YAML: {yaml_problem(exc)}") from None
    except RecursionError:  # PyYAML builds nested lists recursively: "[[[[..." thousands deep
        raise FileFormatError(f"{path} is not a data.yaml (YAML nested too deeply)") from None
    if d is None:
        d = {}
    if not isinstance(d, dict):
        raise FileFormatError(f"{path}: expected a mapping (train, test, names, ...), got {type(d).__name__}")
    units = d.get("depth_units_m", DEPTH_SCALE_M)
    lo, hi = DEPTH_UNITS_RANGE_M
    if isinstance(units, bool) or not isinstance(units, (int, float)) or not lo <= units <= hi:
        raise FileFormatError(f"{path}: depth_units_m must be the metres of one depth unit, {lo:g}..{hi:g} "
                              f"(0.001 for millimetres), got {units!r}")
    ext = d.get("extraction") if isinstance(d.get("extraction"), dict) else {}
    rig_note = None
    if "rig" in ext and not ext.get("rig") and not (path.parent / "rig.yaml").is_file():
        rig_note = str(ext.get("note") or "the recording it was extracted from had no usable camera_info")
    return {"depth_scale_m": float(units), "rig_note": rig_note,
            "extrinsic_warning": str(ext["warning"]) if ext.get("warning") else None}


def label_boxes(root: str | PathLike, split: str, name: str, size: tuple[int, int]) -> np.ndarray:
    """(N, 4) xyxy pixel boxes of a frame's YOLO label file ``ROOT/labels/SPLIT/NAME.txt`` (hand-labelled
    boxes, e.g. from a labelling tool), for an image of ``size`` (width, height); read as training reads
    them (:func:`leafkit.detect.data.read_labels`: class 0 only, the target leaf).  A missing file in an
    existing labels folder is a frame without boxes (the YOLO convention); no labels folder at all is
    DataNotFound."""
    from leafkit.detect.data import read_labels, yolo_to_pixels

    folder = Path(root) / "labels" / split
    if not folder.is_dir():
        raise DataNotFound(f"boxes from labels: dataset {root} has no labels folder {folder}")
    _, b = read_labels(folder / f"{name}.txt", n_classes=1)
    return yolo_to_pixels(b, *size)


def frame_times(root: str | PathLike) -> dict[str, float]:
    """Each frame's depth time in seconds from ``ROOT/frames.csv`` (what ``leafkit recording extract``
    writes: ``name, t_color_ns, t_depth_ns, dt_ms``); empty when there is none.  Cached per file."""
    return _cached(Path(root) / "frames.csv", _parse_frame_times, {})


def _parse_frame_times(path: Path) -> dict[str, float]:
    import csv

    times: dict[str, float] = {}
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            for row in csv.DictReader(fh):
                try:
                    times[row["name"]] = int(row["t_depth_ns"]) * 1e-9
                except (KeyError, TypeError, ValueError):
                    raise FileFormatError(f"{path}: expected columns name and t_depth_ns (integer "
                                          f"nanoseconds), found the row {row}") from None
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: not a text file (expected the CSV of leafkit recording extract)") from None
    except csv.Error as exc:  # a field past the csv module's limit (128 KiB), a NUL byte
        raise FileFormatError(f"{path}: not the CSV of leafkit recording extract ({exc})") from None
    return times


def depth_scale_of(depth_path: str | PathLike) -> float:
    """Metres per unit of a depth PNG: its dataset's ``depth_units_m`` (:func:`dataset_info`), else 1 mm."""
    root = _layout_root(Path(depth_path))
    return dataset_info(root)["depth_scale_m"] if root is not None else DEPTH_SCALE_M


def read_rgb(path: str | PathLike) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB."""
    import cv2

    path = Path(path)
    if not path.exists():
        raise DataNotFound(f"image {path} does not exist")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileFormatError(f"image {path} could not be decoded as an image")
    return np.ascontiguousarray(bgr[..., ::-1])


def read_frame(root: str | PathLike, split: str, name: str) -> FrameRecord:
    """Read one frame (missing depth or truth -> None; missing label file -> no boxes)."""
    p = frame_paths(root, split, name)
    rgb = read_rgb(p["image"])
    depth = read_depth_png(p["depth"]) if p["depth"].exists() else None
    H, W = rgb.shape[:2]
    boxes, classes = read_yolo(p["label"], (W, H))
    truth = read_truth(p["truth"]) if p["truth"].exists() else None
    return FrameRecord(name, split, rgb, depth, boxes, classes, truth)


def read_truth(path: str | PathLike) -> dict:
    """A synthetic frame's truth file: a JSON object, or a FileFormatError naming the file."""
    path = Path(path)
    try:
        truth = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise FileFormatError(f"truth file {path} is not text (expected JSON)") from None
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"truth file {path} is not valid JSON: {exc}") from None
    except RecursionError:  # "[[[[..." thousands deep
        raise FileFormatError(f"truth file {path} is not a frame's truth (JSON nested too deeply)") from None
    if not isinstance(truth, dict):
        raise FileFormatError(f"truth file {path}: expected a JSON object with 'leaves', got {type(truth).__name__}")
    return truth


def iter_frames(root: str | PathLike, split: str = "train", limit: int | None = None) -> Iterator[FrameRecord]:
    """Iterate the frames of a split in name order (``limit`` = at most that many)."""
    from leafkit.errors import number

    limit = number("limit", limit, 0, integer=True, none=True)  # -1 would have meant all but the last
    root = Path(root)
    if not root.is_dir():
        raise DataNotFound(f"dataset folder {root} does not exist")
    names = list_frames(root, split)
    for name in names[:limit] if limit is not None else names:
        yield read_frame(root, split, name)


# ----------------------------------------------------------------------------- data.yaml


def write_data_yaml(root: str | PathLike, synthetic: bool, extra: dict | None = None) -> Path:
    """Write DIR/data.yaml (YOLO convention; relative paths resolved against ``path``)."""
    import yaml

    root = Path(root)
    d = {
        "path": str(root.resolve()),
        "train": "images/train",
        "val": "images/test",
        "test": "images/test",
        "nc": len(CLASS_NAMES),
        "names": list(CLASS_NAMES),
        "synthetic": bool(synthetic),
        "depth": "depth",
        "depth_units_m": DEPTH_SCALE_M,
    }
    d.update(extra or {})
    with atomic_write(root / "data.yaml") as fh:
        yaml.safe_dump(d, fh, sort_keys=False)
    return root / "data.yaml"


def read_data_yaml(root: str | PathLike) -> dict:
    """Read DIR/data.yaml (DataNotFound / FileFormatError with the path)."""
    import yaml

    path = Path(root) / "data.yaml"
    if not path.exists():
        raise DataNotFound(f"{path} does not exist: not a leafkit dataset folder")
    try:
        d = yaml.safe_load(read_config_text(path))
    except yaml.YAMLError as exc:
        raise FileFormatError(f"{path} is not valid YAML: {yaml_problem(exc)}") from None
    if not isinstance(d, dict) or "train" not in d or "names" not in d:
        raise FileFormatError(f"{path}: expected a mapping with 'train', 'test', 'nc' and 'names', got {d!r}"[:300])
    return d


def target_boxes(truth: dict, where: str = "truth") -> np.ndarray:
    """(N, 4) xyxy boxes of a frame's target leaves (truth JSON), in their order; FileFormatError naming
    ``where`` when ``leaves`` is not a list of objects with a ``box`` of 4 finite numbers."""
    leaves = truth.get("leaves") if isinstance(truth, dict) else None  # a truth without 'leaves' is not one
    if not isinstance(leaves, list) or not all(isinstance(leaf, dict) and "box" in leaf for leaf in leaves):
        raise FileFormatError(f"{where}: expected 'leaves', a list of objects with a 'box' [x1, y1, x2, y2]")
    flags = [leaf.get("target", True) for leaf in leaves]
    bad = [f for f in flags if not isinstance(f, bool)]
    if bad:  # "yes" or "false" would read as true and fuse every leaf
        raise FileFormatError(f"{where}: a leaf's 'target' must be true or false, got {bad[0]!r}")
    leaves = [leaf for leaf, f in zip(leaves, flags, strict=True) if f]
    try:
        boxes = np.array([leaf["box"] for leaf in leaves], dtype=float).reshape(-1, 4)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer past a float's range
        raise FileFormatError(f"{where}: every leaf's 'box' must be 4 numbers [x1, y1, x2, y2]") from None
    if boxes.shape[0] != len(leaves) or not np.isfinite(boxes).all():
        raise FileFormatError(f"{where}: every leaf's 'box' must be 4 finite numbers [x1, y1, x2, y2]")
    return boxes


def dataset_summary(root: str | PathLike) -> dict:
    """Counts per split: frames, labelled boxes, frames with depth and truth."""
    root = Path(root)
    out = {}
    for split in SPLITS:
        names = list_frames(root, split)
        n_boxes = 0
        for n in names:
            lab = root / "labels" / split / f"{n}.txt"
            if lab.exists():  # the training's own reader: a malformed label file is one line naming it
                n_boxes += len(read_yolo(lab, (1, 1))[1])
        out[split] = {
            "frames": len(names),
            "boxes": n_boxes,
            "depth": sum((root / "depth" / split / f"{n}.png").exists() for n in names),
            "truth": sum((root / "truth" / split / f"{n}.json").exists() for n in names),
        }
    return out
