"""Chessboard calibration: detection, Zhang's intrinsics, synthetic boards, LiDAR-camera extrinsics (thesis 4.2).

* :class:`Chessboard` -- the board model (inner corners as OpenCV counts them).
* :func:`detect_chessboard` -- ``cv2.findChessboardCorners`` + ``cv2.cornerSubPix``.
* :func:`calibrate_intrinsics` -- Zhang's method (Eq. 4.9) through
  ``cv2.calibrateCameraExtended``: the camera model, per-view reprojection
  errors, the overall RMS, and the views that were rejected with the reason.
* :func:`render_chessboard` -- the image a camera with distortion would see of
  a board at a known pose, so that calibration can be checked against truth.
* :func:`calibrate_extrinsic` -- the rigid transform from a 3-D sensor (the
  VLP-16 of the thesis, see :mod:`leafkit.lidar`) to the camera, from board
  planes seen by both: rotation from the plane normals, translation from the
  plane distances, then a joint point-to-plane refinement
  (``scipy.optimize.least_squares``).

The thesis used Autoware's camera-LiDAR toolkit, where an operator circles the
board in the point cloud by hand; here the board's points per view are an
input (:func:`leafkit.lidar.select_board_points` does the circling from a rough
centre), and the rest is automatic.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from leafkit.camera import CameraModel, make_transform, transform_points
from leafkit.errors import CalibrationError, DataNotFound, FileFormatError, InvalidParameter, is_real, number

__all__ = [
    "Chessboard",
    "BoardDetection",
    "IntrinsicResult",
    "ExtrinsicResult",
    "detect_chessboard",
    "detect_chessboards",
    "calibrate_intrinsics",
    "render_chessboard",
    "random_board_poses",
    "board_pose",
    "board_plane",
    "fit_plane",
    "calibrate_extrinsic",
    "check_views_not_parallel",
    "normal_spread_deg",
    "distortion_displacement",
    "parse_board",
    "MAX_INNER_CORNERS",
    "SQUARE_RANGE_M",
]

#: Most inner corners along either side of a board.  Real calibration boards have
#: a few dozen at most; far larger counts are typing errors, and OpenCV cannot even
#: take a count beyond an int (``--board 99999999999x6`` failed inside cv2).
MAX_INNER_CORNERS = 100
#: Accepted square sizes in metres: 10 micrometres (microscope targets) to 1 m (the
#: largest printed or painted boards).  Outside this range the value is almost certainly
#: in the wrong unit (10 for 10 cm gave a transform 248 m off), and far outside it the pose
#: computations lose all precision (a 1e300 m square gives NaN rotations).
SQUARE_RANGE_M = (1e-5, 1.0)
#: A view of the extrinsic calibration whose point-to-plane RMS is this many times the median
#: of the views, and over OUTLIER_VIEW_MIN_M, is named in a warning (a wrong image/cloud pairing).
OUTLIER_VIEW_FACTOR = 3.0
OUTLIER_VIEW_MIN_M = 0.02
#: Fewest pixels per square an image needs to hold the board at all; below this no
#: corner can be resolved, and OpenCV's adaptive threshold asserts on images whose
#: smaller side is under 15 px.
_MIN_SQUARE_PX = 3
_MIN_IMAGE_SIDE_PX = 15


# ---------------------------------------------------------------------- board model
@dataclass(frozen=True)
class Chessboard:
    """A chessboard with ``cols x rows`` inner corners (OpenCV's pattern size) and ``square`` metres.

    The board frame has its origin at the first inner corner, x along the
    columns, y along the rows, z into the board (right-handed), so that the
    board's corners are ``(i * square, j * square, 0)``.  ``margin`` is the white
    border around the outer squares, in squares (OpenCV's detector needs one).
    """

    cols: int = 9
    rows: int = 6
    square: float = 0.025
    margin: float = 1.0

    def __post_init__(self) -> None:
        for nm in ("cols", "rows"):
            v = getattr(self, nm)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 2 <= v <= MAX_INNER_CORNERS:
                raise InvalidParameter(
                    f"Chessboard {nm} (inner corners) must be an integer from 2 to {MAX_INNER_CORNERS}, got {v!r}"
                )
        if not (is_real(self.square) and math.isfinite(self.square) and self.square > 0):
            raise InvalidParameter(f"Chessboard square must be a positive size in metres, got {self.square!r}")
        lo, hi = SQUARE_RANGE_M
        if not lo <= self.square <= hi:
            raise InvalidParameter(
                f"Chessboard square must be between {lo:g} and {hi:g} metres, got {self.square!r} (metres, not mm or cm?)"
            )
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise InvalidParameter(f"Chessboard margin must be >= 0 squares, got {self.margin!r}")

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) as ``cv2.findChessboardCorners`` wants it."""
        return (int(self.cols), int(self.rows))

    @property
    def n_corners(self) -> int:
        return int(self.cols * self.rows)

    def object_points(self) -> np.ndarray:
        """(cols*rows, 3) corner coordinates in the board frame (metres), in OpenCV's order."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.column_stack([i.ravel() * self.square, j.ravel() * self.square, np.zeros(self.n_corners)])

    def extent(self, with_margin: bool = True) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the printed board in its own frame (metres)."""
        m = (1.0 + (self.margin if with_margin else 0.0)) * self.square
        return (-m, (self.cols - 1) * self.square + m, -m, (self.rows - 1) * self.square + m)

    def outline(self, with_margin: bool = True) -> np.ndarray:
        """(4, 3) board rectangle corners in the board frame."""
        x0, x1, y0, y1 = self.extent(with_margin)
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=float)

    def center(self) -> np.ndarray:
        x0, x1, y0, y1 = self.extent()
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6): inner corners as OpenCV counts them, each from 2 to :data:`MAX_INNER_CORNERS`."""
    try:
        c, r = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise InvalidParameter(f"--board must be COLSxROWS inner corners, e.g. 9x6, got {text!r}") from None
    if c < 2 or r < 2:
        raise InvalidParameter(f"--board needs at least 2x2 inner corners, got {text!r}")
    if c > MAX_INNER_CORNERS or r > MAX_INNER_CORNERS:
        raise InvalidParameter(
            f"--board allows at most {MAX_INNER_CORNERS} inner corners per side, got {text!r} "
            "(count the inner corners, where four squares meet)"
        )
    return c, r


# ---------------------------------------------------------------------- detection
@dataclass
class BoardDetection:
    """Result of looking for the board in one image.

    ``corners`` (cols*rows, 2) sub-pixel corners in OpenCV's order, or None;
    ``reason`` says why not when the board was not found.
    """

    name: str
    corners: np.ndarray | None
    image_size: tuple[int, int] | None
    reason: str = ""

    @property
    def found(self) -> bool:
        return self.corners is not None


def _gray(image: Any, name: str) -> np.ndarray:
    """(H, W) uint8 grey from a grey or BGR(A) image: uint8, or floats in 0..1 or 0..255."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = img[..., :3]
    elif img.ndim != 2:
        raise InvalidParameter(f"image {name} must be (H, W) or (H, W, 3), got shape {img.shape}")
    if img.dtype != np.uint8:
        if img.dtype == bool or not (np.issubdtype(img.dtype, np.floating) or np.issubdtype(img.dtype, np.integer)):
            raise InvalidParameter(f"image {name} must be uint8 or float grey levels, got dtype {img.dtype}")
        f = img.astype(np.float32)
        top = float(np.nanmax(f)) if f.size else 0.0
        if top > 255.0:  # a 16-bit camera image would be clipped to white and show no board
            raise InvalidParameter(f"image {name} has values up to {top:g}: expected uint8, or floats in 0..1 "
                                   "or 0..255 (scale a 16-bit image to 8 bits first)")
        if top <= 1.0:
            f = f * 255.0
        img = np.clip(np.nan_to_num(f), 0, 255).astype(np.uint8)  # scaled before the cast, colour too
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY)
    return img


