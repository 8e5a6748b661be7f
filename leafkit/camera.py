"""Pinhole camera with OpenCV's distortion model, and rigid 4x4 transforms (thesis 4.2, Eq. 4.1-4.8).

Frames follow OpenCV/RealSense: x right, y down, z forward, metres.  A pixel
``(u, v)`` has its centre at integer coordinates; ``u`` is the column, ``v`` the row.

The projection of a camera-frame point ``(x1, y1, z1)`` is, as in the thesis::

    x2 = x1 / z1,  y2 = y1 / z1,  r^2 = x2^2 + y2^2                         (4.5)
    x3 = x2 (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
         + 2 p1 x2 y2 + p2 (r^2 + 2 x2^2)                                     (4.6)
    y3 = y2 (...same radial factor...) + 2 p2 x2 y2 + p1 (r^2 + 2 y2^2)       (4.7)
    (u, v, 1) = K (x3, y3, 1),  K = [[alpha, beta, cu], [0, gamma, cv], [0, 0, 1]]   (4.8)

which is exactly OpenCV's model (``cv2.projectPoints``) with the distortion
vector in OpenCV's order ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``.  One
difference: OpenCV ignores the skew ``beta = K[0, 1]``; here it is applied as
Eq. 4.8 writes it.  Everything is vectorized numpy over leading dimensions
(OpenCV's functions take flat point lists only and need float32/float64
reshapes, which is why the formula is written out here; the tests check it
against ``cv2.projectPoints`` and ``cv2.undistortPoints``).

Example::

    >>> from leafkit.camera import CameraRig
    >>> cam = CameraRig.thesis_d435i().color
    >>> uv = cam.project([[0.0, 0.0, 1.0]])    # the principal point
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from os import PathLike
from typing import Any

import numpy as np

from leafkit.errors import InvalidParameter, is_real

__all__ = [
    "CameraModel",
    "CameraRig",
    "rig_of",
    "transform_points",
    "invert_transform",
    "make_transform",
    "rotation_about",
    "is_rigid",
    "check_rig",
    "DIST_LENGTHS",
    "DIST_NAMES",
]

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
DIST_LENGTHS = (0, 4, 5, 8)

# Iterations of the inverse distortion.  OpenCV's cv2.undistortPoints uses 5
# fixed-point steps by default, which leaves errors of ~1e-3 px at the corners
# of a strongly distorted lens (D2 has k1 = -0.43); we run the same fixed-point
# scheme and then polish with Newton steps so that unproject(project(X)) == X.
_FIXED_POINT_ITERS = 5
_NEWTON_ITERS = 20
_NEWTON_TOL = 1e-13


def _as_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be a numeric array, got {value!r}") from None
    if shape is not None and arr.shape != shape:
        raise InvalidParameter(f"{name} must have shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidParameter(f"{name} must contain only finite numbers, got {arr.tolist()}")
    return arr


def _points(name: str, value: Any, last: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(
            f"{name} must be a numeric array of shape (..., {last}), got {type(value).__name__}"
        ) from None
    if arr.ndim == 0 or arr.shape[-1] != last:
        raise InvalidParameter(f"{name} must have shape (..., {last}), got shape {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera with OpenCV distortion.

    Parameters
    ----------
    K : (3, 3) array
        Intrinsic matrix ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    dist : (0,), (4,), (5,) or (8,) array
        Distortion ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` in OpenCV's order; empty = none.
    size : (width, height)
        Image size in pixels.
    name : str, optional
        A label kept in files and reprs (e.g. ``"D435i colour (thesis P2/D2)"``).

    The arrays are stored read-only; the object is immutable and hashable by identity.
    """

    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    size: tuple[int, int] = (640, 480)
    name: str = ""

    def __post_init__(self) -> None:
        K = _as_array("K", self.K, (3, 3))
        if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-12) or abs(K[1, 0]) > 1e-9:
            raise InvalidParameter(f"K must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InvalidParameter(f"K focal lengths fx, fy must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
        dist = np.ravel(_as_array("dist", [] if self.dist is None else self.dist))
        if dist.size not in DIST_LENGTHS:
            raise InvalidParameter(
                f"dist must have 0, 4, 5 or 8 coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]), got {dist.size}"
            )
        try:
            w, h = (int(s) for s in self.size)
            ok = (w, h) == tuple(float(s) for s in self.size)
        except (TypeError, ValueError):
            raise InvalidParameter(f"size must be (width, height) in pixels, got {self.size!r}") from None
        if not ok or w <= 0 or h <= 0:
            raise InvalidParameter(f"size must be two positive integers (width, height), got {self.size!r}")
        K.setflags(write=False)
        dist.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "size", (w, h))
        object.__setattr__(self, "_cache", {})

    # ------------------------------------------------------------------ properties
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def skew(self) -> float:
        return float(self.K[0, 1])

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    @property
    def dist8(self) -> np.ndarray:
        """The distortion padded with zeros to the 8 coefficients (k1, k2, p1, p2, k3, k4, k5, k6)."""
        out = np.zeros(8)
        out[: self.dist.size] = self.dist
        return out

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def __repr__(self) -> str:
        d = ", ".join(f"{v:.6g}" for v in self.dist)
        label = f"{self.name!r}, " if self.name else ""
        return (
            f"CameraModel({label}fx={self.fx:.6g}, fy={self.fy:.6g}, cx={self.cx:.6g}, cy={self.cy:.6g}, "
            f"skew={self.skew:.3g}, dist=[{d}], size={self.size})"
        )

    def allclose(self, other: CameraModel, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        """Same K, distortion (zero-padded) and size."""
        return (
            self.size == other.size
            and np.allclose(self.K, other.K, rtol=rtol, atol=atol)
            and np.allclose(self.dist8, other.dist8, rtol=rtol, atol=atol)
        )

    def replace(self, **changes: Any) -> CameraModel:
        """A copy with some of K, dist, size, name changed."""
        kw = {"K": self.K, "dist": self.dist, "size": self.size, "name": self.name}
        kw.update(changes)
        return CameraModel(**kw)

    def scaled(self, size: tuple[int, int]) -> CameraModel:
        """The same camera delivering images resized to ``size`` (distortion unchanged)."""
        try:
            w, h = size
            ok = all(is_real(v) and v > 0 and float(v) == int(v) for v in (w, h))
        except (TypeError, ValueError, OverflowError):  # not a pair of numbers
            ok = False
        if not ok:
            raise InvalidParameter(f"size must be (width, height) in whole pixels > 0, got {size!r}")
        w, h = int(w), int(h)
        sx, sy = w / self.width, h / self.height
        S = np.diag([sx, sy, 1.0])
        K = S @ self.K
        # pixel centres: u' + 0.5 = sx (u + 0.5)
        K[0, 2] += 0.5 * (sx - 1.0)
        K[1, 2] += 0.5 * (sy - 1.0)
        return self.replace(K=K, size=(w, h))

    # ------------------------------------------------------------------ distortion
    def distort(self, xy: Any) -> np.ndarray:
        """Apply the lens distortion (Eq. 4.6-4.7) to normalized coordinates.

        ``xy`` (..., 2) ideal normalized coordinates ``(x/z, y/z)`` -> (..., 2) distorted ones.
        """
        xy = _points("xy", xy, 2)
        if not self.has_distortion:
            return xy.copy()
        return _distort(xy, self.dist8)

    def undistort(self, xy_distorted: Any) -> np.ndarray:
        """Invert :meth:`distort`: (..., 2) distorted normalized -> (..., 2) ideal normalized.

        Uses OpenCV's fixed-point iteration (as ``cv2.undistortPoints``) followed
        by Newton steps until the step is below 1e-13; points where the
        iteration does not converge (outside the lens's valid field) become NaN.
        """
        xy_d = _points("xy_distorted", xy_distorted, 2)
        if not self.has_distortion:
            return xy_d.copy()
        return _undistort(xy_d, self.dist8)

    # ------------------------------------------------------------------ projection
    def pixels_to_normalized(self, pixels: Any) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) distorted normalized coordinates (inverse of Eq. 4.8)."""
        uv = _points("pixels", pixels, 2)
        y = (uv[..., 1] - self.cy) / self.fy
        x = (uv[..., 0] - self.cx - self.skew * y) / self.fx
        return np.stack([x, y], axis=-1)

    def normalized_to_pixels(self, xy: Any) -> np.ndarray:
        """(..., 2) distorted normalized coordinates -> (..., 2) pixels (Eq. 4.8)."""
        xy = _points("xy", xy, 2)
        u = self.fx * xy[..., 0] + self.skew * xy[..., 1] + self.cx
        v = self.fy * xy[..., 1] + self.cy
        return np.stack([u, v], axis=-1)

    def project(self, points: Any, return_valid: bool = False):
        """Project camera-frame points to pixels (Eq. 4.5-4.8).

        Parameters
        ----------
        points : (..., 3) array, metres, in this camera's frame.
        return_valid : bool
            Also return a (...) bool mask: z > 0 and the pixel inside the image
            (``-0.5 <= u < width - 0.5`` and likewise for v, i.e. ``round(u)``
            is a valid column).

        Returns
        -------
        (..., 2) pixels; rows with z <= 0 (or non-finite input) are NaN.
        """
        P = _points("points", points, 3)
        z = P[..., 2]
        front = (z > 0) & np.isfinite(P).all(axis=-1)  # a point at infinite depth has no pixel (x/inf is 0)
        # non-finite input (a missing return, inf) becomes NaN here without RuntimeWarnings
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            xy = P[..., :2] / np.where(front, z, np.nan)[..., None]
            r2 = xy[..., 0] ** 2 + xy[..., 1] ** 2
            if self.has_distortion:
                xy = _distort(xy, self.dist8)
            uv = self.normalized_to_pixels(xy)
        if not return_valid:
            return uv
        with np.errstate(invalid="ignore"):
            # beyond the radius where the lens polynomial turns back, a far-off-axis point would be
            # folded into the image by the model (a real lens never shows it there)
            in_field = r2 < self.max_valid_r2
        return uv, self.in_image(uv) & front & in_field

    @property
    def max_valid_r2(self) -> float:
        """Largest ``r^2 = (x/z)^2 + (y/z)^2`` up to which the radial distortion is monotonic.

        Past it the distortion polynomial folds back and :meth:`project` would map
        points from outside the field of view into the image; ``project(...,
        return_valid=True)`` marks them invalid.  ``inf`` when the model never folds
        (within r = 10, i.e. 84 deg off-axis).
        """
        cache = self._cache  # type: ignore[attr-defined]
        if "max_r2" not in cache:
            if not self.has_distortion:
                cache["max_r2"] = math.inf
            else:
                k1, k2, _, _, k3, k4, k5, k6 = self.dist8
                r = np.linspace(0.0, 10.0, 20001)
                r2 = r * r
                with np.errstate(all="ignore"):
                    g = r * (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
                    bad = ~(np.diff(g) > 0) | ~np.isfinite(g[1:])
                cache["max_r2"] = float(r2[int(np.argmax(bad))]) if bad.any() else math.inf
        return cache["max_r2"]

    def in_image(self, pixels: Any) -> np.ndarray:
        """(..., 2) pixels -> (...) bool: inside the image (NaN -> False)."""
        uv = _points("pixels", pixels, 2)
        with np.errstate(invalid="ignore"):
            return (
                (uv[..., 0] >= -0.5)
                & (uv[..., 0] < self.width - 0.5)
                & (uv[..., 1] >= -0.5)
                & (uv[..., 1] < self.height - 0.5)
            )

    def rays(self, pixels: Any) -> np.ndarray:
        """(..., 2) pixels -> (..., 3) viewing rays ``(x, y, 1)`` (unit depth, not unit length)."""
        xy = self.pixels_to_normalized(pixels)
        if self.has_distortion:
            xy = _undistort(xy, self.dist8)
        return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)

    def unproject(self, pixels: Any, depth: Any) -> np.ndarray:
        """Pixels and depth -> camera-frame points; the inverse of :meth:`project`.

        ``pixels`` (..., 2); ``depth`` (...) or a scalar: the z coordinate in
        metres (as a depth camera reports it, not the range along the ray).
        Returns (..., 3).
        """
        rays = self.rays(pixels)
        try:
            d = np.asarray(depth, dtype=float)
        except (TypeError, ValueError):
            raise InvalidParameter(f"depth must be numbers (metres), got {type(depth).__name__}") from None
        try:
            out = rays * d[..., None]
        except ValueError:
            raise InvalidParameter(
                f"depth must be a scalar or have shape {rays.shape[:-1]} (one per pixel), got shape {d.shape}"
            ) from None
        # a NaN pixel (a missing detection) gives no point at all, not (nan, nan, depth)
        return np.where(np.isfinite(rays).all(axis=-1, keepdims=True), out, np.nan)

    # ------------------------------------------------------------------ depth images
    def pixel_grid(self, stride: int = 1) -> np.ndarray:
        """(H', W', 2) integer pixel coordinates (u, v) of every ``stride``-th pixel."""
        stride = _stride(stride)
        v, u = np.mgrid[0 : self.height : stride, 0 : self.width : stride]
        return np.stack([u, v], axis=-1)

    def _ray_grid(self, stride: int) -> np.ndarray:
        cache = self._cache  # type: ignore[attr-defined]
        if stride not in cache:
            rays = self.rays(self.pixel_grid(stride).astype(float))
            rays.setflags(write=False)
            cache[stride] = rays
        return cache[stride]

    def depth_to_points(self, depth_m: Any, stride: int = 1, return_pixels: bool = False):
        """A depth image in metres -> the point cloud in this camera's frame.

        Parameters
        ----------
        depth_m : (H, W) array, z depth in metres; 0 or NaN means no measurement.
            H, W must be this camera's height and width.
        stride : int
            Use every ``stride``-th row and column.
        return_pixels : bool
            Also return the (N, 2) integer pixel coordinates (u, v) of each point.

        Returns
        -------
        (N, 3) float points (missing pixels dropped), and optionally (N, 2) int pixels.
        """
        stride = _stride(stride)
        raw = np.asarray(depth_m)
        if np.issubdtype(raw.dtype, np.integer) or raw.dtype == bool:
            # a uint16 depth image is millimetres: read as metres it would put every point 1000x too far
            raise InvalidParameter(f"depth_m must be float metres, got a {raw.dtype} image (millimetres? "
                                   "divide by 1000, or use leafkit.fusion.points.depth_in_metres)")
        if raw.dtype.kind not in "f":  # text, objects, complex: not a depth image
            raise InvalidParameter(f"depth_m must be an image of float metres, got dtype {raw.dtype}")
        depth = raw.astype(float)
        if depth.shape != (self.height, self.width):
            raise InvalidParameter(
                f"depth_m must be an image of shape (height, width) = {(self.height, self.width)} "
                f"for this camera, got shape {depth.shape}"
            )
        d = depth[::stride, ::stride]
        rays = self._ray_grid(stride)
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(d) & (d > 0) & np.isfinite(rays[..., 0])
        pts = rays[keep] * d[keep][:, None]
        if not return_pixels:
            return pts
        return pts, self.pixel_grid(stride)[keep]

    def points_to_depth(self, points: Any) -> np.ndarray:
        """Render camera-frame points into an (H, W) z-buffer depth image (0 = empty), nearest wins."""
        P = _points("points", points, 3).reshape(-1, 3)
        uv, ok = self.project(P, return_valid=True)
        depth = np.zeros((self.height, self.width))
        if not np.any(ok):
            return depth
        uv = np.rint(uv[ok]).astype(int)
        z = P[ok, 2]
        order = np.argsort(-z)  # far first, near overwrites
        depth[uv[order, 1], uv[order, 0]] = z[order]
        return depth

    # ------------------------------------------------------------------ files
    @classmethod
    def from_file(cls, path: str | PathLike, **kwargs: Any) -> CameraModel:
        """Read an OpenCV FileStorage YAML, a ROS camera_info YAML or a leafkit calibration file.

        See :func:`leafkit.calib_io.read_camera` (``fill=`` supplies values a file marks unknown).
        """
        from leafkit import calib_io

        return calib_io.read_camera(path, **kwargs)

    def to_file(self, path: str | PathLike, format: str = "opencv", **kwargs: Any) -> None:
        """Write as OpenCV FileStorage YAML (``format="opencv"``) or ROS camera_info YAML (``"ros"``)."""
        from leafkit import calib_io

        calib_io.write_camera(path, self, format=format, **kwargs)

    def to_dict(self) -> dict:
        """Plain-data form (JSON/YAML friendly)."""
        return {
            "name": self.name,
            "image_width": self.width,
            "image_height": self.height,
            "camera_matrix": self.K.tolist(),
            "distortion_coefficients": self.dist.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        try:
            return cls(
                K=d["camera_matrix"],
                dist=d.get("distortion_coefficients", []),
                size=(d["image_width"], d["image_height"]),
                name=d.get("name", ""),
            )
        except KeyError as exc:
            raise InvalidParameter(f"camera dict is missing the key {exc.args[0]!r}") from None


def _stride(stride: Any) -> int:
    if isinstance(stride, bool) or not isinstance(stride, int | np.integer) or stride < 1:
        raise InvalidParameter(f"stride must be a positive integer, got {stride!r}")
    return int(stride)


def _distort(xy: np.ndarray, d: np.ndarray) -> np.ndarray:
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x = xy[..., 0]
    y = xy[..., 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _distort_jacobian(x: np.ndarray, y: np.ndarray, d: np.ndarray):
    """Partial derivatives of the distorted (xd, yd) by (x, y)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    num = 1 + k1 * r2 + k2 * r4 + k3 * r6
    den = 1 + k4 * r2 + k5 * r4 + k6 * r6
    dnum = k1 + 2 * k2 * r2 + 3 * k3 * r4  # d num / d r2
    dden = k4 + 2 * k5 * r2 + 3 * k6 * r4
    radial = num / den
    dradial = (dnum * den - num * dden) / (den * den)  # d radial / d r2
    # d r2/dx = 2x, d r2/dy = 2y
    dxd_dx = radial + x * dradial * 2 * x + 2 * p1 * y + p2 * (2 * x + 4 * x)
    dxd_dy = x * dradial * 2 * y + 2 * p1 * x + p2 * 2 * y
    dyd_dx = y * dradial * 2 * x + p1 * 2 * x + 2 * p2 * y
    dyd_dy = radial + y * dradial * 2 * y + p1 * (2 * y + 4 * y) + 2 * p2 * x
    return dxd_dx, dxd_dy, dyd_dx, dyd_dy


