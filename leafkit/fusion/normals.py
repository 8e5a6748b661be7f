"""Point normals by PCA of each point's neighbourhood (thesis Eq. 4.10-4.11), oriented to the viewpoint.

The least-squares plane through a point's neighbours (Eq. 4.10) has as normal
the eigenvector of the neighbourhood's covariance matrix M (Eq. 4.11) with the
smallest eigenvalue.  The neighbourhood is every point within ``radius`` of the
point (the point included); a normal needs at least 3 neighbours, otherwise it is
NaN.  Each normal is then flipped, if needed, to point towards the viewpoint
(the camera's origin by default), which removes the sign ambiguity of PCA
(figure 4.12).

Two neighbour searches give the same result:

* :func:`estimate_normals` for any point cloud, over a uniform grid
  (:mod:`leafkit.fusion._grid`);
* :func:`estimate_normals_organized` for the pixels of an organized depth image,
  over a pixel window sized from each pixel's depth, which needs no sorting and is
  what lets :func:`leafkit.fusion.pipeline.fuse` run at frame rate.

Why by hand: open3d's ``estimate_normals`` does the same PCA (and is the
reference in the tests) but takes 10-30 ms per 15k points on a 2-core CPU,
through a KD-tree and a copy into its own point-cloud type; the covariance sums
here are accumulated in the same pass as the neighbour search, and the 3x3
eigenvector is the closed form (trigonometric eigenvalues, then the cross product
of two rows of M - lambda I), as open3d's own FastEigen3x3 does.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from leafkit.errors import InvalidParameter, positive
from leafkit.fusion._grid import Grid, window_radius


@nb.njit(cache=True, nogil=True)
def _smallest_eigvec(a00, a01, a02, a11, a12, a22, out):
    """Unit eigenvector of the symmetric 3x3 matrix for its smallest eigenvalue, into out[0:3]."""
    scale = max(abs(a00), abs(a01), abs(a02), abs(a11), abs(a12), abs(a22))
    if scale <= 0.0:
        out[0] = np.nan
        out[1] = np.nan
        out[2] = np.nan
        return
    a00 /= scale
    a01 /= scale
    a02 /= scale
    a11 /= scale
    a12 /= scale
    a22 /= scale
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    if p < 1e-30:
        out[0] = np.nan
        out[1] = np.nan
        out[2] = np.nan
        return
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    ) / (p * p * p)
    r = min(1.0, max(-1.0, det / 2.0))
    phi = np.arccos(r) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    lam_max = q + 2.0 * p * np.cos(phi)
    lam_mid = 3.0 * q - lam_max - lam
    if lam_mid - lam <= 1e-6 * lam_max:  # (arccos near 1 turns rounding into ~1e-8 of lam_max)
        # the two smallest eigenvalues agree to rounding: the points lie on a line
        # and every direction across it is as good a normal as any other
        out[0] = np.nan
        out[1] = np.nan
        out[2] = np.nan
        return
    # rows of A - lam I
    r0x = a00 - lam
    r0y = a01
    r0z = a02
    r1x = a01
    r1y = a11 - lam
    r1z = a12
    r2x = a02
    r2y = a12
    r2z = a22 - lam
    c0x = r0y * r1z - r0z * r1y
    c0y = r0z * r1x - r0x * r1z
    c0z = r0x * r1y - r0y * r1x
    c1x = r0y * r2z - r0z * r2y
    c1y = r0z * r2x - r0x * r2z
    c1z = r0x * r2y - r0y * r2x
    c2x = r1y * r2z - r1z * r2y
    c2y = r1z * r2x - r1x * r2z
    c2z = r1x * r2y - r1y * r2x
    d0 = c0x * c0x + c0y * c0y + c0z * c0z
    d1 = c1x * c1x + c1y * c1y + c1z * c1z
    d2 = c2x * c2x + c2y * c2y + c2z * c2z
    if d0 >= d1 and d0 >= d2:
        nx, ny, nz, d = c0x, c0y, c0z, d0
    elif d1 >= d2:
        nx, ny, nz, d = c1x, c1y, c1z, d1
    else:
        nx, ny, nz, d = c2x, c2y, c2z, d2
    if d <= 0.0:
        out[0] = np.nan
        out[1] = np.nan
        out[2] = np.nan
        return
    s = 1.0 / np.sqrt(d)
    out[0] = nx * s
    out[1] = ny * s
    out[2] = nz * s


@nb.njit(cache=True, nogil=True)
def _finish(sx, sy, sz, sxx, sxy, sxz, syy, syz, szz, cnt, px, py, pz, vx, vy, vz, out):
    if cnt < 3:
        out[0] = np.nan
        out[1] = np.nan
        out[2] = np.nan
        return
    inv = 1.0 / cnt
    mx = sx * inv
    my = sy * inv
    mz = sz * inv
    _smallest_eigvec(
        sxx * inv - mx * mx, sxy * inv - mx * my, sxz * inv - mx * mz,
        syy * inv - my * my, syz * inv - my * mz, szz * inv - mz * mz, out,
    )
    # orient towards the viewpoint
    if out[0] * (vx - px) + out[1] * (vy - py) + out[2] * (vz - pz) < 0.0:
        out[0] = -out[0]
        out[1] = -out[1]
        out[2] = -out[2]


@nb.njit(cache=True, nogil=True)
def _grid_normals(spts, start, nbr, cell_of, radius, vp):
    n = spts.shape[0]
    r2 = radius * radius
    out = np.empty((n, 3))
    counts = np.zeros(n, np.int64)
    for i in range(n):
        c = cell_of[i]
        x = spts[i, 0]
        y = spts[i, 1]
        z = spts[i, 2]
        sx = sy = sz = sxx = sxy = sxz = syy = syz = szz = 0.0
        cnt = 0
        for k in range(27):
            cc = nbr[c, k]
            if cc < 0:
                break
            for j in range(start[cc], start[cc + 1]):
                dx = spts[j, 0] - x
                dy = spts[j, 1] - y
                dz = spts[j, 2] - z
                if dx * dx + dy * dy + dz * dz <= r2:
                    cnt += 1
                    sx += dx
                    sy += dy
                    sz += dz
                    sxx += dx * dx
                    sxy += dx * dy
                    sxz += dx * dz
                    syy += dy * dy
                    syz += dy * dz
                    szz += dz * dz
        counts[i] = cnt
        _finish(sx, sy, sz, sxx, sxy, sxz, syy, syz, szz, cnt, x, y, z, vp[0], vp[1], vp[2], out[i])
    return out, counts


@nb.njit(cache=True, nogil=True)
def _org_normals(P, valid, radius, fx, fy, vp):
    h, w = valid.shape
    r2 = radius * radius
    out = np.full((h, w, 3), np.nan)
    counts = np.zeros((h, w), np.int64)
    for v in range(h):
        for u in range(w):
            if not valid[v, u]:
                continue
            x = P[v, u, 0]
            y = P[v, u, 1]
            z = P[v, u, 2]
            ru, rv = window_radius(x, y, z, radius, fx, fy)
            if ru < 0:
                ru, rv = w, h
            sx = sy = sz = sxx = sxy = sxz = syy = syz = szz = 0.0
            cnt = 0
            for vv in range(max(0, v - rv), min(h, v + rv + 1)):
                for uu in range(max(0, u - ru), min(w, u + ru + 1)):
                    if valid[vv, uu]:
                        dx = P[vv, uu, 0] - x
                        dy = P[vv, uu, 1] - y
                        dz = P[vv, uu, 2] - z
                        if dx * dx + dy * dy + dz * dz <= r2:
                            cnt += 1
                            sx += dx
                            sy += dy
                            sz += dz
                            sxx += dx * dx
                            sxy += dx * dy
                            sxz += dx * dz
                            syy += dy * dy
                            syz += dy * dz
                            szz += dz * dz
            counts[v, u] = cnt
            _finish(sx, sy, sz, sxx, sxy, sxz, syy, syz, szz, cnt, x, y, z, vp[0], vp[1], vp[2], out[v, u])
    return out, counts


def _viewpoint(viewpoint) -> np.ndarray:
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
    if vp.shape != (3,) or not np.isfinite(vp).all():
        raise InvalidParameter(f"viewpoint must be 3 finite coordinates (m), got {viewpoint!r}")
    return vp


def _radius(radius) -> float:
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise InvalidParameter(f"radius must be a positive distance (m), got {radius!r}") from None
    if not np.isfinite(r) or r <= 0:
        raise InvalidParameter(f"radius must be a positive distance (m), got {radius!r}")
    return r


def estimate_normals(points, radius: float = 0.01, viewpoint=(0.0, 0.0, 0.0), return_counts: bool = False):
    """PCA normal of every point from its neighbours within ``radius``, oriented to ``viewpoint``.

    Parameters
    ----------
    points : (N, 3) float
        Points (m).
    radius : float
        Neighbourhood radius (m).
    viewpoint : (3,) float
        Normals point towards it: ``dot(n, viewpoint - p) >= 0``.
    return_counts : bool
        Also return the (N,) neighbour count of each point.

    Returns
    -------
    normals : (N, 3) float64
        Unit normals; NaN rows where fewer than 3 points lie within ``radius``.
    """
    r = _radius(radius)
    vp = _viewpoint(viewpoint)
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidParameter(f"points must be an (N, 3) array of numbers, got {type(points).__name__}") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidParameter(f"points must be an (N, 3) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise InvalidParameter("points must be finite, found NaN/inf")
    n = pts.shape[0]
    if n == 0:
        out, cnt = np.zeros((0, 3)), np.zeros(0, np.int64)
    else:
        g = Grid(pts, r)
        sn, sc = _grid_normals(g.points, g.start, g.neighbours, g.cell_of, r, vp)
        out = np.empty_like(sn)
        out[g.order] = sn
        cnt = np.empty_like(sc)
        cnt[g.order] = sc
    return (out, cnt) if return_counts else out


def estimate_normals_organized(points_image, valid, radius: float, fx: float, fy: float, viewpoint=(0.0, 0.0, 0.0)):
    """:func:`estimate_normals` for the valid pixels of an organized point image.

    ``points_image`` (H, W, 3) as made by a pinhole depth camera with focal
    lengths ``fx``, ``fy`` (pixels); ``valid`` (H, W) bool.  Returns (H, W, 3)
    normals, NaN where not valid or with fewer than 3 neighbours; equal to
    ``estimate_normals(points_image[valid])`` (tested).
    """
    r = _radius(radius)
    vp = _viewpoint(viewpoint)
    P = np.ascontiguousarray(points_image, dtype=np.float64)
    valid = np.ascontiguousarray(valid, dtype=bool)
    if P.ndim != 3 or P.shape[2] != 3 or valid.shape != P.shape[:2]:
        raise InvalidParameter(f"points_image must be (H, W, 3) with valid (H, W), got {P.shape} and {valid.shape}")
    valid = valid & np.isfinite(P).all(axis=2)
    fx, fy = positive("fx (pixels)", fx), positive("fy (pixels)", fy)  # 0 or NaN made every window empty
    out, _ = _org_normals(P, valid, r, float(fx), float(fy), vp)
    return out


@nb.njit(cache=True, nogil=True)
def _window_normals(P, valid, half, min_count, vp):
    """Summed-area tables of the ten covariance sums, then each pixel's window in O(1)."""
    h, w = valid.shape
    # shift by the mean valid point for numerical range
    cx = cy = cz = 0.0
    n = 0
    for v in range(h):
        for u in range(w):
            if valid[v, u]:
                cx += P[v, u, 0]
                cy += P[v, u, 1]
                cz += P[v, u, 2]
                n += 1
    out = np.full((h, w, 3), np.nan)
    if n == 0:
        return out
    cx /= n
    cy /= n
    cz /= n
    S = np.zeros((h + 1, w + 1, 10))
    acc = np.empty(10)
    for v in range(h):
        acc[:] = 0.0
        for u in range(w):
            if valid[v, u]:
                x = P[v, u, 0] - cx
                y = P[v, u, 1] - cy
                z = P[v, u, 2] - cz
                acc[0] += 1.0
                acc[1] += x
                acc[2] += y
                acc[3] += z
                acc[4] += x * x
                acc[5] += x * y
                acc[6] += x * z
                acc[7] += y * y
                acc[8] += y * z
                acc[9] += z * z
            for c in range(10):
                S[v + 1, u + 1, c] = S[v, u + 1, c] + acc[c]
    t = np.empty(10)
    for v in range(h):
        v0 = max(0, v - half)
        v1 = min(h, v + half + 1)
        for u in range(w):
            if not valid[v, u]:
                continue
            u0 = max(0, u - half)
            u1 = min(w, u + half + 1)
            for c in range(10):
                t[c] = S[v1, u1, c] - S[v0, u1, c] - S[v1, u0, c] + S[v0, u0, c]
            cnt = int(t[0] + 0.5)
            if cnt < min_count:
                continue
            _finish(t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8], t[9], cnt,
                    P[v, u, 0] - cx, P[v, u, 1] - cy, P[v, u, 2] - cz, vp[0] - cx, vp[1] - cy, vp[2] - cz, out[v, u])
    return out


