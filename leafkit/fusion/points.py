"""Depth points inside detection boxes (thesis 4.3, figures 4.7-4.8).

Each depth pixel with a measurement becomes a point in the depth camera's frame
(``depth_to_points``), is moved to the colour camera's frame with
T_depth^cam and projected into the colour image with P2/D2 (distortion
included, :meth:`leafkit.camera.CameraModel.project`).  A box keeps the points
whose colour pixel lies inside it and whose depth is at most ``max_depth``: the
D435i's far points are sparse and noisy, and the thesis drops them before
DBSCAN.

Box convention: xyxy pixel edges, ``x2`` = last column + 1, so a point belongs
to the box when ``x1 - 0.5 <= u < x2 - 0.5`` (and likewise in v), u being the
projected pixel-centre coordinate.

Speed: a full 640x480 frame has up to 307k points and the distortion model is
the costly part, so every point is first projected with the pinhole model only;
exact (distorted) projection is done for the points whose pinhole pixel lies
within a margin of a box, the margin being the largest distortion shift over
the image (computed once per camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from leafkit.errors import InvalidParameter


@nb.njit(cache=True, nogil=True)
def _candidates(P, fx, fy, skew, cx, cy, boxes, margin):
    """Per box, the indices of points whose pinhole pixel lies within ``margin`` of it (one pass)."""
    n = P.shape[0]
    k = boxes.shape[0]
    hit = np.zeros((k, n), np.bool_)
    counts = np.zeros(k, np.int64)
    for i in range(n):
        z = P[i, 2]
        if not z > 0:
            continue
        u = fx * P[i, 0] / z + skew * P[i, 1] / z + cx
        v = fy * P[i, 1] / z + cy
        for b in range(k):
            if (u >= boxes[b, 0] - 0.5 - margin and u < boxes[b, 2] - 0.5 + margin
                    and v >= boxes[b, 1] - 0.5 - margin and v < boxes[b, 3] - 0.5 + margin):
                hit[b, i] = True
                counts[b] += 1
    return hit, counts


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


def depth_in_metres(depth, depth_scale: float | None = None) -> np.ndarray:
    """(H, W) depth image -> float64 metres with NaN where there is no measurement.

    Integer images are millimetres (the D435i's default unit) unless
    ``depth_scale`` (metres per unit) says otherwise; float images are metres
    unless ``depth_scale`` is given.  0, negative and non-finite values are missing.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise InvalidParameter(f"depth must be an (H, W) image, got shape {d.shape}")
    if depth_scale is None:
        depth_scale = 0.001 if np.issubdtype(d.dtype, np.integer) else 1.0
    elif not np.isfinite(depth_scale) or depth_scale <= 0:
        raise InvalidParameter(f"depth_scale must be a positive number (m per unit), got {depth_scale!r}")
    out = d.astype(np.float64) * float(depth_scale)
    with np.errstate(invalid="ignore"):
        out[~(np.isfinite(out) & (out > 0))] = np.nan
    return out


def check_boxes(boxes) -> np.ndarray:
    """(N, 4) float xyxy boxes with x1 < x2, y1 < y2, or InvalidParameter."""
    try:
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    except (TypeError, ValueError):
        raise InvalidParameter(f"boxes must be an (N, 4) xyxy array, got {np.shape(boxes)}") from None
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
    if not np.isfinite(max_depth) or max_depth <= 0:
        raise InvalidParameter(f"max_depth must be a positive distance (m), got {max_depth!r}")
    d = depth_in_metres(depth, depth_scale)
    idx, _, pts_c = frame_points(d, rig, max_depth)
    return _select(idx, pts_c, boxes, rig)


def _select(idx, pts_c, boxes, rig) -> list[BoxPoints]:
    cam = rig.color
    W = rig.depth.width
    m = _distortion_margin(cam)
    hit, _ = _candidates(np.ascontiguousarray(pts_c, dtype=np.float64), cam.fx, cam.fy, cam.skew, cam.cx, cam.cy,
                         np.ascontiguousarray(boxes, dtype=np.float64), m)
    out = []
    for bi, b in enumerate(boxes):
        x1, y1, x2, y2 = b
        cand = np.flatnonzero(hit[bi])
        uv = cam.project(pts_c[cand])
        with np.errstate(invalid="ignore"):
            inside = (uv[:, 0] >= x1 - 0.5) & (uv[:, 0] < x2 - 0.5) & (uv[:, 1] >= y1 - 0.5) & (uv[:, 1] < y2 - 0.5)
        sel = cand[inside]
        fi = idx[sel]
        if fi.size:
            rows, cols = fi // W, fi % W
            region = (int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)
            mask = np.zeros((region[1] - region[0], region[3] - region[2]), bool)
            mask[rows - region[0], cols - region[2]] = True
        else:
            region = (0, 0, 0, 0)
            mask = np.zeros((0, 0), bool)
        out.append(BoxPoints(box=b.copy(), index=fi, points=pts_c[sel], uv=uv[inside], region=region, mask=mask))
    return out
