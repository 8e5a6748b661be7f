"""Calibration files: OpenCV FileStorage YAML, ROS camera_info YAML, and the thesis's matrices.

Formats read by :func:`read_camera` (detected from the content):

* **OpenCV FileStorage YAML** as OpenCV's calibration sample writes it
  (``%YAML:1.0`` header, ``camera_matrix`` and ``distortion_coefficients`` as
  ``!!opencv-matrix``, ``image_width``, ``image_height``).  Written by
  :func:`write_camera` through ``cv2.FileStorage`` itself, so OpenCV reads it back.
* **ROS camera_info YAML** as ``camera_calibration_parsers`` writes it
  (``camera_matrix: {rows, cols, data}``, ``distortion_model`` plumb_bob or
  rational_polynomial, ...), and the ``sensor_msgs/CameraInfo`` message as
  ``rostopic echo`` / ``ros2 topic echo`` print it (``K``/``k``, ``D``/``d``, ``width``, ``height``).
* **leafkit camera YAML** (``format: leafkit-camera/1``): plain YAML that can
  mark values unknown with ``null``; used for the thesis's truncated D1.

Reading is done with PyYAML rather than ``cv2.FileStorage`` so that a malformed
file gives a :class:`~leafkit.errors.FileFormatError` naming the file and the
field (FileStorage reports only "empty node").

The thesis's numbers (section 4.2.1 and 4.2.2) are kept here as constants and in
``data/calibration/``; a test checks that the two agree.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from leafkit.camera import DIST_NAMES, MAX_RIG_BASELINE_M, CameraModel, CameraRig, is_rigid
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter, yaml_problem

__all__ = [
    "read_camera",
    "write_camera",
    "read_transform",
    "write_transform",
    "read_rig",
    "write_rig",
    "detect_format",
    "thesis_p2_d2",
    "thesis_p1_d1",
    "assumed_d435i_depth",
    "THESIS_P1",
    "THESIS_D1_KNOWN",
    "THESIS_P2",
    "THESIS_D2",
    "THESIS_T_DEPTH_TO_COLOR",
    "THESIS_T_DEPTH_TO_COLOR_AS_PRINTED",
    "D435I_DEPTH_K",
]

# ---------------------------------------------------------------------- thesis numbers
#: P1, the USB board camera ELP-USBFHD01M-L21 (thesis 4.2.1).  Image size not given
#: (cx, cy ~ (662, 394) suggest 1280x720, but the thesis does not say).
THESIS_P1 = np.array(
    [
        [654.98866183279665, 0.0, 662.02409727903864],
        [0.0, 639.94394769101689, 394.28107906715690],
        [0.0, 0.0, 1.0],
    ]
)
#: D1 = (k1, k2, p1, p2, k3): the thesis text is truncated; only its last two values survive.
THESIS_D1_KNOWN = {"k1": None, "k2": None, "p1": None, "p2": -0.0025829818360963387, "k3": 0.35058193751798555}

#: P2, the RealSense D435i colour camera (thesis 4.2.1), at 640x480.
THESIS_P2 = np.array(
    [
        [612.547119140625, 0.0, 319.91510009765625],
        [0.0, 611.4494018554688, 236.07823181152344],
        [0.0, 0.0, 1.0],
    ]
)
#: D2 = (k1, k2, p1, p2, k3) of the D435i colour camera (thesis 4.2.1).
THESIS_D2 = np.array([-0.434515956086, 0.156558117566, -0.00678458464834, 0.00792117520961, 0.0])
THESIS_P2_SIZE = (640, 480)

#: T_depth^cam exactly as printed in thesis 4.2.2.  Its rotation is not orthonormal
#: (rows 2 and 3 have dot product 3.9e-4): element (3, 2) has lost its minus sign.
THESIS_T_DEPTH_TO_COLOR_AS_PRINTED = np.array(
    [
        [0.999996185303, 0.002035569865, 0.001876220456, 0.0147790554911],
        [-0.00203593517, 0.999997913837, 0.000192823587, 0.0001829413085],
        [-0.00187582406, 0.000196642708, 0.999998211861, 0.0002062431449],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
#: T_depth^cam with the sign of element (3, 2) restored: orthonormal to 3e-8 (the printed
#: one only to 4e-4).  The two differ by 0.02 deg.  Maps depth-frame points to colour-frame points.
THESIS_T_DEPTH_TO_COLOR = THESIS_T_DEPTH_TO_COLOR_AS_PRINTED.copy()
THESIS_T_DEPTH_TO_COLOR[2, 1] = -THESIS_T_DEPTH_TO_COLOR[2, 1]

#: Depth-stream intrinsics: NOT in the thesis.  A typical D435i depth stream at 640x480
#: (engineering choice; replace with your device's values from librealsense).
D435I_DEPTH_K = np.array([[385.0, 0.0, 320.0], [0.0, 385.0, 240.0], [0.0, 0.0, 1.0]])
D435I_DEPTH_SIZE = (640, 480)

_P2_NAME = "RealSense D435i colour (thesis P2/D2)"
_DEPTH_NAME = "RealSense D435i depth (assumed: not in the thesis)"


def thesis_p2_d2() -> CameraModel:
    """The thesis's D435i colour camera: P2, D2 at 640x480."""
    return CameraModel(THESIS_P2, THESIS_D2, THESIS_P2_SIZE, name=_P2_NAME)