def detect_chessboard(image: Any, board: Chessboard, name: str = "image", refine: bool = True) -> BoardDetection:
    """Find ``board``'s inner corners in ``image`` and refine them to sub-pixel accuracy.

    ``image`` (H, W) grey or (H, W, 3) BGR, uint8 (floats in 0..1 or 0..255 are converted).
    The sub-pixel window is half the smallest corner spacing (at most 11 px), so
    that it never reaches a neighbouring corner.
    """
    import cv2

    gray = _gray(image, name)
    h, w = gray.shape
    small = _too_small(w, h, board)
    if small:
        return BoardDetection(name, None, (w, h), small)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    try:
        ok, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
    except cv2.error as exc:
        # one image OpenCV cannot search is a rejected view, not the end of the whole calibration
        return BoardDetection(name, None, (w, h), f"OpenCV could not search this image ({_cv2_message(exc)})")
    if not ok or corners is None:
        return BoardDetection(name, None, (w, h), f"no {board.cols}x{board.rows} chessboard found")
    corners = corners.reshape(-1, 2).astype(np.float32)
    if refine:
        grid = corners.reshape(board.rows, board.cols, 2)
        spacing = min(
            float(np.min(np.linalg.norm(np.diff(grid, axis=1), axis=2))),
            float(np.min(np.linalg.norm(np.diff(grid, axis=0), axis=2))),
        )
        win = int(max(2, min(11, math.floor(spacing / 2) - 1)))
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
        try:
            corners = cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2), (win, win), (-1, -1), crit).reshape(-1, 2)
        except cv2.error as exc:
            return BoardDetection(name, None, (w, h), f"OpenCV could not refine the corners ({_cv2_message(exc)})")
    return BoardDetection(name, corners.astype(float), (w, h))


def _too_small(w: int, h: int, board: Chessboard) -> str:
    """Why an image of ``w x h`` pixels cannot show ``board`` ("" if it can).

    Lower bounds that hold whatever the board's pose: its (cols+1) x (rows+1) squares of at
    least :data:`_MIN_SQUARE_PX` pixels must fit, so the image's smaller side must hold the
    board's shorter side and its area the board's area.
    """
    short = max(_MIN_IMAGE_SIDE_PX, _MIN_SQUARE_PX * (min(board.cols, board.rows) + 1))
    area = _MIN_SQUARE_PX**2 * (board.cols + 1) * (board.rows + 1)
    if min(w, h) < short or w * h < area:
        return (
            f"image {w}x{h} px is too small for a {board.cols}x{board.rows} board "
            f"(needs at least {short} px on its shorter side and {area} px in all)"
        )
    return ""


def _cv2_message(exc: Exception) -> str:
    """The last line of a cv2.error (the rest is OpenCV's source location)."""
    text = str(exc).strip()
    return text.splitlines()[-1].strip() if text else "OpenCV error"


@contextlib.contextmanager
def _quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's own log lines (a broken PNG's "IHDR chunk shall be first"): the file is
    reported once, as a rejected view with the reason, not also as a line of OpenCV's internals."""
    import cv2

    try:
        log = cv2.utils.logging
        level = log.getLogLevel()
        log.setLogLevel(log.LOG_LEVEL_SILENT)
    except (AttributeError, cv2.error):  # an OpenCV built without the logging module
        yield
        return
    try:
        yield
    finally:
        log.setLogLevel(level)