@nb.njit(cache=True, nogil=True)
def _cluster_window_normals(d, rays, W, v0, v1, u0, u1, flat_idx, half, min_count, vp, R):
    """:func:`_window_normals` for one cluster of a depth image, straight from depth and rays.

    ``flat_idx`` are the cluster's flat depth-image indices (raster order) inside the
    rows v0:v1 and columns u0:u1; the points are ``rays[i] * d[i]`` (depth frame),
    the normals are oriented to ``vp`` (depth frame) and returned rotated by ``R``
    (one row per index), NaN where the window holds fewer than ``min_count`` pixels.
    Same sums and order as :func:`_window_normals`, without the (h, w, 3) images.
    The summed-area loops are written out again rather than shared with
    :func:`_window_normals`: building the point image first and calling a shared
    kernel measured 1-1.5 ms slower per frame (3 boxes), a twentieth of fuse's budget.
    """
    h = v1 - v0
    w = u1 - u0
    m = flat_idx.shape[0]
    valid = np.zeros((h, w), np.bool_)
    for j in range(m):
        f = flat_idx[j]
        valid[f // W - v0, f % W - u0] = True
    cx = cy = cz = 0.0
    n = 0
    for v in range(h):
        for u in range(w):
            if valid[v, u]:
                f = (v + v0) * W + u + u0
                cx += rays[f, 0] * d[f]
                cy += rays[f, 1] * d[f]
                cz += rays[f, 2] * d[f]
                n += 1
    out = np.full((m, 3), np.nan)
    if n == 0:
        return out
    cx /= n
    cy /= n
    cz /= n
    S = np.zeros((h + 1, w + 1, 10))
    acc = np.empty(10)
    for v in range(h):
        acc[:] = 0.0
        for u in range(w):
            if valid[v, u]:
                f = (v + v0) * W + u + u0
                x = rays[f, 0] * d[f] - cx
                y = rays[f, 1] * d[f] - cy
                z = rays[f, 2] * d[f] - cz
                acc[0] += 1.0
                acc[1] += x
                acc[2] += y
                acc[3] += z
                acc[4] += x * x
                acc[5] += x * y
                acc[6] += x * z
                acc[7] += y * y
                acc[8] += y * z
                acc[9] += z * z
            for c in range(10):
                S[v + 1, u + 1, c] = S[v, u + 1, c] + acc[c]
    t = np.empty(10)
    nd = np.empty(3)
    for j in range(m):
        f = flat_idx[j]
        v = f // W - v0
        u = f % W - u0
        va = max(0, v - half)
        vb = min(h, v + half + 1)
        ua = max(0, u - half)
        ub = min(w, u + half + 1)
        for c in range(10):
            t[c] = S[vb, ub, c] - S[va, ub, c] - S[vb, ua, c] + S[va, ua, c]
        cnt = int(t[0] + 0.5)
        if cnt < min_count:
            continue
        _finish(t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8], t[9], cnt,
                rays[f, 0] * d[f] - cx, rays[f, 1] * d[f] - cy, rays[f, 2] * d[f] - cz,
                vp[0] - cx, vp[1] - cy, vp[2] - cz, nd)
        for a in range(3):
            out[j, a] = R[a, 0] * nd[0] + R[a, 1] * nd[1] + R[a, 2] * nd[2]
    return out