def _undistort(xy_d: np.ndarray, d: np.ndarray) -> np.ndarray:
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    shape = xy_d.shape
    x0 = xy_d[..., 0].ravel()
    y0 = xy_d[..., 1].ravel()
    x = x0.copy()
    y = y0.copy()
    with np.errstate(all="ignore"):
        # OpenCV's scheme (cvUndistortPointsInternal): x = (x0 - delta) / radial
        for _ in range(_FIXED_POINT_ITERS):
            r2 = x * x + y * y
            icdist = (1 + ((k6 * r2 + k5) * r2 + k4) * r2) / (1 + ((k3 * r2 + k2) * r2 + k1) * r2)
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            xn = (x0 - dx) * icdist
            yn = (y0 - dy) * icdist
            good = np.isfinite(xn) & np.isfinite(yn) & (icdist > 0)
            x = np.where(good, xn, x)
            y = np.where(good, yn, y)
        # Newton polish on F(x, y) = distort(x, y) - (x0, y0), on the points not yet converged
        active = np.flatnonzero(np.isfinite(x0) & np.isfinite(y0))
        for _ in range(_NEWTON_ITERS):
            if active.size == 0:
                break
            xa, ya = x[active], y[active]
            f = _distort(np.stack([xa, ya], axis=-1), d)
            ex = f[:, 0] - x0[active]
            ey = f[:, 1] - y0[active]
            a, b, c, e = _distort_jacobian(xa, ya, d)
            det = a * e - b * c
            sx = (e * ex - b * ey) / det
            sy = (a * ey - c * ex) / det
            x[active] = xa - sx
            y[active] = ya - sy
            step = np.maximum(np.abs(sx), np.abs(sy))
            active = active[~(step < _NEWTON_TOL)]  # NaN steps stay active until the end, then fail
        f = _distort(np.stack([x, y], axis=-1), d)
        resid = np.hypot(f[:, 0] - x0, f[:, 1] - y0)
        bad = ~(resid < 1e-9)
    out = np.stack([x, y], axis=-1)
    if np.any(bad):
        out[bad] = np.nan
    return out.reshape(shape)