def _to_8bit(img: np.ndarray) -> np.ndarray:
    """A grey image of more than 8 bits (10-, 12- or 16-bit camera data in a 16-bit file) as uint8,
    stretched by its own brightest pixel.

    Cutting 16 bits to their top 8 would leave a 10-bit image (values up to 1023) with 4 grey levels
    and a 12-bit one with 16, which doubles the corner error, or hides the board altogether.
    """
    if img.dtype == np.uint8:
        return img
    f = np.nan_to_num(img.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    top = float(f.max()) if f.size else 0.0
    if top > 0:
        f = f * (255.0 / top)
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


def _read_image(path: Path) -> np.ndarray:
    """(H, W) uint8 grey image from a file; more than 8 bits per pixel are stretched (:func:`_to_8bit`)."""
    import cv2

    if not path.exists():
        raise DataNotFound(f"image {path} does not exist")
    with _quiet_opencv():
        # the sensor's own pixel grid: a phone's EXIF orientation would rotate some views by 90 deg,
        # giving views of two sizes (or, calibrated apart, a camera with fx/fy and cx/cy swapped)
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise FileFormatError(f"image {path}: not an image OpenCV can read")
    return _to_8bit(img)


def detect_chessboards(
    images: Iterable[Any], board: Chessboard, names: Sequence[str] | None = None, progress: bool = True
) -> list[BoardDetection]:
    """:func:`detect_chessboard` over many images (arrays or file paths), with a progress bar."""
    from leafkit.progress import tqdm

    images = list(images)
    if names is None:
        names = [str(im) if isinstance(im, str | PathLike) else f"view {i}" for i, im in enumerate(images)]
    out = []
    for im, nm in tqdm(list(zip(images, names, strict=True)), desc="chessboards", disable=not progress, leave=False):
        if isinstance(im, str | PathLike):
            try:
                arr = _read_image(Path(im))
            except FileFormatError as exc:
                out.append(BoardDetection(nm, None, None, str(exc)))
                continue
        else:
            arr = im
        out.append(detect_chessboard(arr, board, name=nm))
    return out


# ---------------------------------------------------------------------- intrinsics
@dataclass
class IntrinsicResult:
    """Outcome of :func:`calibrate_intrinsics`.

    Attributes
    ----------
    camera : the calibrated :class:`CameraModel`.
    rms_px : overall RMS reprojection error (pixels), as cv2.calibrateCamera reports it.
    per_view_rms_px : dict view name -> RMS reprojection error of that view (pixels).
    views_used : names of the views used.
    views_rejected : dict view name -> reason.
    poses : dict view name -> (4, 4) board-to-camera transform.
    std_intrinsics : standard deviations of (fx, fy, cx, cy, k1, k2, p1, p2, k3, ...) from OpenCV.
    warnings : why the camera matrix may be poorly determined although the RMS looks good
        (a standard deviation of fx or fy above :data:`WEAK_FOCAL_STD` of the focal length, or of
        cx or cy above :data:`WEAK_CENTER_STD` of the image's larger side); empty when it is not.
    board_angle_spread_deg : largest angle between the board planes of the views used.
    """

    camera: CameraModel
    rms_px: float
    per_view_rms_px: dict[str, float]
    views_used: list[str]
    views_rejected: dict[str, str]
    poses: dict[str, np.ndarray]
    std_intrinsics: np.ndarray = field(default_factory=lambda: np.zeros(0))
    board: Chessboard | None = None
    warnings: list[str] = field(default_factory=list)
    board_angle_spread_deg: float = float("nan")

    @property
    def std_px(self) -> dict[str, float]:
        """Standard deviations of fx, fy, cx, cy (pixels), as OpenCV estimates them from the residuals."""
        s = np.ravel(self.std_intrinsics)
        return {k: float(s[i]) if s.size > i else float("nan") for i, k in enumerate(("fx", "fy", "cx", "cy"))}

    def summary(self) -> dict:
        """JSON-ready summary (what ``leafkit calibrate intrinsics --json`` prints)."""
        c = self.camera
        return {
            "fx": c.fx,
            "fy": c.fy,
            "cx": c.cx,
            "cy": c.cy,
            "dist": c.dist.tolist(),
            "image_width": c.width,
            "image_height": c.height,
            "std_px": self.std_px,
            "rms_px": self.rms_px,
            "per_view_rms_px": self.per_view_rms_px,
            "views_used": self.views_used,
            "views_rejected": [{"view": k, "reason": v} for k, v in self.views_rejected.items()],
            "board_angle_spread_deg": self.board_angle_spread_deg,
            "warnings": list(self.warnings),
        }


def normal_spread_deg(poses: Iterable[Any]) -> float:
    """Largest angle (deg) between the board planes of (4, 4) board-to-camera poses."""
    N = np.array([np.asarray(T, float)[:3, 2] for T in poses])
    if len(N) < 2:
        return 0.0
    return float(np.degrees(np.arccos(np.clip(np.abs(N @ N.T), 0.0, 1.0).min())))


def check_views_not_parallel(poses: Iterable[Any], min_angle_deg: float = 3.0) -> float:
    """Largest angle (deg) between board planes; raises CalibrationError if all are parallel.

    Zhang's method has no unique solution when every view shows the board in
    parallel planes (e.g. all fronto-parallel), whatever the in-plane rotation:
    each view then adds the same two constraints on the intrinsics.  The poses
    come from a first calibration; for parallel boards they stay parallel even
    though the intrinsics are wrong.
    """
    spread = normal_spread_deg(list(poses))
    if spread < min_angle_deg:
        raise CalibrationError(
            f"all chessboard views are (nearly) parallel: largest angle between board planes "
            f"{spread:.2f} deg, expected at least {min_angle_deg} deg; tilt the board in different directions"
        )
    return spread


def calibrate_intrinsics(
    views: Sequence[Any],
    board: Chessboard,
    image_size: tuple[int, int] | None = None,
    names: Sequence[str] | None = None,
    rational: bool = False,
    fix_k3: bool = False,
    zero_tangent: bool = False,
    min_views: int = 3,
    max_view_rms_px: float | None = None,
    outlier_factor: float | None = 3.0,
    min_outlier_px: float = 0.5,
    min_parallel_angle_deg: float = 3.0,
    progress: bool = True,
) -> IntrinsicResult:
    """Zhang's calibration (thesis Eq. 4.9) of a camera from chessboard views.

    Parameters
    ----------
    views : images ((H, W[, 3]) arrays or paths) or :class:`BoardDetection` results.
    board : the chessboard.
    image_size : (width, height); taken from the images when omitted.
    rational : also fit k4, k5, k6 (OpenCV's CALIB_RATIONAL_MODEL, 8 coefficients).
    fix_k3, zero_tangent : OpenCV's CALIB_FIX_K3 and CALIB_ZERO_TANGENT_DIST.
    min_views : fewest usable views accepted.
    max_view_rms_px : views whose RMS exceeds this after a first pass are
        rejected (with the reason) and the calibration is run again.
    outlier_factor, min_outlier_px : also reject, the same way, views whose RMS exceeds
        ``outlier_factor`` x the median view's RMS and ``min_outlier_px`` (a wrongly
        detected or mismatched view; one such view can move the principal point by
        tens of pixels).  ``outlier_factor=None`` turns this off.
    min_parallel_angle_deg : the board planes must differ by at least this angle.

    Raises
    ------
    CalibrationError : the board is found nowhere, in too few views, or all views are parallel.
    """
    import cv2

    _check_calibration_options(min_views, max_view_rms_px, outlier_factor, min_outlier_px)
    if isinstance(views, (str, os.PathLike)):  # one path would be iterated letter by letter
        raise InvalidParameter(f"views must be a list of images or paths, got one path {str(views)!r}")
    if isinstance(views, np.ndarray) and (views.ndim == 2 or (views.ndim == 3 and views.shape[2] in (3, 4))):
        raise InvalidParameter(f"views must be a list of images, got one image of shape {views.shape}")
    if not isinstance(views, (list, tuple, np.ndarray)):
        views = list(views)  # a generator
    if not isinstance(board, Chessboard):
        raise InvalidParameter(f"board must be a leafkit.calibration.Chessboard, got {type(board).__name__}")
    min_parallel_angle_deg = number("min_parallel_angle_deg", min_parallel_angle_deg, 0.0, 90.0)
    if image_size is not None:
        try:
            w_, h_ = image_size
            image_size = (number("image_size width", w_, 1, integer=True), number("image_size height", h_, 1, integer=True))
        except (TypeError, ValueError):
            raise InvalidParameter(f"image_size must be (width, height) in pixels, got {image_size!r}") from None
    if len(views) == 0:
        raise CalibrationError("no calibration views given (expected images of the chessboard)")
    if all(isinstance(v, BoardDetection) for v in views):
        dets = list(views)
    else:
        dets = detect_chessboards(views, board, names=names, progress=progress)
    # The image size comes from the views where the board was found: a blank or tiny image
    # of another size is a rejected view, not a reason to stop.
    sizes = {d.image_size for d in dets if d.image_size is not None}
    found_sizes = {d.image_size for d in dets if d.found and d.image_size is not None}
    if image_size is None:
        if len(found_sizes) > 1:
            by_size: dict[tuple[int, int], list[str]] = {}
            for d in dets:
                if d.found and d.image_size is not None:
                    by_size.setdefault(tuple(d.image_size), []).append(d.name)
            listing = "; ".join(
                f"{w}x{h}: {len(ns)} ({', '.join(ns[:3])}{', ...' if len(ns) > 3 else ''})"
                for (w, h), ns in sorted(by_size.items(), key=lambda kv: -len(kv[1]))
            )
            raise CalibrationError(f"views have different image sizes, {listing}; calibrate each size separately")
        if not sizes:
            raise CalibrationError(
                "no readable image among the views: " + "; ".join(f"{d.name}: {d.reason}" for d in dets)
            )
        image_size = found_sizes.pop() if found_sizes else sorted(sizes)[0]
    image_size = (int(image_size[0]), int(image_size[1]))
    rejected: dict[str, str] = {}
    used: list[BoardDetection] = []
    for d in dets:
        if not d.found:
            rejected[d.name] = d.reason or "board not found"
        elif d.image_size is not None and tuple(d.image_size) != image_size:
            rejected[d.name] = f"image size {d.image_size} differs from {image_size}"
        elif d.corners.shape != (board.n_corners, 2):
            rejected[d.name] = f"expected {board.n_corners} corners, found {len(d.corners)}"
        else:
            used.append(d)
    if not used:
        raise CalibrationError(
            f"the {board.cols}x{board.rows} chessboard was not found in any of the {len(dets)} views"
            + (f" ({next(iter(rejected.values()))})" if rejected else "")
            + f"; the board size counts inner corners, where four squares meet (a board of "
            f"{board.cols + 1}x{board.rows + 1} squares has {board.cols}x{board.rows})"
        )
    if len(used) < min_views:
        raise CalibrationError(
            f"too few views with the chessboard: {len(used)} usable of {len(dets)}, need at least {min_views}"
        )
    obj = board.object_points().astype(np.float32)

    flags = 0
    if rational:
        flags |= cv2.CALIB_RATIONAL_MODEL
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    if zero_tangent:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)

    def run(ds):
        try:
            return cv2.calibrateCameraExtended(
                [obj] * len(ds),
                [d.corners.astype(np.float32).reshape(-1, 1, 2) for d in ds],
                image_size,
                None,
                None,
                flags=flags,
                criteria=crit,
            )
        except cv2.error as exc:
            msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "OpenCV error"
            raise CalibrationError(f"cv2.calibrateCamera failed on {len(ds)} views: {msg}") from None

    rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = run(used)
    per = np.ravel(per_view)
    limit = np.inf if max_view_rms_px is None else float(max_view_rms_px)
    why = f"> max_view_rms_px = {max_view_rms_px} px"
    if outlier_factor is not None and len(used) > min_views:
        auto = max(float(outlier_factor) * float(np.median(per)), min_outlier_px)
        if auto < limit:
            limit, why = auto, f"> {outlier_factor} x the median view ({np.median(per):.3f} px), an outlier"
    if np.any(per > limit):
        for d, e in zip(used, per, strict=True):
            if e > limit:
                rejected[d.name] = f"reprojection RMS {e:.3f} px {why}"
        used = [d for d, e in zip(used, per, strict=True) if e <= limit]
        if len(used) < min_views:
            raise CalibrationError(
                f"too few views left after rejecting views with reprojection RMS above {limit:.3f} px: "
                f"{len(used)}, need at least {min_views}"
            )
        rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = run(used)
    spread = check_views_not_parallel(
        [_pose(rv, tv) for rv, tv in zip(rvecs, tvecs, strict=True)], min_parallel_angle_deg
    )
    d = np.ravel(dist)
    n_coef = 8 if rational else 5
    if d.size > n_coef and np.all(d[n_coef:] == 0):
        d = d[:n_coef]
    camera = CameraModel(K, d, image_size, name="calibrated")
    warns = _weak_calibration_warnings(np.ravel(std_in), K, image_size, len(used), spread)
    poses = {det.name: _pose(rv, tv) for det, rv, tv in zip(used, rvecs, tvecs, strict=True)}
    return IntrinsicResult(
        camera=camera,
        rms_px=float(rms),
        per_view_rms_px={det.name: float(e) for det, e in zip(used, np.ravel(per_view), strict=True)},
        views_used=[det.name for det in used],
        views_rejected=rejected,
        poses=poses,
        std_intrinsics=np.ravel(std_in),
        board=board,
        warnings=warns,
        board_angle_spread_deg=spread,
    )