def assumed_d435i_depth() -> CameraModel:
    """A typical D435i depth stream (640x480, fx = fy = 385, no distortion); not from the thesis."""
    return CameraModel(D435I_DEPTH_K, np.zeros(0), D435I_DEPTH_SIZE, name=_DEPTH_NAME)


def thesis_p1_d1(fill: Mapping[str, float] | None = None, size: tuple[int, int] | None = None) -> CameraModel:
    """The USB camera's P1/D1.  D1's k1, k2, p1 and the image size are unknown: supply them.

    Raises :class:`InvalidParameter` naming what is missing.
    """
    d, missing = _fill_dist(THESIS_D1_KNOWN, fill or {})
    missing += [] if size is not None else ["size"]
    if missing:
        raise InvalidParameter(
            "thesis P1/D1 (USB camera ELP-USBFHD01M-L21): "
            f"{', '.join(missing)} unknown (D1 is truncated in the thesis, the image size is not given); "
            "pass fill={'k1': ..., 'k2': ..., 'p1': ...} and size=(width, height)"
        )
    return CameraModel(THESIS_P1, d, size, name="ELP-USBFHD01M-L21 USB camera (thesis P1/D1, completed by user)")


def _fill_dist(known: Mapping[str, Any], fill: Mapping[str, Any]) -> tuple[list[float], list[str]]:
    names = [n for n in DIST_NAMES if n in known]
    unknown_fill = set(fill) - set(DIST_NAMES) - {"image_width", "image_height"}
    if unknown_fill:
        raise InvalidParameter(f"fill has unknown keys {sorted(unknown_fill)}; expected some of {list(DIST_NAMES)}")
    values, missing = [], []
    for n in names:
        v = known[n] if known[n] is not None else fill.get(n)
        if v is None:
            missing.append(n)
            values.append(0.0)
        else:
            values.append(float(v))
    return values, missing


# ---------------------------------------------------------------------- YAML loading
#: More values than any calibration matrix has (rows x cols beyond this is a corrupt header).
_MAX_MATRIX_VALUES = 10_000


class _Loader(__import__("yaml").SafeLoader):
    """SafeLoader that understands OpenCV's !!opencv-matrix tag."""


def _opencv_matrix(loader, node):
    m = loader.construct_mapping(node, deep=True)
    return {"__opencv_matrix__": True, **m}


_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)
_Loader.add_constructor("tag:yaml.org,2002:opencv-nd-matrix", _opencv_matrix)