# ---------------------------------------------------------------------- rigid transforms
def is_rigid(T: Any, atol: float = 1e-6) -> bool:
    """True if ``T`` is a (4, 4) rigid transform: orthonormal rotation with det +1, last row (0, 0, 0, 1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(
        np.allclose(T[3], [0, 0, 0, 1], atol=1e-12)
        and np.allclose(R @ R.T, np.eye(3), atol=atol)
        and np.linalg.det(R) > 0
    )


def _check_T(T: Any, name: str = "T") -> np.ndarray:
    T = _as_array(name, T, (4, 4))
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-12):
        raise InvalidParameter(f"{name} must be a 4x4 rigid transform with last row [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def transform_points(T: Any, points: Any) -> np.ndarray:
    """Apply the (4, 4) rigid transform ``T`` to (..., 3) points: ``R @ p + t``."""
    T = _check_T(T)
    P = _points("points", points, 3)
    return P @ T[:3, :3].T + T[:3, 3]


def invert_transform(T: Any) -> np.ndarray:
    """The inverse of a rigid (4, 4) transform, ``[[R^T, -R^T t], [0, 1]]``."""
    T = _check_T(T)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def make_transform(R: Any = None, t: Any = None, check: bool = True) -> np.ndarray:
    """Build the (4, 4) transform ``[[R, t], [0, 1]]`` from a (3, 3) rotation and a (3,) translation (metres).

    With ``check`` the rotation must be orthonormal with det +1 (to 1e-6).
    """
    R = np.eye(3) if R is None else _as_array("R", R, (3, 3))
    t = np.zeros(3) if t is None else np.ravel(_as_array("t", t))
    if t.shape != (3,):
        raise InvalidParameter(f"t must have 3 elements, got {t.size}")
    if check:
        err = float(np.abs(R @ R.T - np.eye(3)).max())
        if err > 1e-6 or np.linalg.det(R) <= 0:
            raise InvalidParameter(
                f"R must be a rotation (orthonormal, det +1); |R R^T - I| = {err:.3g}, det = {np.linalg.det(R):.6g}"
            )
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rotation_about(axis: Any, angle_deg: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_deg`` degrees (right-handed) about ``axis``: "x", "y", "z" or a 3-vector."""
    if isinstance(axis, str):
        try:
            a = {"x": [1.0, 0, 0], "y": [0, 1.0, 0], "z": [0, 0, 1.0]}[axis.lower()]
        except KeyError:
            raise InvalidParameter(f"axis must be 'x', 'y', 'z' or a 3-vector, got {axis!r}") from None
        a = np.array(a)
    else:
        a = np.ravel(_as_array("axis", axis))
        n = np.linalg.norm(a) if a.size == 3 else 0.0
        if n == 0:
            raise InvalidParameter(f"axis must be a non-zero 3-vector, got {axis!r}")
        a = a / n
    try:
        th = math.radians(float(angle_deg))
    except (TypeError, ValueError, OverflowError):
        th = math.nan
    if not math.isfinite(th):
        raise InvalidParameter(f"angle_deg must be a finite number, got {angle_deg!r:.40}")
    # Rodrigues' formula (scipy's Rotation does the same; kept dependency-free here)
    Kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * (Kx @ Kx)


