"""Depth points inside detection boxes (thesis 4.3, figures 4.7-4.8).

Each depth pixel with a measurement becomes a point in the depth camera's frame
(``depth_to_points``), is moved to the colour camera's frame with
T_depth^cam and projected into the colour image with P2/D2 (distortion
included, :meth:`leafkit.camera.CameraModel.project`).  A box keeps the points
whose colour pixel lies inside it and whose depth is at most ``max_depth``: the
D435i's far points are sparse and noisy, and the thesis drops them before
DBSCAN.  Points farther off the colour camera's axis than the radius where its
distortion polynomial folds back (:attr:`~leafkit.camera.CameraModel.max_valid_r2`)
are dropped as :meth:`~leafkit.camera.CameraModel.project` marks them invalid: the
model would fold them into the image, where the lens never shows them (a depth
camera wider than the colour camera sees such points).

Box convention: xyxy pixel edges, ``x2`` = last column + 1, so a point belongs
to the box when ``x1 - 0.5 <= u < x2 - 0.5`` (and likewise in v), u being the
projected pixel-centre coordinate.

Speed: a full 640x480 frame has up to 307k points and the distortion model is
the costly part, so every point is first projected with the pinhole model only;
exact (distorted) projection is done for the points whose pinhole pixel lies
within a margin of a box, the margin being the largest distortion shift over
the image (computed once per camera).  :func:`select_points` does all of it in
one compiled pass over the depth image (numba; no library fuses unprojection,
transform and box selection without materialising every point of the frame),
about 1.8 ms for a frame with three boxes against 6 ms for the numpy steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from leafkit.camera import check_rig
from leafkit.errors import InvalidParameter, is_real, number


@dataclass
class BoxPoints:
    """The depth points of one box.

    Attributes
    ----------
    box : (4,) float, xyxy colour pixels.
    index : (N,) int64, flat depth-image index of each point, in raster order.
    points : (N, 3) float, colour-camera frame (m).
    uv : (N, 2) float, colour-image pixel of each point.
    region : (v0, v1, u0, u1), the depth-image rows/columns that hold the points.
    mask : (v1 - v0, u1 - u0) bool, the points' pixels within ``region``.
    """

    box: np.ndarray
    index: np.ndarray
    points: np.ndarray
    uv: np.ndarray
    region: tuple[int, int, int, int]
    mask: np.ndarray

    @property
    def n(self) -> int:
        return int(self.index.size)


MAX_PLAUSIBLE_DEPTH_M = 50.0  # median depth above which an image is taken to be in the wrong unit
MIN_PLAUSIBLE_DEPTH_M = 0.02  # median depth below which it is too (a depth camera sees nothing at 2 cm)


def depth_in_metres(depth, depth_scale: float | None = None) -> np.ndarray:
    """(H, W) depth image -> float64 metres with NaN where there is no measurement.

    Integer images are millimetres (the D435i's default unit) unless
    ``depth_scale`` (metres per unit) says otherwise; float images are metres
    unless ``depth_scale`` is given.  0, negative and non-finite values are missing.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise InvalidParameter(f"depth must be an (H, W) image, got shape {d.shape}")
    if d.dtype == bool or not (np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)):
        raise InvalidParameter(f"depth must be numbers (uint16 millimetres or float metres), got dtype {d.dtype}")
    given = depth_scale is not None
    if not given:
        depth_scale = 0.001 if np.issubdtype(d.dtype, np.integer) else 1.0
    else:
        depth_scale = number("depth_scale", depth_scale, 0.0, low_open=True)
    out = d.astype(np.float64) * float(depth_scale)
    with np.errstate(invalid="ignore"):
        out[~(np.isfinite(out) & (out > 0))] = np.nan
    # the commonest unit mistake: a float image in millimetres read as metres (a depth camera
    # sees at most ~10-20 m; the median of a real depth image in metres is a few metres at most)
    sample = out[::8, ::8]  # every 64th pixel: the check costs ~0.1 ms, not the whole image's median
    if np.isfinite(sample).any():
        med = float(np.nanmedian(sample))
        if med > MAX_PLAUSIBLE_DEPTH_M:
            hint = ("pass depth_scale=0.001 for millimetres" if not given
                    else f"is depth_scale={depth_scale!r} right?")
            raise InvalidParameter(f"depth has a median of {med:g} m, more than a depth camera sees "
                                   f"({MAX_PLAUSIBLE_DEPTH_M:g} m): {hint}")
        if med < MIN_PLAUSIBLE_DEPTH_M:
            # the other way round: whole metres (1, 2, 3) stored where millimetres belong (a uint16 image,
            # a 16-bit depth PNG) come out as 1-3 mm, and every box would silently end up empty
            hint = (f"is depth_scale={depth_scale!r} right?" if given
                    else "whole metres stored as millimetres? (integer depth and 16-bit depth PNGs hold millimetres)")
            raise InvalidParameter(f"depth has a median of {med:g} m, nearer than a depth camera sees "
                                   f"({MIN_PLAUSIBLE_DEPTH_M:g} m): {hint}")
    return out


