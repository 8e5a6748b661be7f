"""Uniform-grid (spatial hash) neighbour search for the radius PCA normals, and the pixel-window bound.

Why by hand: scikit-learn's DBSCAN computes and keeps every point's neighbourhood
list at once (memory O(n * k)), open3d's cluster_dbscan does the same, and
scipy's cKDTree answers radius queries with Python lists; on a 2-core CPU none of
them gets near the 30 frames per second a robot needs.  Here the points are sorted
by the key of their grid cell (side = the search radius), so the neighbours of a
point are in the 27 cells around its own; the kernels below walk those cells with
numba and keep only O(n) state: no neighbourhood list is ever stored.

Memory: the sorted copy of the points (n x 3), the cell table (cells x 27 int64)
and a few length-n arrays.  Time: O(n * points per 27 cells), linear at a fixed
point density.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from leafkit.errors import InvalidParameter

# The largest cell index product a 63-bit key can hold.
_MAX_KEY = 2**62


class Grid:
    """Points sorted by grid cell, with each cell's neighbouring cells.

    Attributes
    ----------
    order : (n,) int64
        ``sorted_points = points[order]``.
    points : (n, 3) float64
        The points in cell order.
    start : (cells + 1,) int64
        Cell ``c`` holds sorted points ``start[c]:start[c+1]``.
    neighbours : (cells, 27) int64
        The non-empty cells around each cell (itself included), padded with -1.
    cell_of : (n,) int64
        The cell of each sorted point.
    """

    def __init__(self, points: np.ndarray, cell: float):
        pts = np.ascontiguousarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InvalidParameter(f"points must be an (N, 3) array, got shape {pts.shape}")
        if not np.isfinite(cell) or cell <= 0:
            raise InvalidParameter(f"grid cell size must be a positive number, got {cell!r}")
        n = pts.shape[0]
        if n == 0:
            self.order = np.zeros(0, np.int64)
            self.points = pts
            self.start = np.zeros(1, np.int64)
            self.neighbours = np.zeros((0, 27), np.int64)
            self.cell_of = np.zeros(0, np.int64)
            return
        lo = pts.min(axis=0)
        span = np.floor((pts.max(axis=0) - lo) / cell) + 3  # in floats first: a cast of 1e30 to int64 wraps
        with np.errstate(over="ignore"):  # an overflow to inf is refused below
            cells = float(np.prod(span))
        if not cells <= _MAX_KEY:
            raise InvalidParameter(
                f"eps/radius {cell!r} is too small for the extent of the points ({pts.max(0) - lo} m): "
                "the grid would need more than 2**62 cells"
            )
        dims = span.astype(np.int64)
        key = _keys(pts, lo, float(cell), dims)
        order = np.argsort(key, kind="quicksort")  # numpy's sort beats numba's here
        self.order = order
        self.points, self.start, self.neighbours, self.cell_of = _build(pts, key, order, dims)


@nb.njit(cache=True, nogil=True)
def _keys(pts, lo, cell, dims):
    n = pts.shape[0]
    key = np.empty(n, np.int64)
    sy = dims[0]
    sz = dims[0] * dims[1]
    for i in range(n):
        ix = np.int64((pts[i, 0] - lo[0]) / cell) + 1
        iy = np.int64((pts[i, 1] - lo[1]) / cell) + 1
        iz = np.int64((pts[i, 2] - lo[2]) / cell) + 1
        key[i] = ix + sy * iy + sz * iz
    return key


@nb.njit(cache=True, nogil=True)
def _build(pts, key, order, dims):
    n = pts.shape[0]
    sy = dims[0]
    sz = dims[0] * dims[1]
    skey = key[order]
    m = 1
    for i in range(1, n):
        if skey[i] != skey[i - 1]:
            m += 1
    ukey = np.empty(m, np.int64)
    start = np.empty(m + 1, np.int64)
    cell_of = np.empty(n, np.int64)
    c = 0
    ukey[0] = skey[0]
    start[0] = 0
    cell_of[0] = 0
    for i in range(1, n):
        if skey[i] != skey[i - 1]:
            c += 1
            ukey[c] = skey[i]
            start[c] = i
        cell_of[i] = c
    start[m] = n
    nbr = np.full((m, 27), -1, np.int64)
    for c in range(m):
        k = 0
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    q = ukey[c] + dx + dy * sy + dz * sz
                    j = np.searchsorted(ukey, q)
                    if j < m and ukey[j] == q:
                        nbr[c, k] = j
                        k += 1
    spts = np.empty((n, 3))
    for i in range(n):
        for d in range(3):
            spts[i, d] = pts[order[i], d]
    return spts, start, nbr, cell_of


@nb.njit(cache=True, nogil=True)
def window_radius(x, y, z, radius, fx, fy):
    """Pixel half-widths (ru, rv) that hold every point within ``radius`` of (x, y, z).

    For points made from an organized depth image, X = (u - cx) Z / fx.  If
    |q - p| <= r then |X_q/Z_q - X_p/Z_p| <= r |p| / (Z_p (Z_p - r)) (Cauchy-Schwarz),
    so q's pixel is at most fx times that from p's.  Returns (-1, -1) when p is
    nearer than r to the camera plane (no finite bound).
    """
    if z <= radius:
        return -1, -1
    rho = radius * np.sqrt(x * x + y * y + z * z) / (z * (z - radius))
    return np.int64(np.floor(fx * rho + 1e-6)), np.int64(np.floor(fy * rho + 1e-6))