def _load_yaml(path: Path) -> tuple[Any, str]:
    import yaml

    if not path.exists():
        raise DataNotFound(f"calibration file {path} does not exist")
    if path.is_dir():
        raise FileFormatError(f"calibration file {path} is a folder, expected a YAML file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: expected a YAML text file, found binary content") from None
    except OSError as exc:  # no permission, a socket or device in the way
        raise FileFormatError(f"calibration file {path}: cannot read it ({exc.strerror or exc})") from None
    head = text.lstrip("\ufeff \t\r\n")[:200]
    if head.startswith("<?xml") or "<opencv_storage>" in head:
        raise FileFormatError(
            f"{path}: an OpenCV FileStorage XML file; leafkit reads the YAML form (convert it: read it with "
            "cv2.FileStorage and write a .yaml)"
        )
    body = text
    if body.startswith("%YAML"):
        # OpenCV writes "%YAML:1.0", which PyYAML does not accept as a directive
        body = body.split("\n", 1)[1] if "\n" in body else ""
    try:
        # `rostopic echo` / `ros2 topic echo` end each message with "---", which opens an (empty)
        # second YAML document: keep the non-empty documents, and require one
        docs = [d for d in yaml.load_all(body, Loader=_Loader) if d is not None]  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as exc:
        raise FileFormatError(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
    except RecursionError:  # PyYAML builds nested lists recursively: "[[[[..." thousands deep
        raise FileFormatError(f"{path}: not a calibration file (YAML nested too deeply)") from None
    if len(docs) > 1:
        raise FileFormatError(
            f"{path}: holds {len(docs)} YAML documents (several echoed messages?); keep one "
            "(e.g. rostopic echo -n 1, ros2 topic echo --once)"
        )
    return (docs[0] if docs else None), text


def detect_format(path: str | PathLike) -> str:
    """``"opencv"``, ``"ros"``, ``"ros-msg"`` or ``"leafkit"`` for a camera file; raises FileFormatError."""
    p = Path(path)
    data, text = _load_yaml(p)
    return _detect(p, data, text)


def _detect(path: Path, data: Any, text: str) -> str:
    if not isinstance(data, dict):
        raise FileFormatError(f"{path}: expected a YAML mapping of calibration fields, found {type(data).__name__}")
    fmt = data.get("format")
    if isinstance(fmt, str) and fmt.startswith("leafkit-camera"):
        return "leafkit"
    if text.startswith("%YAML:") or "opencv-matrix" in text:
        return "opencv"
    if "camera_matrix" in data:
        return "ros"
    if any(k in data for k in ("K", "k")) and any(k in data for k in ("D", "d", "distortion_model")):
        return "ros-msg"
    raise FileFormatError(
        f"{path}: not a camera calibration file (expected the field 'camera_matrix' as OpenCV or ROS write it, "
        f"or K/D of a CameraInfo message); found fields {sorted(map(str, data))}"
    )


def _number(path: Path, field: str, v: Any) -> float:
    if isinstance(v, bool) or v is None:
        raise FileFormatError(f"{path}: field '{field}': expected a number, found {v!r}")
    try:
        x = float(v)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer past a float's range
        raise FileFormatError(f"{path}: field '{field}': expected a number, found {v!r}") from None
    if not math.isfinite(x):
        raise FileFormatError(f"{path}: field '{field}': expected a finite number, found {v!r}")
    return x


def _int(path: Path, data: Mapping, field: str, default: Any = ...) -> int:
    if field not in data:
        if default is not ...:
            return default
        raise FileFormatError(f"{path}: field '{field}' is missing")
    v = data[field]
    x = _number(path, field, v)
    if x != int(x) or x <= 0:
        raise FileFormatError(f"{path}: field '{field}': expected a positive integer, found {v!r}")
    return int(x)


def _matrix(path: Path, data: Mapping, field: str, shapes: list[tuple[int, int]] | None = None) -> np.ndarray:
    """A {rows, cols, data} matrix (OpenCV or ROS), a flat list or nested lists."""
    if field not in data:
        raise FileFormatError(f"{path}: field '{field}' is missing")
    node = data[field]
    flat_list = False
    if isinstance(node, Mapping):
        for key in ("rows", "cols", "data"):
            if key not in node:
                raise FileFormatError(f"{path}: field '{field}': matrix has no '{key}'")
        rows = _number(path, f"{field}.rows", node["rows"])
        cols = _number(path, f"{field}.cols", node["cols"])
        if rows != int(rows) or cols != int(cols) or rows < 0 or cols < 0:
            raise FileFormatError(f"{path}: field '{field}': rows and cols must be non-negative integers")
        if rows * cols > _MAX_MATRIX_VALUES:
            # a calibration matrix has a handful of values; keep the message one readable line
            raise FileFormatError(
                f"{path}: field '{field}': rows x cols = {rows:g} x {cols:g} is far too large for a calibration matrix"
            )
        rows, cols = int(rows), int(cols)
        values = node["data"]
        if not isinstance(values, list):
            raise FileFormatError(f"{path}: field '{field}.data': expected a list of numbers, found {values!r}")
        if len(values) != rows * cols:
            raise FileFormatError(
                f"{path}: field '{field}': rows x cols = {rows} x {cols} needs {rows * cols} values, found {len(values)}"
            )
        nums = [_number(path, f"{field}.data[{i}]", v) for i, v in enumerate(values)]
        arr = np.array(nums, dtype=float).reshape(rows, cols)
    elif isinstance(node, list):
        flat = node
        if node and all(isinstance(r, list) for r in node):
            widths = {len(r) for r in node}
            if len(widths) != 1:
                raise FileFormatError(f"{path}: field '{field}': rows of different lengths")
            flat = [v for r in node for v in r]
            shape = (len(node), widths.pop())
        else:
            shape = (1, len(node))
            flat_list = True  # e.g. CameraInfo's K: 9 values, row-major
        nums = [_number(path, f"{field}[{i}]", v) for i, v in enumerate(flat)]
        arr = np.array(nums, dtype=float).reshape(shape)
    else:
        raise FileFormatError(f"{path}: field '{field}': expected a matrix, found {node!r}")
    if shapes is not None:
        for shp in shapes:
            if arr.shape == shp or (shp[0] * shp[1] == arr.size and (flat_list or (1 in arr.shape and 1 in shp))):
                return arr.reshape(shp)
        want = " or ".join(f"{r}x{c}" for r, c in shapes)
        raise FileFormatError(f"{path}: field '{field}': expected a {want} matrix, found {arr.shape[0]}x{arr.shape[1]}")
    return arr


def _dist_vector(path: Path, field: str, d: np.ndarray) -> np.ndarray:
    d = np.ravel(d)
    if d.size in (12, 14) and np.all(d[8:] == 0):
        d = d[:8]  # thin-prism / tilt terms present but zero
    if d.size not in (0, 4, 5, 8):
        raise FileFormatError(
            f"{path}: field '{field}': expected 0, 4, 5 or 8 coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]), "
            f"found {d.size}"
        )
    return d


#: A camera file's focal lengths, in units of the image's larger side: beyond this range the file is in
#: another unit (a focal length in millimetres, 1.93) or of another image size, not a camera.
FOCAL_RANGE_OF_SIZE = (0.05, 100.0)


def _camera(path: Path, K: np.ndarray, dist: np.ndarray, size: tuple[int, int], name: str,
            where: str = "") -> CameraModel:
    try:
        cam = CameraModel(K, dist, size, name=name)
    except InvalidParameter as exc:
        raise FileFormatError(f"{path}: {where}{exc}") from None
    # values no real camera has: fusion would then find no point in any box and blame the depth
    side = max(cam.width, cam.height)
    lo, hi = FOCAL_RANGE_OF_SIZE
    for nm, f in (("fx", cam.fx), ("fy", cam.fy)):
        if not lo * side <= f <= hi * side:
            raise FileFormatError(f"{path}: {where}{nm} = {f:g} px for a {cam.width}x{cam.height} image: a focal "
                                  f"length in pixels lies within {lo:g}..{hi:g} x the image's larger side "
                                  "(millimetres? another image size?)")
    if not (0 <= cam.cx <= cam.width and 0 <= cam.cy <= cam.height):
        raise FileFormatError(f"{path}: {where}principal point ({cam.cx:g}, {cam.cy:g}) lies outside the "
                              f"{cam.width}x{cam.height} image (another image size? cx, cy swapped?)")
    if abs(cam.skew) > 0.1 * cam.fx:
        raise FileFormatError(f"{path}: {where}skew {cam.skew:g} px is over a tenth of fx ({cam.fx:g}); the "
                              "camera_matrix is [[fx, skew, cx], [0, fy, cy], [0, 0, 1]], skew about 0")
    return cam


def read_camera(
    path: str | PathLike,
    fill: Mapping[str, float] | None = None,
    size: tuple[int, int] | None = None,
) -> CameraModel:
    """Read a :class:`CameraModel` from an OpenCV, ROS or leafkit calibration YAML.

    Parameters
    ----------
    path : the file.
    fill : values for distortion coefficients a leafkit file marks unknown (``null``),
        e.g. ``{"k1": 0.0, "k2": 0.0, "p1": 0.0}`` for the thesis's truncated D1.
    size : (width, height), required when the file leaves the image size unknown;
        otherwise it must agree with the file.

    Raises
    ------
    DataNotFound : no such file.
    FileFormatError : malformed content (the message names the file and the field),
        or unknown values that ``fill`` / ``size`` do not supply.
    """
    p = Path(path)
    data, text = _load_yaml(p)
    fmt = _detect(p, data, text)
    if fmt == "leafkit":
        return _read_leafkit(p, data, fill or {}, size)
    if fill:
        raise InvalidParameter(f"fill is only for leafkit files with unknown values; {p} is a complete {fmt} file")
    if fmt == "opencv":
        K = _matrix(p, data, "camera_matrix", [(3, 3)])
        _require_dist(p, data, "distortion_coefficients")
        dist = _dist_vector(p, "distortion_coefficients", _matrix(p, data, "distortion_coefficients"))
        file_size = (_int(p, data, "image_width"), _int(p, data, "image_height"))
        name = str(data.get("camera_name", data.get("name", "")) or "")
    elif fmt == "ros":
        K = _matrix(p, data, "camera_matrix", [(3, 3)])
        model = data.get("distortion_model", "plumb_bob")
        _require_dist(p, data, "distortion_coefficients")
        dist = _ros_dist(p, model, _matrix(p, data, "distortion_coefficients"))
        file_size = (_int(p, data, "image_width"), _int(p, data, "image_height"))
        name = str(data.get("camera_name", "") or "")
    else:  # ros-msg
        kk = "K" if "K" in data else "k"
        dk = "D" if "D" in data else "d"
        K = _matrix(p, data, kk, [(3, 3)])
        _require_dist(p, data, dk)
        dist = _ros_dist(p, data.get("distortion_model", "plumb_bob"), _matrix(p, data, dk))
        file_size = (_int(p, data, "width"), _int(p, data, "height"))
        header = data.get("header")
        name = str(header.get("frame_id", "")) if isinstance(header, Mapping) else ""
    if size is not None and tuple(size) != file_size:
        raise InvalidParameter(f"size={tuple(size)} disagrees with {p}, which says {file_size}")
    return _camera(p, K, dist, file_size, name)


def _require_dist(path: Path, data: Mapping, key: str, where: str = "") -> None:
    """A camera's distortion must be written out: a missing or misspelled key would otherwise read as
    no distortion at all (fusion then moves leaves near the image's edges by pixels)."""
    name = f"{where}{key}"
    if key not in data:
        near = [k for k in data if "dist" in str(k).lower() or str(k) in ("D", "d")]
        raise FileFormatError(f"{path}: field {name!r} is missing" + (f" (found {near[0]!r}: misspelled?)" if near else "")
                              + "; write [] or [0, 0, 0, 0, 0] for a camera without distortion")
    if data[key] is None:
        raise FileFormatError(f"{path}: field {name!r} is null (unknown); write [] or [0, 0, 0, 0, 0] for a camera "
                              "without distortion, or calibrate it (leafkit calibrate intrinsics)")


def _is_empty_list(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == 0


def _ros_dist(path: Path, model: Any, d: np.ndarray) -> np.ndarray:
    d = np.ravel(d)
    if model in ("plumb_bob", "rational_polynomial", "", None):
        return _dist_vector(path, "distortion_coefficients", d)
    raise FileFormatError(
        f"{path}: field 'distortion_model': expected 'plumb_bob' or 'rational_polynomial', found {model!r}"
    )


def _read_leafkit(path: Path, data: Mapping, fill: Mapping[str, Any], size: tuple[int, int] | None) -> CameraModel:
    K = _matrix(path, data, "camera_matrix", [(3, 3)])
    if "distortion_coefficients" not in data:
        _require_dist(path, data, "distortion_coefficients")
    dnode = data.get("distortion_coefficients", [])
    missing: list[str] = []
    if isinstance(dnode, Mapping):
        bad = set(dnode) - set(DIST_NAMES)
        if bad:
            raise FileFormatError(
                f"{path}: field 'distortion_coefficients': unknown names {sorted(bad)}, expected some of {list(DIST_NAMES)}"
            )
        known = {}
        for n in dnode:
            v = dnode[n]
            known[n] = None if v is None else _number(path, f"distortion_coefficients.{n}", v)
        names = [n for n in DIST_NAMES if n in known]
        if names != list(DIST_NAMES[: len(names)]):
            raise FileFormatError(
                f"{path}: field 'distortion_coefficients': expected the leading coefficients of "
                f"{list(DIST_NAMES)}, found {names}"
            )
        values, missing = _fill_dist(known, fill)
        dist = _dist_vector(path, "distortion_coefficients", np.array(values))
    elif isinstance(dnode, list):
        dist = _dist_vector(path, "distortion_coefficients", _matrix(path, data, "distortion_coefficients"))
    else:
        raise FileFormatError(f"{path}: field 'distortion_coefficients': expected a list or mapping, found {dnode!r}")
    w, h = data.get("image_width"), data.get("image_height")
    if w is None or h is None:
        if size is None:
            missing += [f for f, v in (("image_width", w), ("image_height", h)) if v is None]
        else:
            w, h = size
    else:
        file_size = (_int(path, data, "image_width"), _int(path, data, "image_height"))
        if size is not None and tuple(size) != file_size:
            raise InvalidParameter(f"size={tuple(size)} disagrees with {path}, which says {file_size}")
        w, h = file_size
    if missing:
        hint = ", ".join(f"'{m}': ..." for m in missing if m in DIST_NAMES)
        parts = []
        if hint:
            parts.append(f"fill={{{hint}}}")
        if any(m.startswith("image_") for m in missing):
            parts.append("size=(width, height)")
        note = data.get("note")
        raise FileFormatError(
            f"{path}: {', '.join(missing)} unknown (null in the file"
            + (f": {str(note).strip()}" if note else "")
            + f"); supply them with {' and '.join(parts)} to use this camera"
        )
    return _camera(path, K, dist, (int(w), int(h)), str(data.get("name", "") or ""))


# ---------------------------------------------------------------------- writing
def write_camera(
    path: str | PathLike,
    camera: CameraModel,
    format: str = "opencv",
    comment: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``camera`` as OpenCV FileStorage YAML (``"opencv"``) or ROS camera_info YAML (``"ros"``).

    ``comment`` becomes YAML comment lines at the top; ``extra`` adds fields
    (numbers, strings, or arrays written as matrices; e.g. ``avg_reprojection_error``).
    The file is written atomically.
    """
    if not isinstance(camera, CameraModel):
        raise InvalidParameter(f"camera must be a CameraModel, got {type(camera).__name__}")
    p = Path(path)
    if format == "opencv":
        _write_opencv(p, camera, comment, extra or {})
    elif format == "ros":
        _write_ros(p, camera, comment, extra or {})
    else:
        raise InvalidParameter(f"format must be 'opencv' or 'ros', got {format!r}")
    return p


def _fs_write(fs, key: str, value: Any) -> None:
    if isinstance(value, bool):
        fs.write(key, int(value))
    elif isinstance(value, int | np.integer):
        fs.write(key, int(value))
    elif isinstance(value, float | np.floating):
        fs.write(key, float(value))
    elif isinstance(value, str):
        fs.write(key, value)
    else:
        arr = np.asarray(value, dtype=float)
        fs.write(key, arr.reshape(-1, 1) if arr.ndim == 1 else arr)


def _write_opencv(path: Path, cam: CameraModel, comment: str | None, extra: Mapping[str, Any]) -> None:
    import cv2

    from leafkit.fsutil import atomic_path

    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        try:
            if comment:
                for line in comment.strip().splitlines():
                    fs.writeComment(line.strip())
            if cam.name:
                fs.write("camera_name", cam.name)
            fs.write("image_width", cam.width)
            fs.write("image_height", cam.height)
            fs.write("camera_matrix", np.ascontiguousarray(cam.K, dtype=np.float64))
            # OpenCV's calibration sample writes the distortion as an N x 1 matrix
            # (no distortion is written as five zeros, which every reader understands)
            dist = cam.dist if cam.dist.size else np.zeros(5)
            fs.write("distortion_coefficients", np.ascontiguousarray(dist.reshape(-1, 1), dtype=np.float64))
            for k, v in extra.items():
                _fs_write(fs, k, v)
        finally:
            fs.release()


def _flow(values: np.ndarray) -> str:
    return "[" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "]"


def _yaml_scalar(value: Any) -> str:
    """``value`` (a text, number or list) as one line of YAML: as PyYAML would write it (lists in flow
    style), JSON (valid YAML, double-quoted with escapes) where that takes several lines (a long name is
    folded at 80 columns, a newline breaks it)."""
    import json

    import yaml

    lines = [ln for ln in yaml.safe_dump(value, default_flow_style=True, width=math.inf).splitlines() if ln != "..."]
    return lines[0] if len(lines) == 1 else json.dumps(value)


def _write_ros(path: Path, cam: CameraModel, comment: str | None, extra: Mapping[str, Any]) -> None:
    from leafkit.fsutil import atomic_write

    d = cam.dist
    if d.size <= 5:
        model = "plumb_bob"
        dd = np.zeros(5)
        dd[: d.size] = d
    else:
        model = "rational_polynomial"
        dd = d
    P = np.hstack([cam.K, np.zeros((3, 1))])
    lines = []
    if comment:
        lines += [f"# {ln.strip()}" for ln in comment.strip().splitlines()]
    lines += [
        f"image_width: {cam.width}",
        f"image_height: {cam.height}",
        f"camera_name: {_yaml_scalar(cam.name or 'camera')}",
        "camera_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_flow(cam.K)}",
        f"distortion_model: {model}",
        "distortion_coefficients:",
        "  rows: 1",
        f"  cols: {dd.size}",
        f"  data: {_flow(dd)}",
        "rectification_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_flow(np.eye(3))}",
        "projection_matrix:",
        "  rows: 3",
        "  cols: 4",
        f"  data: {_flow(P)}",
    ]
    for k, v in extra.items():
        # a block mapping entry like the fields above ("key: value", lists in flow style on one line)
        v = v.tolist() if isinstance(v, np.ndarray | np.generic) else v
        lines.append(f"{_yaml_scalar(str(k))}: {_yaml_scalar(v)}")
    with atomic_write(path) as fh:
        fh.write("\n".join(lines) + "\n")


# ---------------------------------------------------------------------- transforms and rigs
def read_transform(path: str | PathLike, field: str = "T_depth_to_color") -> np.ndarray:
    """Read a (4, 4) rigid transform stored as ``field`` (OpenCV matrix, ``{rows, cols, data}`` or nested list)."""
    p = Path(path)
    data, _ = _load_yaml(p)
    if not isinstance(data, Mapping):
        raise FileFormatError(f"{p}: expected a YAML mapping with the field '{field}', found {type(data).__name__}")
    T = _matrix(p, data, field, [(4, 4)])
    if not is_rigid(T, atol=1e-5):
        raise FileFormatError(
            f"{p}: field '{field}': not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)"
        )
    if field == "T_depth_to_color":  # a rig's extrinsic (other transforms may span metres)
        _check_baseline(p, field, T)
    return T


def write_transform(
    path: str | PathLike,
    T: Any,
    name: str = "T_depth_to_color",
    comment: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a (4, 4) transform as an OpenCV FileStorage YAML matrix called ``name``."""
    import cv2

    from leafkit.fsutil import atomic_path

    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise InvalidParameter(f"T must have shape (4, 4), got {T.shape}")
    p = Path(path)
    with atomic_path(p) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        try:
            if comment:
                for line in comment.strip().splitlines():
                    fs.writeComment(line.strip())
            fs.write(name, np.ascontiguousarray(T))
            for k, v in (extra or {}).items():
                _fs_write(fs, k, v)
        finally:
            fs.release()
    return p


_RIG_FORMAT = "leafkit-rig/1"


def _check_baseline(p: Path, field: str, T: np.ndarray) -> None:
    dist = float(np.linalg.norm(T[:3, 3]))
    if dist > MAX_RIG_BASELINE_M:
        raise FileFormatError(
            f"{p}: field '{field}': the translation {np.round(T[:3, 3], 6).tolist()} puts the cameras {dist:g} m "
            f"apart (more than {MAX_RIG_BASELINE_M:g} m); the translation is in metres (millimetres / 1000?)"
        )


def write_rig(path: str | PathLike, rig: CameraRig, comment: str | None = None) -> Path:
    """Write a :class:`CameraRig` as one plain YAML file (format ``leafkit-rig/1``)."""
    import yaml

    from leafkit.fsutil import atomic_write

    doc = {
        "format": _RIG_FORMAT,
        "color": rig.color.to_dict(),
        "depth": rig.depth.to_dict(),
        "T_depth_to_color": np.asarray(rig.T_depth_to_color).tolist(),
        "T_depth_to_color_meaning": "p_color = R @ p_depth + t (metres)",
    }
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    head = "".join(f"# {ln}\n" for ln in (comment or "").strip().splitlines())
    with atomic_write(path) as fh:
        fh.write(head + text)
    return Path(path)


def read_rig(path: str | PathLike) -> CameraRig:
    """Read a rig YAML written by :func:`write_rig`."""
    p = Path(path)
    data, _ = _load_yaml(p)
    if not isinstance(data, Mapping) or data.get("format") != _RIG_FORMAT:
        found = data.get("format") if isinstance(data, Mapping) else type(data).__name__
        hint = ""
        if isinstance(data, Mapping) and "camera_matrix" in data:  # one camera's file, not a rig
            hint = ("; this is one camera's calibration: a rig holds the colour and the depth camera and "
                    "T_depth_to_color (leafkit calibrate rig --color CAM.yaml --depth CAM.yaml --T T.yaml --out RIG.yaml)")
        elif isinstance(data, Mapping) and any(str(k).startswith("T_") for k in data):
            hint = "; this is a transform file, not a rig (leafkit calibrate rig builds one)"
        raise FileFormatError(f"{p}: field 'format': expected {_RIG_FORMAT!r}, found {found!r}{hint}")
    cams = {}
    for key in ("color", "depth"):
        node = data.get(key)
        if not isinstance(node, Mapping):
            raise FileFormatError(f"{p}: field '{key}' is missing or not a mapping")
        for field_ in ("camera_matrix", "image_width", "image_height"):
            if field_ not in node:
                raise FileFormatError(f"{p}: field '{key}.{field_}' is missing")
        K = _matrix(p, node, "camera_matrix", [(3, 3)])
        _require_dist(p, node, "distortion_coefficients", where=f"{key}.")
        dist = _dist_vector(
            p,
            f"{key}.distortion_coefficients",
            # [] is no distortion; 0, false or '' are not a list of coefficients (a typing error, not "none")
            _matrix(p, node, "distortion_coefficients") if not _is_empty_list(node["distortion_coefficients"])
            else np.zeros(0),
        )
        size = (_int(p, node, "image_width"), _int(p, node, "image_height"))
        cams[key] = _camera(p, K, dist, size, str(node.get("name", "") or ""), where=f"{key} camera: ")
    T = _matrix(p, data, "T_depth_to_color", [(4, 4)])
    if not is_rigid(T, atol=1e-5):
        raise FileFormatError(
            f"{p}: field 'T_depth_to_color': not a rigid transform (rotation not orthonormal with det +1, "
            "or last row not 0 0 0 1)"
        )
    _check_baseline(p, "T_depth_to_color", T)
    return CameraRig(cams["color"], cams["depth"], T)