def rotation_angle_deg(R1: Any, R2: Any | None = None) -> float:
    """Angle in degrees of the rotation ``R1`` (or of ``R1 R2^T`` when R2 is given)."""
    def rotation(name, M):  # finite (_as_array): min() below would read NaN as 0 deg
        a = _as_array(name, M)
        if a.shape not in ((3, 3), (4, 4), (3, 4)):
            raise InvalidParameter(f"{name} must be a finite 3x3 rotation (or 4x4 transform), got shape {a.shape}")
        return a[:3, :3]

    R = rotation("R1", R1)
    if R2 is not None:
        R = R @ rotation("R2", R2).T
    c = (np.trace(R) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


# ---------------------------------------------------------------------- rig
#: Largest distance (m) between a rig's colour and depth cameras; a farther translation is taken to be
#: in millimetres (a D435i's 15 mm baseline written as 15).
MAX_RIG_BASELINE_M = 1.0


@dataclass(frozen=True, eq=False)
class CameraRig:
    """A colour camera and a depth camera with the rigid transform between them.

    ``T_depth_to_color`` (4, 4) maps points in the depth camera's frame to the
    colour camera's frame: ``p_color = R p_depth + t``.  This is how we read the
    thesis's ``T_depth^cam`` ("the extrinsic matrix between depth camera
    coordinates and camera coordinates"), and it matches librealsense's
    depth-to-colour extrinsic, whose translation is about +15 mm along x.
    """

    color: CameraModel
    depth: CameraModel
    T_depth_to_color: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        for nm in ("color", "depth"):
            if not isinstance(getattr(self, nm), CameraModel):
                raise InvalidParameter(f"CameraRig.{nm} must be a CameraModel, got {type(getattr(self, nm)).__name__}")
        T = _check_T(self.T_depth_to_color, "T_depth_to_color")
        if not is_rigid(T, atol=1e-5):
            raise InvalidParameter("T_depth_to_color must be a rigid transform (orthonormal rotation, det +1)")
        dist = float(np.linalg.norm(T[:3, 3]))
        if dist > MAX_RIG_BASELINE_M:  # a D435i's 15 mm baseline written as 15: every depth point misplaced
            raise InvalidParameter(
                f"T_depth_to_color's translation {np.round(T[:3, 3], 6).tolist()} puts the cameras {dist:g} m apart "
                f"(more than {MAX_RIG_BASELINE_M:g} m); the translation is in metres (millimetres / 1000?)"
            )
        T.setflags(write=False)
        object.__setattr__(self, "T_depth_to_color", T)

    @property
    def T_color_to_depth(self) -> np.ndarray:
        return invert_transform(self.T_depth_to_color)

    def depth_points_in_color(self, depth_m: Any, stride: int = 1, return_pixels: bool = False):
        """Depth image (depth camera's H, W) -> (N, 3) points in the colour camera's frame.

        With ``return_pixels`` also returns the (N, 2) depth-image pixels they came from.
        """
        out = self.depth.depth_to_points(depth_m, stride=stride, return_pixels=return_pixels)
        if return_pixels:
            pts, px = out
            return transform_points(self.T_depth_to_color, pts), px
        return transform_points(self.T_depth_to_color, out)

    def project_depth_to_color(self, depth_m: Any, stride: int = 1):
        """Depth image -> (points in colour frame (N, 3), colour pixels (N, 2), in-image mask (N,))."""
        pts = self.depth_points_in_color(depth_m, stride=stride)
        uv, ok = self.color.project(pts, return_valid=True)
        return pts, uv, ok

    @classmethod
    def thesis_d435i(cls) -> CameraRig:
        """The thesis's RealSense D435i: colour P2/D2 at 640x480, T_depth^cam (4.2.1, 4.2.2).

        The depth intrinsics are not in the thesis; we use a typical D435i depth
        stream at 640x480 (fx = fy = 385.0, cx = 320.0, cy = 240.0, no distortion),
        an engineering choice.  The thesis prints T_depth^cam with one sign lost
        (its rotation is not orthonormal); see
        :data:`leafkit.calib_io.THESIS_T_DEPTH_TO_COLOR` for the correction.
        """
        from leafkit import calib_io

        return cls(
            color=calib_io.thesis_p2_d2(),
            depth=calib_io.assumed_d435i_depth(),
            T_depth_to_color=calib_io.THESIS_T_DEPTH_TO_COLOR,
        )

    @classmethod
    def from_file(cls, path: str | PathLike) -> CameraRig:
        """Read a rig YAML written by :meth:`to_file`."""
        from leafkit import calib_io

        return calib_io.read_rig(path)

    def to_file(self, path: str | PathLike) -> None:
        """Write the rig as one YAML file (both cameras and the extrinsic)."""
        from leafkit import calib_io

        calib_io.write_rig(path, self)

    @classmethod
    def from_files(cls, color: str | PathLike, depth: str | PathLike, extrinsic: str | PathLike) -> CameraRig:
        """Build a rig from two camera files and an extrinsic file (OpenCV FileStorage ``T_depth_to_color``)."""
        from leafkit import calib_io

        return cls(
            color=calib_io.read_camera(color),
            depth=calib_io.read_camera(depth),
            T_depth_to_color=calib_io.read_transform(extrinsic),
        )

    def to_files(self, color: str | PathLike, depth: str | PathLike, extrinsic: str | PathLike) -> None:
        """Write the two cameras (OpenCV FileStorage YAML) and the extrinsic."""
        from leafkit import calib_io

        calib_io.write_camera(color, self.color)
        calib_io.write_camera(depth, self.depth)
        calib_io.write_transform(extrinsic, self.T_depth_to_color, name="T_depth_to_color")


def check_rig(rig: Any, name: str = "rig") -> CameraRig:
    """``rig`` if it is a :class:`CameraRig` (a colour and a depth camera), else InvalidParameter."""
    if not isinstance(rig, CameraRig):
        raise InvalidParameter(f"{name} must be a leafkit.camera.CameraRig (colour and depth camera), "
                               f"got {type(rig).__name__}")
    return rig


_RIG_FILES: dict[str, CameraRig] = {}


def rig_of(spec: Any = None) -> CameraRig:
    """A CameraRig from ``spec``: a CameraRig as it is, a rig file (read once per process and
    path), or None for the thesis's D435i."""
    if isinstance(spec, CameraRig):
        return spec
    key = "" if spec is None else str(spec)
    rig = _RIG_FILES.get(key)
    if rig is None:
        rig = _RIG_FILES[key] = CameraRig.from_file(key) if key else CameraRig.thesis_d435i()
    return rig


def check_frame_sizes(rig: CameraRig, rgb: Any = None, depth: Any = None, where: str = "frame",
                      rig_name: str = "the rig") -> None:
    """InvalidParameter unless the colour image ``rgb`` and the ``depth`` image (either may be None)
    have the sizes of ``rig``'s colour and depth cameras.

    Boxes are colour-image pixels projected with the rig's colour camera: an image of another size
    (another stream mode, a resized image) would put every box in the wrong place without an error.
    """
    for what, img, cam in (("colour", rgb, rig.color), ("depth", depth, rig.depth)):
        if img is None:
            continue
        h, w = np.shape(img)[:2]
        if (w, h) != cam.size:
            raise InvalidParameter(
                f"{where}: its {what} image is {w}x{h} but the {what} camera of {rig_name} is "
                f"{cam.width}x{cam.height}; give the rig of the camera mode that recorded it (--rig YAML)")