def check_boxes(boxes) -> np.ndarray:
    """(N, 4) float xyxy boxes with x1 < x2, y1 < y2, or InvalidParameter."""
    try:
        raw = np.asarray(boxes, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidParameter(f"boxes must be an (N, 4) array of xyxy pixel numbers, got {boxes!r:.80}") from None
    if raw.size == 0:
        return np.zeros((0, 4))
    if raw.ndim == 1 and raw.shape[0] == 4:
        raw = raw[None]  # one box
    if raw.ndim != 2 or raw.shape[1] != 4:
        raise InvalidParameter(f"boxes must be an (N, 4) xyxy array (or one box of 4 numbers), got shape {raw.shape}")
    b = raw
    if not np.isfinite(b).all():
        raise InvalidParameter("boxes must be finite xyxy pixel coordinates, found NaN/inf")
    bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InvalidParameter(f"boxes[{i}] = {b[i].tolist()}: expected x1 < x2 and y1 < y2 (xyxy)")
    return b


_CACHE: dict = {}


def _depth_rays(cam) -> np.ndarray:
    """(H*W, 3) viewing rays of the depth camera's pixels, cached."""
    key = ("rays", cam.K.tobytes(), cam.dist.tobytes(), tuple(cam.size))
    if key not in _CACHE:
        r = cam.rays(cam.pixel_grid(1).astype(float)).reshape(-1, 3)
        r.setflags(write=False)
        _CACHE[key] = r
    return _CACHE[key]


def _distortion_margin(cam) -> float:
    """Largest |distorted - pinhole| pixel shift over the image (plus 2 px), cached."""
    if not cam.has_distortion:
        return 1.0
    key = ("margin", cam.K.tobytes(), cam.dist.tobytes(), tuple(cam.size))
    if key not in _CACHE:
        g = cam.pixel_grid(8).reshape(-1, 2).astype(float)
        rays = cam.rays(g)
        ok = np.isfinite(rays).all(axis=1)
        pin = rays[ok, :2] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
        _CACHE[key] = float(np.max(np.linalg.norm(pin - g[ok], axis=1))) + 2.0
    return _CACHE[key]


@nb.njit(cache=True, nogil=True)
def _box_kernel(d, rays, R, t, fx, fy, skew, cx, cy, dist, has_dist, boxes, margin, max_depth, max_r2):
    """Depth image -> the points of every box in one pass (see :func:`select_points`).

    Returns (offsets, flat indices, colour-frame points, colour pixels), box b's
    points at ``offsets[b]:offsets[b + 1]``, each box's in raster order.
    """
    n = d.size
    k = boxes.shape[0]
    flat = d.ravel()
    ci = np.empty(n, np.int64)
    cp = np.empty((n, 3))
    m = 0
    for i in range(n):
        z0 = flat[i]
        if not z0 <= max_depth:  # NaN (no measurement) fails too
            continue
        X = rays[i, 0] * z0
        Y = rays[i, 1] * z0
        Z = rays[i, 2] * z0
        x = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
        y = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
        z = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
        if not z > 0:
            continue
        if not (x * x + y * y) / (z * z) < max_r2:
            # past the radius where the lens polynomial folds back (CameraModel.max_valid_r2): the model
            # would map this far off-axis point into the image, where the lens never shows it
            continue
        u = fx * x / z + skew * y / z + cx
        v = fy * y / z + cy
        for b in range(k):
            if (u >= boxes[b, 0] - 0.5 - margin and u < boxes[b, 2] - 0.5 + margin
                    and v >= boxes[b, 1] - 0.5 - margin and v < boxes[b, 3] - 0.5 + margin):
                ci[m] = i
                cp[m, 0] = x
                cp[m, 1] = y
                cp[m, 2] = z
                m += 1
                break
    # exact (distorted) pixels of the candidates: the formula of leafkit.camera._distort, written out
    # here to run inside the pass (test_points_in_boxes_equals_brute_force_projection keeps them equal)
    uv = np.empty((m, 2))
    k1, k2, p1, p2, k3, k4, k5, k6 = dist[0], dist[1], dist[2], dist[3], dist[4], dist[5], dist[6], dist[7]
    for j in range(m):
        x = cp[j, 0] / cp[j, 2]
        y = cp[j, 1] / cp[j, 2]
        if has_dist:
            r2 = x * x + y * y
            r4 = r2 * r2
            r6 = r4 * r2
            radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x, y = xd, yd
        uv[j, 0] = fx * x + skew * y + cx
        uv[j, 1] = fy * y + cy
    counts = np.zeros(k + 1, np.int64)
    for b in range(k):
        x1, y1, x2, y2 = boxes[b, 0] - 0.5, boxes[b, 1] - 0.5, boxes[b, 2] - 0.5, boxes[b, 3] - 0.5
        c = 0
        for j in range(m):
            if uv[j, 0] >= x1 and uv[j, 0] < x2 and uv[j, 1] >= y1 and uv[j, 1] < y2:
                c += 1
        counts[b + 1] = counts[b] + c
    total = counts[k]
    oi = np.empty(total, np.int64)
    op = np.empty((total, 3))
    ouv = np.empty((total, 2))
    for b in range(k):
        x1, y1, x2, y2 = boxes[b, 0] - 0.5, boxes[b, 1] - 0.5, boxes[b, 2] - 0.5, boxes[b, 3] - 0.5
        q = counts[b]
        for j in range(m):
            if uv[j, 0] >= x1 and uv[j, 0] < x2 and uv[j, 1] >= y1 and uv[j, 1] < y2:
                oi[q] = ci[j]
                op[q, 0] = cp[j, 0]
                op[q, 1] = cp[j, 1]
                op[q, 2] = cp[j, 2]
                ouv[q, 0] = uv[j, 0]
                ouv[q, 1] = uv[j, 1]
                q += 1
    return counts, oi, op, ouv


def select_points(depth_m: np.ndarray, boxes: np.ndarray, rig, max_depth: float) -> list[BoxPoints]:
    """The points of each box from a depth image in metres (NaN = missing), one compiled pass.

    Same points as :func:`frame_points` followed by the pinhole pre-selection and
    the exact projection of :func:`points_in_boxes` (the module text), without
    holding every point of the frame.
    """
    H, W = rig.depth.height, rig.depth.width
    if depth_m.shape != (H, W):
        raise InvalidParameter(f"depth must have the depth camera's shape {(H, W)}, got {depth_m.shape}")
    cam = rig.color
    T = np.asarray(rig.T_depth_to_color, dtype=np.float64)
    counts, oi, op, ouv = _box_kernel(
        np.ascontiguousarray(depth_m, dtype=np.float64), _depth_rays(rig.depth), np.ascontiguousarray(T[:3, :3]),
        np.ascontiguousarray(T[:3, 3]), float(cam.fx), float(cam.fy), float(cam.skew), float(cam.cx), float(cam.cy),
        np.ascontiguousarray(cam.dist8, dtype=np.float64), bool(cam.has_distortion),
        np.ascontiguousarray(boxes, dtype=np.float64), float(_distortion_margin(cam)), float(max_depth),
        float(cam.max_valid_r2))
    out = []
    for bi, b in enumerate(boxes):
        sl = slice(counts[bi], counts[bi + 1])
        out.append(_box_points(b, oi[sl], op[sl], ouv[sl], W))
    return out


def _box_points(b, fi, pts, uv, W) -> BoxPoints:
    if fi.size:
        rows, cols = fi // W, fi % W
        region = (int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)
        mask = np.zeros((region[1] - region[0], region[3] - region[2]), bool)
        mask[rows - region[0], cols - region[2]] = True
    else:
        region = (0, 0, 0, 0)
        mask = np.zeros((0, 0), bool)
    return BoxPoints(box=np.array(b, dtype=np.float64), index=fi, points=pts, uv=uv, region=region, mask=mask)


def frame_points(depth_m: np.ndarray, rig, max_depth: float):
    """Flat indices, depth-frame points and colour-frame points of the pixels with depth <= max_depth."""
    H, W = rig.depth.height, rig.depth.width
    if depth_m.shape != (H, W):
        raise InvalidParameter(f"depth must have the depth camera's shape {(H, W)}, got {depth_m.shape}")
    flat = depth_m.ravel()
    with np.errstate(invalid="ignore"):
        idx = np.flatnonzero(flat <= max_depth)
    pts_d = _depth_rays(rig.depth)[idx] * flat[idx, None]
    T = np.asarray(rig.T_depth_to_color)
    pts_c = pts_d @ T[:3, :3].T + T[:3, 3]
    return idx, pts_d, pts_c


def points_in_boxes(depth, boxes, rig, max_depth: float = 1.0, depth_scale: float | None = None) -> list[BoxPoints]:
    """The depth points inside each box, in box order (see the module text).

    Parameters
    ----------
    depth : (H, W) depth image of the rig's depth camera (uint16 mm or float m; 0/NaN = missing).
    boxes : (N, 4) xyxy colour-image boxes.
    rig : :class:`leafkit.camera.CameraRig`.
    max_depth : float, metres; farther points are dropped.
    """
    boxes = check_boxes(boxes)
    if not is_real(max_depth) or not np.isfinite(max_depth) or max_depth <= 0:
        raise InvalidParameter(f"max_depth must be a positive distance (m), got {max_depth!r}")
    check_rig(rig)
    return select_points(depth_in_metres(depth, depth_scale), boxes, rig, max_depth)