def estimate_normals_window(points_image, valid, window: int = 7, viewpoint=(0.0, 0.0, 0.0), min_count: int = 6):
    """PCA normals from each valid pixel's ``window`` x ``window`` pixel neighbourhood of valid pixels.

    The real-time variant used by :func:`leafkit.fusion.pipeline.fuse`: the
    covariance sums of Eq. 4.11 over a pixel window come from ten summed-area
    tables, so the cost does not grow with the window.  The neighbourhood is the
    valid pixels in the window, not a 3-D ball: pass as ``valid`` the pixels of
    one cluster so that a window never mixes a leaf with what lies behind it.  At
    0.5 m a 7-pixel window of a D435i (fx ~ 385) spans about 9 mm.  Normals agree
    with the radius ones of :func:`estimate_normals` to about a degree inside a
    smooth surface (tested).

    Returns (H, W, 3), NaN where not valid or with fewer than ``min_count``
    valid pixels in the window.
    """
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 3 or window % 2 == 0:
        raise InvalidParameter(f"window must be an odd integer >= 3 (pixels), got {window!r}")
    vp = _viewpoint(viewpoint)
    P = np.ascontiguousarray(points_image, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if P.ndim != 3 or P.shape[2] != 3 or valid.shape != P.shape[:2]:
        raise InvalidParameter(f"points_image must be (H, W, 3) with valid (H, W), got {P.shape} and {valid.shape}")
    valid = np.ascontiguousarray(valid & np.isfinite(P).all(axis=2))
    return _window_normals(P, valid, int(window) // 2, max(3, int(min_count)), vp)


def auto_radius(points, neighbours: int = 20, sample: int = 500, seed: int = 0) -> float:
    """Radius that holds about ``neighbours`` points: the median distance to the k-th nearest neighbour.

    Measured on at most ``sample`` points (drawn with ``seed``) with scipy's
    cKDTree.  This adapts the PCA scale to the cloud's density: ~1.5 mm on the
    dense reference leaves, ~4 mm on a D435i cloud at 0.5 m.  When duplicates make
    that distance 0 it is measured on the distinct points.
    """
    from scipy.spatial import cKDTree

    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] < 4:
        raise InvalidParameter(f"auto_radius needs at least 4 points, got {P.shape[0]}")
    k = int(min(max(neighbours, 3), P.shape[0]))
    rng = np.random.default_rng(seed)
    q = P if P.shape[0] <= sample else P[rng.choice(P.shape[0], sample, replace=False)]
    d, _ = cKDTree(P).query(q, k=k)
    r = float(np.median(d[:, -1]))
    if r > 0.0:
        return r
    # most points repeated k times or more (duplicated scans): measure on the distinct points
    U = np.unique(P, axis=0)
    if U.shape[0] < 4 or U.shape[0] == P.shape[0]:
        raise InvalidParameter(f"auto_radius needs at least 4 distinct points, got {U.shape[0]}")
    return auto_radius(U, neighbours, sample, seed)