#: A calibration whose focal length is known to worse than this fraction (one standard deviation)...
WEAK_FOCAL_STD = 0.005
#: ... or whose principal point is known to worse than this fraction of the image's larger side is
#: reported with a warning: its reprojection RMS can still look perfect (boards tilted by only a few
#: degrees give focal lengths several per cent off at a normal RMS).
WEAK_CENTER_STD = 0.01


def _weak_calibration_warnings(
    std: np.ndarray, K: np.ndarray, image_size: tuple[int, int], n_views: int, spread_deg: float
) -> list[str]:
    """Warnings for a calibration whose camera matrix is poorly determined (OpenCV's standard deviations)."""
    if std.size < 4 or not np.all(np.isfinite(std[:4])):
        return []
    out = []
    rel = max(std[0] / K[0, 0], std[1] / K[1, 1])
    center = max(std[2], std[3])
    hint = (
        f"{n_views} views, largest angle between board planes {spread_deg:.1f} deg; take more views "
        "with the board tilted 20-45 deg in different directions"
    )
    if rel > WEAK_FOCAL_STD:
        out.append(
            f"focal length poorly determined: fx +- {std[0]:.2f} px, fy +- {std[1]:.2f} px "
            f"({100 * rel:.1f} %, one standard deviation) ({hint})"
        )
    if center > WEAK_CENTER_STD * max(image_size):
        out.append(
            f"principal point poorly determined: cx +- {std[2]:.2f} px, cy +- {std[3]:.2f} px "
            f"(one standard deviation) ({hint})"
        )
    return out


def _check_calibration_options(min_views: Any, max_view_rms_px: Any, outlier_factor: Any, min_outlier_px: Any) -> None:
    """Refuse option values that would silently change what is rejected (every comparison with NaN is False)."""
    if isinstance(min_views, bool) or not isinstance(min_views, int | np.integer) or min_views < 1:
        raise InvalidParameter(f"min_views must be an integer >= 1, got {min_views!r}")
    # (outlier_factor 0: every view above min_outlier_px is an outlier)
    for nm, v, may_be_none, strict in (
        ("max_view_rms_px", max_view_rms_px, True, True),
        ("outlier_factor", outlier_factor, True, False),
        ("min_outlier_px", min_outlier_px, False, False),
    ):
        if v is None and may_be_none:  # None turns the first two off
            continue
        number = isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
        if not number or not math.isfinite(v) or v < 0 or (strict and v == 0):
            want = f"a finite number {'>' if strict else '>='} 0" + (" or None" if may_be_none else "")
            raise InvalidParameter(f"{nm} must be {want}, got {v!r}")


def _pose(rvec: Any, tvec: Any) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, float))
    return make_transform(R, np.ravel(tvec), check=False)


