"""Depth seen from the colour camera: the views of thesis figure 4.7 (b).

A RealSense records depth in the depth camera's own frame and pixel grid.  To
look at it beside the colour image (as the thesis's figure 4.7 does) every
depth pixel is turned into a point (:meth:`leafkit.camera.CameraRig.project_depth_to_color`),
projected through the colour camera's lens model, and the nearest point per
colour pixel is kept (a z-buffer).  Colour pixels that no depth pixel reaches
stay 0: the black "missed points" of figure 4.7 (b).  The depth camera has a
shorter focal length than the colour camera (385 vs 612 px), so one depth pixel
covers about 1.6 x 1.6 colour pixels: each point is written to the 2 x 2 colour
pixels around its projection, which closes that sampling gap.
"""

from __future__ import annotations

import numpy as np

from leafkit.errors import InvalidParameter, number


def aligned_depth(rig, depth_m: np.ndarray, stride: int = 1) -> np.ndarray:
    """Depth image (depth camera grid, metres, 0 = missing) -> (H, W) float32 z in the colour frame.

    ``H, W`` are the colour camera's; 0 where no depth point lands.
    """
    d = np.asarray(depth_m, dtype=float)
    if d.shape != (rig.depth.height, rig.depth.width):
        raise InvalidParameter(
            f"depth_m must have the depth camera's shape {(rig.depth.height, rig.depth.width)}, got {d.shape}"
        )
    pts, uv, ok = rig.project_depth_to_color(d, stride=stride)
    W, H = rig.color.size
    z0 = pts[ok, 2]
    base = np.floor(uv[ok]).astype(np.int64)
    iu = np.concatenate([base + off for off in ((0, 0), (1, 0), (0, 1), (1, 1))])
    z = np.tile(z0, 4)
    keep = (iu[:, 0] >= 0) & (iu[:, 0] < W) & (iu[:, 1] >= 0) & (iu[:, 1] < H) & (z > 0)
    iu, z = iu[keep], z[keep]
    flat = iu[:, 1] * W + iu[:, 0]
    order = np.argsort(-z, kind="stable")  # far first, so that the nearest point is written last
    out = np.zeros(H * W, np.float32)
    out[flat[order]] = z[order]
    return out.reshape(H, W)


def depth_in_boxes(aligned: np.ndarray, boxes: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """Figure 4.7 (b): (H, W) float32 with the aligned depth inside the boxes, NaN outside them.

    Inside a box, 0 marks a missed point; ``max_depth`` (m) also zeroes points
    farther than the fusion keeps.
    """
    a = np.asarray(aligned, dtype=np.float32)
    if a.ndim != 2:
        raise InvalidParameter(f"aligned must be an (H, W) depth image, got shape {a.shape}")
    try:
        b = np.asarray(boxes, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(f"boxes must be an (N, 4) array of x1, y1, x2, y2 pixels, got {boxes!r}"[:200]) from None
    if b.size and (b.ndim != 2 or b.shape[1] != 4) or not np.isfinite(b).all():
        raise InvalidParameter(f"boxes must be an (N, 4) array of finite x1, y1, x2, y2 pixels, got shape {b.shape}"
                               + ("" if np.isfinite(b).all() else " with NaN or inf"))
    max_depth = number("max_depth (m)", max_depth, 0.0, low_open=True, none=True)
    out = np.full(a.shape, np.nan, np.float32)
    H, W = a.shape
    for x1, y1, x2, y2 in b.reshape(-1, 4):
        xa, ya = max(0, int(np.floor(x1))), max(0, int(np.floor(y1)))
        xb, yb = min(W, int(np.ceil(x2))), min(H, int(np.ceil(y2)))
        out[ya:yb, xa:xb] = a[ya:yb, xa:xb]
    if max_depth is not None:
        out[np.isfinite(out) & (out > max_depth)] = 0.0
    return out