def board_pose(camera: CameraModel, board: Chessboard, corners: np.ndarray) -> np.ndarray:
    """(4, 4) board-to-camera transform from detected corners (``cv2.solvePnP``, iterative refinement)."""
    import cv2

    c = np.asarray(corners, dtype=np.float64).reshape(-1, 1, 2)
    if c.shape[0] != board.n_corners:
        raise InvalidParameter(f"corners must have {board.n_corners} rows for this board, got {c.shape[0]}")
    obj = board.object_points()
    ok, rv, tv = cv2.solvePnP(obj, c, camera.K, camera.dist if camera.dist.size else None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("cv2.solvePnP found no board pose")
    rv, tv = cv2.solvePnPRefineLM(obj, c, camera.K, camera.dist if camera.dist.size else None, rv, tv)
    R, _ = cv2.Rodrigues(rv)
    return make_transform(R, np.ravel(tv), check=False)


# ---------------------------------------------------------------------- synthetic boards
def _tri(q: np.ndarray) -> np.ndarray:
    """Antiderivative of the square wave that is +1 on [2k, 2k+1) and -1 on [2k+1, 2k+2)."""
    return 1.0 - np.abs(np.mod(q, 2.0) - 1.0)


def _box_clip(x: np.ndarray, h: np.ndarray, lo: float, hi: float, antiderivative=None) -> np.ndarray:
    """Box filter (half-width h) of f restricted to [lo, hi], from f's antiderivative F.

    (F(clip(x + h)) - F(clip(x - h))) / 2h; F = identity gives the filtered indicator of [lo, hi].
    """
    F = antiderivative or (lambda q: q)
    a = np.clip(x - h, lo, hi)
    b = np.clip(x + h, lo, hi)
    return (F(b) - F(a)) / (2.0 * h)


def render_chessboard(
    camera: CameraModel,
    board: Chessboard,
    T_board_to_cam: Any,
    black: float = 25.0,
    white: float = 230.0,
    background: float = 110.0,
    noise_sigma: float = 2.0,
    rng: np.random.Generator | int | None = 0,
) -> np.ndarray:
    """The (H, W) uint8 grey image ``camera`` would take of ``board`` at pose ``T_board_to_cam``.

    Each output pixel's ray is found by undistorting the pixel (exact inverse of
    the camera's distortion) and intersected with the board plane, so the
    distortion in the image is exactly the camera model's.  Edges are
    anti-aliased with a box filter as wide as the pixel's footprint on the
    board, separable in the board's axes, so that each corner stays an exact
    saddle point of the intensity.  Gaussian noise of ``noise_sigma`` grey levels
    is added (from ``rng``).
    """
    T = np.asarray(T_board_to_cam, dtype=float)
    if T.shape != (4, 4):
        raise InvalidParameter(f"T_board_to_cam must be a (4, 4) transform, got shape {T.shape}")
    rays = camera._ray_grid(1)  # (H, W, 3), cached per camera; z = 1
    R, t = T[:3, :3], T[:3, 3]
    # into the board frame: origin o = -R^T t, direction d = R^T ray
    o = -R.T @ t
    d = rays @ R  # (R^T ray) for each ray, as row vectors
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -o[2] / d[..., 2]
        X = o[0] + s * d[..., 0]
        Y = o[1] + s * d[..., 1]
    hit = np.isfinite(s) & (s > 0)
    X = np.where(hit, X, 1e9)
    Y = np.where(hit, Y, 1e9)
    # the pixel footprint on the board (half-widths, metres), from neighbouring pixels
    gxu, gxv = np.gradient(X, axis=1), np.gradient(X, axis=0)
    gyu, gyv = np.gradient(Y, axis=1), np.gradient(Y, axis=0)
    hx = np.minimum(0.5 * (np.abs(gxu) + np.abs(gxv)), board.square * 0.45)
    hy = np.minimum(0.5 * (np.abs(gyu) + np.abs(gyv)), board.square * 0.45)
    sq = board.square
    hx = np.maximum(hx, 1e-6 * sq)
    hy = np.maximum(hy, 1e-6 * sq)
    # Exact box filter of the printed pattern, separable in the board axes, through
    # antiderivatives (so that the squares' outer edge leaves no dark seam).  Squares:
    # inner corner (i, j) at (i sq, j sq); the square [0, sq) x [0, sq) is white.
    x0, x1, y0, y1 = (v / sq for v in board.extent(with_margin=False))
    qx, qy, ux, uy = X / sq, Y / sq, hx / sq, hy / sq
    ax = _box_clip(qx, ux, x0, x1)
    ay = _box_clip(qy, uy, y0, y1)
    gx = _box_clip(qx, ux, x0, x1, _tri)
    gy = _box_clip(qy, uy, y0, y1, _tri)
    black_frac = 0.5 * (ax * ay - gx * gy)
    bx0, bx1, by0, by1 = (v / sq for v in board.extent(with_margin=True))
    on_board = _box_clip(qx, ux, bx0, bx1) * _box_clip(qy, uy, by0, by1)
    board_val = white + (black - white) * black_frac
    img = background + (board_val - background) * on_board
    img = np.where(hit, img, background)
    if noise_sigma:
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        img = img + gen.normal(0.0, noise_sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def random_board_poses(
    camera: CameraModel,
    board: Chessboard,
    n: int,
    rng: np.random.Generator | int | None = 0,
    distance: tuple[float, float] | None = None,
    max_tilt_deg: float = 50.0,
    min_tilt_deg: float = 8.0,
    fill: tuple[float, float] = (0.35, 0.75),
    border_px: float = 10.0,
    max_tries: int = 10000,
) -> list[np.ndarray]:
    """``n`` varied board-to-camera poses with the whole printed board inside the image.

    The board is tilted by ``min_tilt_deg..max_tilt_deg`` about a random in-plane
    axis and turned by up to +-25 deg in its plane.  By default its distance makes
    it fill ``fill`` of the image width.  Same ``rng`` -> same poses.
    """
    from leafkit.camera import rotation_about

    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if n < 0:
        raise InvalidParameter(f"n must be >= 0, got {n}")
    x0, x1, y0, y1 = board.extent()
    width_m = x1 - x0
    if distance is None:
        distance = (camera.fx * width_m / (fill[1] * camera.width), camera.fx * width_m / (fill[0] * camera.width))
    outline = board.outline()
    c = board.center()
    poses: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(poses) == n:
            break
        z = gen.uniform(*distance)
        phi = gen.uniform(0, 2 * np.pi)
        tilt = gen.uniform(min_tilt_deg, max_tilt_deg)
        R = rotation_about([math.cos(phi), math.sin(phi), 0.0], tilt) @ rotation_about("z", gen.uniform(-25, 25))
        # the board centre somewhere in the middle of the view
        u = gen.uniform(0.3, 0.7) * camera.width
        v = gen.uniform(0.3, 0.7) * camera.height
        ray = camera.rays(np.array([u, v]))
        t = ray * z - R @ c
        T = make_transform(R, t, check=False)
        uv, ok = camera.project(transform_points(T, outline), return_valid=True)
        if not ok.all():
            continue
        if (
            uv[:, 0].min() < border_px
            or uv[:, 1].min() < border_px
            or uv[:, 0].max() > camera.width - 1 - border_px
            or uv[:, 1].max() > camera.height - 1 - border_px
        ):
            continue
        poses.append(T)
    if len(poses) < n:
        raise CalibrationError(f"found only {len(poses)} of {n} board poses that fit in the image; use a smaller board")
    return poses


def distortion_displacement(camera: CameraModel, step: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Where a grid of ideal pixels lands after distortion (for a plot like thesis Fig. 4.2).

    Returns (ideal (N, 2), distorted (N, 2)) pixels: ``ideal`` is a regular grid of
    undistorted image positions from the first to the last pixel of each axis (spacing at most
    ``step``), so that the corners, where distortion is largest, are in it; ``distorted`` is where
    the lens puts them.
    """
    step = number("step (pixels)", step, 1, integer=True)
    u = np.linspace(0, camera.width - 1, int(np.ceil((camera.width - 1) / step)) + 1)
    v = np.linspace(0, camera.height - 1, int(np.ceil((camera.height - 1) / step)) + 1)
    grid = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)
    K_ideal = camera.replace(dist=np.zeros(0))
    rays = K_ideal.rays(grid)
    return grid, camera.project(rays)


# ---------------------------------------------------------------------- planes
def fit_plane(points: Any, robust: bool = True, threshold: float | None = None) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares plane through (N, 3) points: (unit normal n, d, inlier mask) with ``n . x = d``.

    The normal is oriented away from the origin (d >= 0), i.e. the sensor looks
    along +n at the plane.  With ``robust``, points farther than ``threshold``
    (default 3 sigma, sigma estimated as 1.4826 x the median absolute residual; at least 1 cm) from a first fit
    are dropped and the plane refitted.  Non-finite points (NaN, inf: a LiDAR's
    missing returns) are ignored; the mask has one entry per input point, False
    for them, so that ``points[mask]`` is always valid.
    """
    try:
        P_all = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter("points must be numbers, shape (N, 3)") from None
    if P_all.ndim != 2 or P_all.shape[1] != 3:
        raise InvalidParameter(f"points must have shape (N, 3), got {P_all.shape}")
    finite = np.all(np.isfinite(P_all), axis=1)
    P = P_all[finite]
    if len(P) < 3:
        raise CalibrationError(
            f"a plane needs at least 3 points, got {len(P)}"
            + (f" ({int((~finite).sum())} non-finite points ignored)" if not finite.all() else "")
        )
    mask = np.ones(len(P), bool)
    for _ in range(3 if robust else 1):
        c = P[mask].mean(0)
        _, sv, vt = np.linalg.svd(P[mask] - c, full_matrices=False)
        n = vt[2]
        if sv[1] < 1e-9:
            raise CalibrationError("the points are collinear: no plane can be fitted")
        r = (P - c) @ n
        if not robust:
            break
        thr = threshold if threshold is not None else max(0.01, 3.0 * 1.4826 * np.median(np.abs(r[mask])))
        new = np.abs(r) <= thr
        if new.sum() < 3 or np.array_equal(new, mask):
            break
        mask = new
    d = float(n @ c)
    if d < 0:
        n, d = -n, -d
    full = np.zeros(len(P_all), bool)
    full[finite] = mask
    return n, d, full


def board_plane(T_board_to_cam: Any) -> tuple[np.ndarray, float]:
    """The board plane in the camera frame from its pose: (unit normal, d) with ``n . x = d``, d >= 0."""
    T = np.asarray(T_board_to_cam, dtype=float)
    n = T[:3, 2].copy()
    d = float(n @ T[:3, 3])
    if d < 0:
        n, d = -n, -d
    return n, d


# ---------------------------------------------------------------------- extrinsics
@dataclass
class ExtrinsicResult:
    """Outcome of :func:`calibrate_extrinsic`.

    ``T_sensor_to_camera`` (4, 4) maps the 3-D sensor's points into the camera
    frame (the thesis's ``T_velo^cam``, Eq. 4.3).  ``T_initial`` is the closed-form
    estimate before refinement; residuals are point-to-plane distances in metres.
    """

    T_sensor_to_camera: np.ndarray
    T_initial: np.ndarray
    rms_m: float
    per_view_rms_m: list[float]
    n_points: int
    n_views: int
    min_normal_angle_deg: float
    #: per view, how many non-finite (NaN, inf) sensor points were dropped before fitting
    n_nonfinite_dropped: list[int] = field(default_factory=list)
    #: one-sigma uncertainty of the result along its worst axis, from the point-to-plane fit:
    #: rotation (degrees) and the sensor's position in the camera frame (metres)
    std_rotation_deg: float = float("nan")
    std_translation_m: float = float("nan")
    #: why the result may be poorly determined although its RMS looks fine (near-parallel boards,
    #: boards crossed by few scan lines)
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        from scipy.spatial.transform import Rotation

        T = self.T_sensor_to_camera
        return {
            "T_sensor_to_camera": T.tolist(),
            "rotation_rpy_deg": Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True).tolist(),
            "translation_m": T[:3, 3].tolist(),
            "rms_m": self.rms_m,
            "per_view_rms_m": self.per_view_rms_m,
            "n_points": self.n_points,
            "n_views": self.n_views,
            "n_nonfinite_dropped": self.n_nonfinite_dropped,
            "std_rotation_deg": self.std_rotation_deg,
            "std_translation_m": self.std_translation_m,
            "warnings": self.warnings,
        }


#: Smallest angle (degrees) between a view's fitted sensor plane and the sensor's line of sight to
#: the board's points.  The points of one ring of a spinning LiDAR lie on a cone through the sensor
#: and fit a "plane" tangent to that cone (through the sensor) far better than the board itself:
#: a confidently wrong normal, 60-90 deg off.  A board seen edge-on gives the same.
MIN_PLANE_GRAZING_DEG = 5.0
#: Sensor points farther than this (median, metres) are taken for another unit: a VLP-16 ranges to
#: 100 m, and a calibration board is a few metres away.
MAX_SENSOR_RANGE_M = 200.0
#: Above these one-sigma uncertainties :func:`calibrate_extrinsic` warns that the transform is poorly
#: determined (near-parallel boards, few scan lines per board) although the RMS looks normal.
WEAK_EXTRINSIC_ROTATION_STD_DEG = 0.3
WEAK_EXTRINSIC_TRANSLATION_STD_M = 0.01


def _extrinsic_std(T: np.ndarray, pts: list[np.ndarray], n_c: np.ndarray, d_c: np.ndarray) -> tuple[float, float]:
    """One-sigma (rotation deg, translation m) along the worst axis of the point-to-plane fit at ``T``.

    Linearized: a rotation ``delta`` (camera frame) and a shift ``tau`` of the sensor change the
    residual ``n . (R p + t) - d`` by ``(R p x n) . delta + n . tau``; the views are weighted equally
    as in the refinement (sandwich covariance), with the noise from the residuals.
    """
    R, t = T[:3, :3], T[:3, 3]
    rows, res, w = [], [], []
    for P, n, d in zip(pts, n_c, d_c, strict=True):
        q = P @ R.T
        rows.append(np.column_stack([np.cross(q, n), np.broadcast_to(n, q.shape)]))
        res.append((q + t) @ n - d)
        w.append(np.full(len(P), 1.0 / math.sqrt(len(P))))
    J = np.concatenate(rows)
    r = np.concatenate(res)
    w2 = np.concatenate(w) ** 2
    w2 = w2 / w2.mean()
    s2 = float(r @ r) / max(1, len(r) - 6)
    A = J.T @ (J * w2[:, None])
    B = J.T @ (J * (w2**2)[:, None])
    try:
        Ai = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return math.inf, math.inf
    C = s2 * Ai @ B @ Ai
    ev_r = np.linalg.eigvalsh((C[:3, :3] + C[:3, :3].T) / 2).max()
    ev_t = np.linalg.eigvalsh((C[3:, 3:] + C[3:, 3:].T) / 2).max()
    return math.degrees(math.sqrt(max(ev_r, 0.0))), math.sqrt(max(ev_t, 0.0))


def _kabsch(A: np.ndarray, B: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotation R minimizing sum w |R a_i - b_i|^2 (Wahba's problem, SVD solution)."""
    w = np.ones(len(A)) if w is None else w
    H = (A * w[:, None]).T @ B
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    return Vt.T @ D @ U.T


def calibrate_extrinsic(
    camera_planes: Sequence[Any],
    sensor_points: Sequence[Any],
    refine: bool = True,
    loss: str = "huber",
    f_scale: float = 0.03,
    min_views: int = 3,
    min_normal_angle_deg: float = 10.0,
    names: Sequence[str] | None = None,
) -> ExtrinsicResult:
    """The rigid transform from a 3-D sensor to the camera from board planes seen by both.

    Parameters
    ----------
    camera_planes : per view, the board pose in the camera frame -- a (4, 4)
        board-to-camera transform (e.g. from :func:`board_pose`) -- or a plane
        ``(normal (3,), d)`` with ``normal . x = d``.
    sensor_points : per view, the (N_i, 3) sensor points on the board (in the sensor frame).
        Non-finite points (NaN, inf: missing returns) are dropped and counted in
        ``n_nonfinite_dropped``; at least 10 finite points per view are needed.
    refine : run the joint point-to-plane refinement after the closed form.
    loss, f_scale : robust loss of ``scipy.optimize.least_squares`` (f_scale in metres).
    min_views : fewest views accepted (3 non-parallel planes fix a rigid transform).
    min_normal_angle_deg : the board normals must span 3-D: refused (``CalibrationError``) when
        their RMS angle out of the best-fitting plane through them is under half this angle
        (``ExtrinsicResult.min_normal_angle_deg`` is that RMS angle).
    names : per view, a name for error messages (e.g. the cloud's file); default ``view i``.

    Method: (1) a plane is fitted to each view's sensor points (robust SVD);
    (2) the rotation aligns the sensor normals with the camera normals (Kabsch);
    (3) the translation solves ``n_c . t = d_c - d_s`` in least squares;
    (4) all board points are refined jointly: minimize ``n_c,i . (R p_ij + t) - d_c,i``
    over (R, t) with ``scipy.optimize.least_squares``.

    A view whose fitted sensor plane passes within ``MIN_PLANE_GRAZING_DEG`` (5 deg) of the
    sensor's line of sight to its points is refused (``CalibrationError`` naming the view): its
    points lie on a single LiDAR ring (a cone through the sensor, which a plane fits far better
    than the board) or the board is seen edge-on.  ``std_rotation_deg`` and ``std_translation_m``
    give the linearized one-sigma uncertainty of the result; above
    ``WEAK_EXTRINSIC_ROTATION_STD_DEG`` / ``WEAK_EXTRINSIC_TRANSLATION_STD_M`` a line in
    ``warnings`` says so, since the RMS stays at the sensor's noise however weak the geometry.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    if len(camera_planes) != len(sensor_points):
        raise InvalidParameter(
            f"camera_planes and sensor_points must have one entry per view, got {len(camera_planes)} and {len(sensor_points)}"
        )
    if len(camera_planes) < min_views:
        raise CalibrationError(
            f"too few views for the extrinsic calibration: {len(camera_planes)}, need at least {min_views}"
        )
    n_c, d_c = [], []
    for i, pl in enumerate(camera_planes):
        if isinstance(pl, tuple | list) and len(pl) == 2:
            n = np.asarray(pl[0], float)
            n = n / np.linalg.norm(n)
            d = float(pl[1])
            if d < 0:
                n, d = -n, -d
        else:
            T = np.asarray(pl, float)
            if T.shape != (4, 4):
                raise InvalidParameter(f"camera_planes[{i}] must be a (4, 4) pose or (normal, d), got shape {T.shape}")
            n, d = board_plane(T)
        n_c.append(n)
        d_c.append(d)
    n_c = np.array(n_c)
    d_c = np.array(d_c)
    if names is not None and len(names) != len(sensor_points):
        raise InvalidParameter(f"names must have one entry per view, got {len(names)} for {len(sensor_points)} views")
    pts, n_s, d_s, dropped = [], [], [], []
    for i, P in enumerate(sensor_points):
        label = f"view {i}" if names is None else f"view {i} ({names[i]})"
        try:
            P = np.asarray(P, float)
        except (TypeError, ValueError):
            raise InvalidParameter(f"{label}: sensor points must be numbers, shape (N, 3)") from None
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 10:
            raise CalibrationError(
                f"{label}: expected at least 10 sensor points (N, 3) on the board, got shape {P.shape}"
            )
        finite = np.all(np.isfinite(P), axis=1)
        dropped.append(int((~finite).sum()))
        P = P[finite]
        if len(P) < 10:
            raise CalibrationError(
                f"{label}: expected at least 10 finite sensor points on the board, got {len(P)} "
                f"({dropped[-1]} NaN or infinite points dropped)"
            )
        reach = float(np.median(np.linalg.norm(P, axis=1)))
        if reach > MAX_SENSOR_RANGE_M:
            raise CalibrationError(
                f"{label}: the board's points lie {reach:.4g} from the sensor; sensor points are metres "
                f"(a VLP-16 reaches {MAX_SENSOR_RANGE_M:g} m): millimetres? divide them by 1000"
            )
        try:
            n, d, inl = fit_plane(P)
        except CalibrationError as exc:
            raise CalibrationError(f"{label}: {exc}") from None
        grazing = math.degrees(math.asin(min(1.0, d / max(float(np.linalg.norm(P[inl].mean(0))), 1e-300))))
        if grazing < MIN_PLANE_GRAZING_DEG:
            raise CalibrationError(
                f"{label}: the points fit a plane only {grazing:.1f} deg from the sensor's line of sight: they "
                "lie on one scan line (one LiDAR ring), or the board is seen edge-on; a plane needs at least "
                "two rings across the board (bring it closer, or leave this view out)"
            )
        pts.append(P[inl])
        n_s.append(n)
        d_s.append(d)
    n_s = np.array(n_s)
    d_s = np.array(d_s)
    # the normals must span 3-D, or the translation along the missing direction is free
    sv = np.linalg.svd(n_c, compute_uv=False)
    spread = float(np.degrees(np.arcsin(min(1.0, sv[2] / math.sqrt(len(n_c))))))
    # angle of the worst direction: for unit normals, sv[2]^2 / n is the mean squared sine out of the best plane
    if spread < min_normal_angle_deg * 0.5 or sv[2] < 1e-6:
        raise CalibrationError(
            f"the board planes are too similar (all nearly parallel or sharing one axis): their normals span "
            f"only {spread:.2f} deg out of a plane; tilt the board in at least three different directions"
        )
    R0 = _kabsch(n_s, n_c)
    t0, *_ = np.linalg.lstsq(n_c, d_c - d_s, rcond=None)
    T0 = make_transform(R0, t0, check=False)
    T = T0
    if refine:
        idx = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)])
        allp = np.concatenate(pts)
        # weight each view equally whatever its number of points
        wv = 1.0 / np.sqrt(np.array([len(p) for p in pts], float))[idx]
        wv = wv / wv.mean()
        nn = n_c[idx]
        dd = d_c[idx]

        def resid(x):
            R = Rotation.from_rotvec(x[:3]).as_matrix()
            q = allp @ R.T + x[3:]
            return wv * (np.einsum("ij,ij->i", nn, q) - dd)

        x0 = np.concatenate([Rotation.from_matrix(R0).as_rotvec(), t0])
        sol = least_squares(resid, x0, loss=loss, f_scale=f_scale, x_scale="jac", method="trf")
        T = make_transform(Rotation.from_rotvec(sol.x[:3]).as_matrix(), sol.x[3:], check=False)
    per_view = []
    all_r = []
    for i, P in enumerate(pts):
        q = transform_points(T, P)
        r = q @ n_c[i] - d_c[i]
        per_view.append(float(np.sqrt(np.mean(r**2))))
        all_r.append(r)
    all_r = np.concatenate(all_r)
    std_rot, std_t = _extrinsic_std(T, pts, n_c, d_c)
    warnings = []
    med = float(np.median(per_view))
    bad = [i for i, e in enumerate(per_view) if e > OUTLIER_VIEW_FACTOR * med and e > OUTLIER_VIEW_MIN_M]
    if bad:
        label = [names[i] if names is not None and i < len(names) else f"view {i}" for i in bad]
        warnings.append(
            f"{len(bad)} view(s) fit far worse than the others ({', '.join(f'{n}: {per_view[i] * 100:.1f} cm' for n, i in zip(label, bad))}; "
            f"median {med * 100:.1f} cm): an image paired with another view's cloud, or points of something "
            "else than the board in the cloud? check the pairing, or leave those views out"
        )
    if not (std_rot <= WEAK_EXTRINSIC_ROTATION_STD_DEG and std_t <= WEAK_EXTRINSIC_TRANSLATION_STD_M):
        warnings.append(
            f"the transform is poorly determined: +-{std_rot:.2f} deg and +-{std_t * 100:.1f} cm (one sigma, "
            f"worst axis) from {len(pts)} views whose board normals span {spread:.1f} deg; tilt the board "
            "more and in more directions, bring it closer (more scan lines on it), or add views"
        )
    return ExtrinsicResult(
        T_sensor_to_camera=T,
        T_initial=T0,
        rms_m=float(np.sqrt(np.mean(all_r**2))),
        per_view_rms_m=per_view,
        n_points=int(len(all_r)),
        n_views=len(pts),
        min_normal_angle_deg=spread,
        n_nonfinite_dropped=dropped,
        std_rotation_deg=std_rot,
        std_translation_m=std_t,
        warnings=warnings,
    )


def transform_error(T_est: Any, T_true: Any) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) between two rigid transforms."""
    from leafkit.camera import rotation_angle_deg

    A = np.asarray(T_est, float)
    B = np.asarray(T_true, float)
    return rotation_angle_deg(A[:3, :3], B[:3, :3]), float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def _text_layout(path: Path) -> tuple[str | None, int]:
    """(delimiter, lines to skip) of a text point file: ``,`` or ``;`` when the first data line holds
    one (else white space); comment lines (``#``) and one first row of column names (``x,y,z``) skipped."""
    skip = 0
    header = False
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            text = line.strip()
            if not text or text.startswith("#"):
                skip += 1
                continue
            delimiter = "," if "," in text else ";" if ";" in text else None
            try:
                [float(v) for v in (text.split(delimiter) if delimiter else text.split())]
            except ValueError:
                if not header:  # one header row: skipped, the layout read from the next line
                    header = True
                    skip += 1
                    continue
            return delimiter, skip
    return None, skip


def load_points(path: str | PathLike) -> np.ndarray:
    """(N, 3) points from .npy, .txt/.csv/.xyz (x y z per line) or .pcd/.ply (:func:`leafkit.io.pointclouds.read_point_cloud`).

    Text files may start with a header row of column names (``x,y,z``) and separate values by
    commas, semicolons or white space, whatever their suffix.  Extra columns (intensity, ring...) are ignored.  Rows with NaN or inf are kept
    (:func:`calibrate_extrinsic` drops and counts them).  Raises
    :class:`~leafkit.errors.DataNotFound` for a missing file and
    :class:`~leafkit.errors.FileFormatError` naming the file for anything that is
    not a table of numbers: strings, complex or object arrays, an ``.npz`` archive,
    an empty or unparsable file.
    """
    p = Path(path)
    if not p.exists():
        raise DataNotFound(f"point file {p} does not exist")
    if p.is_dir():
        raise FileFormatError(f"point file {p} is a folder, expected a file of points")
    suffix = p.suffix.lower()
    try:
        if suffix == ".npy":
            # mapped first: a header that declares more rows than the file holds is a ValueError here,
            # not an allocation of what it declares (a MemoryError)
            arr = np.load(p, mmap_mode="r")
            if not isinstance(arr, np.ndarray):  # np.load opens an .npz archive whatever the name
                raise FileFormatError(f"point file {p}: expected one .npy array, found an .npz archive")
            arr = np.array(arr)
        elif suffix in (".txt", ".csv", ".xyz"):
            import warnings

            with warnings.catch_warnings():
                # an empty file is reported below, in the one error line, not as a UserWarning too
                warnings.simplefilter("ignore", UserWarning)
                delimiter, skip = _text_layout(p)
                arr = np.loadtxt(p, delimiter=delimiter, skiprows=skip, ndmin=2)
        elif suffix in (".pcd", ".ply"):
            from leafkit.io.pointclouds import read_point_cloud

            # every PCD/PLY layout other tools write (open3d's own readers misread several)
            arr = read_point_cloud(p).points
        else:
            raise FileFormatError(f"point file {p}: expected .npy, .txt, .csv, .xyz, .pcd or .ply, found {suffix!r}")
    except (ValueError, OSError, EOFError) as exc:
        # EOFError: an empty .npy; ValueError: pickled or malformed data, text that is not numbers
        raise FileFormatError(f"point file {p}: cannot read points ({exc or type(exc).__name__})") from None
    if arr.dtype.kind not in "iuf":
        # strings, complex, booleans or records: np.asarray(..., float) would fail or silently drop parts
        raise FileFormatError(f"point file {p}: expected numbers (x y z), found dtype {arr.dtype}")
    if arr.size == 0:
        raise FileFormatError(f"point file {p}: holds no points")
    arr = np.asarray(arr, dtype=float)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise FileFormatError(f"point file {p}: expected N rows of x y z, found shape {arr.shape}")
    return arr[:, :3]
