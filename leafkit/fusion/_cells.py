"""Exact DBSCAN over cells of side eps/sqrt(3) (Gunawan 2013; de Berg, Gunawan & Roeloffzen 2017).

Why by hand: see :mod:`leafkit.fusion.dbscan`.  Two points in one cell are
always within eps (the cell's diagonal is eps), so

* a cell holding at least MinPts points makes all of them core without a
  single distance test;
* the core points of one cell are one cluster;
* two neighbouring cells (offsets up to 2 cells along each axis) need only one
  core pair within eps to be joined, and no test at all once they already are
  (union-find), which on a dense leaf skips nearly every pair of cells.

Only O(n + cells) state is kept.  Cells are found through a dense index over
the points' bounding grid when it is small enough, else by binary search in
the sorted cell keys.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from leafkit.errors import InvalidParameter

_DENSE_LIMIT = 1 << 23  # cells of the bounding grid for a dense index (32 MB of int32)


@nb.njit(cache=True, nogil=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@nb.njit(cache=True, nogil=True)
def _bounds(P):
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        lo[d] = P[0, d]
        hi[d] = P[0, d]
    for i in range(1, P.shape[0]):
        for d in range(3):
            v = P[i, d]
            if v < lo[d]:
                lo[d] = v
            elif v > hi[d]:
                hi[d] = v
    return lo, hi


@nb.njit(cache=True, nogil=True)
def _keys(P, lo, s, dims):
    n = P.shape[0]
    key = np.empty(n, np.int64)
    for i in range(n):
        ix = np.int64((P[i, 0] - lo[0]) / s) + 2
        iy = np.int64((P[i, 1] - lo[1]) / s) + 2
        iz = np.int64((P[i, 2] - lo[2]) / s) + 2
        key[i] = ix + dims[0] * (iy + dims[1] * iz)
    return key


@nb.njit(cache=True, nogil=True)
def _run(P, key, order, dims, eps, minpts, dense):
    n = P.shape[0]
    e2 = eps * eps
    skey = key[order]
    Ps = np.empty((n, 3))
    for i in range(n):
        for d in range(3):
            Ps[i, d] = P[order[i], d]
    # cells
    m = 1
    for i in range(1, n):
        if skey[i] != skey[i - 1]:
            m += 1
    ukey = np.empty(m, np.int64)
    start = np.empty(m + 1, np.int64)
    c = 0
    ukey[0] = skey[0]
    start[0] = 0
    for i in range(1, n):
        if skey[i] != skey[i - 1]:
            c += 1
            ukey[c] = skey[i]
            start[c] = i
    start[m] = n
    sy = dims[0]
    sz = dims[0] * dims[1]
    total = dims[0] * dims[1] * dims[2]
    index = np.full(total if dense else 1, -1, np.int32)
    if dense:
        for c in range(m):
            index[ukey[c]] = c
    # neighbour cells (offsets -2..2 on each axis)
    offs = np.empty(125, np.int64)
    gap = np.empty(125, np.int64)
    k = 0
    for dz in range(-2, 3):
        for dy in range(-2, 3):
            for dx in range(-2, 3):
                offs[k] = dx + dy * sy + dz * sz
                # nearest cells first, so that counting stops at MinPts sooner
                gap[k] = 4 * (max(abs(dx) - 1, 0) + max(abs(dy) - 1, 0) + max(abs(dz) - 1, 0)) + abs(dx) + abs(dy) + abs(dz)
                k += 1
    offs = offs[np.argsort(gap, kind="mergesort")]
    nbr = np.full((m, 125), -1, np.int32)  # int32: 500 bytes per cell (a sparse cloud has a cell per point)
    for c in range(m):
        kk = 0
        for o in range(125):
            q = ukey[c] + offs[o]
            if dense:
                j = index[q]
                if j >= 0:
                    nbr[c, kk] = j
                    kk += 1
            else:
                j = np.searchsorted(ukey, q)
                if j < m and ukey[j] == q:
                    nbr[c, kk] = j
                    kk += 1
    # core points
    core = np.zeros(n, np.bool_)
    for c in range(m):
        a, b = start[c], start[c + 1]
        if b - a >= minpts:
            for i in range(a, b):
                core[i] = True
            continue
        for i in range(a, b):
            x = Ps[i, 0]
            y = Ps[i, 1]
            z = Ps[i, 2]
            cnt = b - a  # own cell: all within eps
            if cnt >= minpts:
                core[i] = True
                continue
            for kk in range(125):
                cc = nbr[c, kk]
                if cc < 0:
                    break
                if cc == c:
                    continue
                for j in range(start[cc], start[cc + 1]):
                    dx = Ps[j, 0] - x
                    dy = Ps[j, 1] - y
                    dz = Ps[j, 2] - z
                    if dx * dx + dy * dy + dz * dz <= e2:
                        cnt += 1
                        if cnt >= minpts:
                            break
                if cnt >= minpts:
                    break
            core[i] = cnt >= minpts
    # union: cores of a cell together, then neighbouring cells with one core pair within eps
    parent = np.arange(n)
    rep = np.full(m, -1, np.int64)
    for c in range(m):
        for i in range(start[c], start[c + 1]):
            if core[i]:
                if rep[c] < 0:
                    rep[c] = i
                else:
                    parent[i] = rep[c]
    for c in range(m):
        if rep[c] < 0:
            continue
        for kk in range(125):
            cc = nbr[c, kk]
            if cc < 0:
                break
            if cc <= c or rep[cc] < 0:
                continue
            ra = _find(parent, rep[c])
            rb = _find(parent, rep[cc])
            if ra == rb:
                continue
            found = False
            for i in range(start[c], start[c + 1]):
                if not core[i]:
                    continue
                x = Ps[i, 0]
                y = Ps[i, 1]
                z = Ps[i, 2]
                for j in range(start[cc], start[cc + 1]):
                    if not core[j]:
                        continue
                    dx = Ps[j, 0] - x
                    dy = Ps[j, 1] - y
                    dz = Ps[j, 2] - z
                    if dx * dx + dy * dy + dz * dz <= e2:
                        found = True
                        break
                if found:
                    break
            if found:
                parent[max(ra, rb)] = min(ra, rb)
    root = np.empty(n, np.int64)
    for i in range(n):
        root[i] = _find(parent, i)
    # border points: any core within eps; the lowest cluster is chosen by the caller's numbering
    border_of = np.full(n, -1, np.int64)  # one candidate list is not kept: the caller wants the min label
    return Ps, start, nbr, core, root, border_of


@nb.njit(cache=True, nogil=True)
def _border(Ps, start, nbr, core, core_label, cell_of, eps):
    n = Ps.shape[0]
    e2 = eps * eps
    lab = np.full(n, -1, np.int64)
    for i in range(n):
        if core[i]:
            lab[i] = core_label[i]
            continue
        c = cell_of[i]
        x = Ps[i, 0]
        y = Ps[i, 1]
        z = Ps[i, 2]
        best = -1
        for kk in range(125):
            cc = nbr[c, kk]
            if cc < 0:
                break
            for j in range(start[cc], start[cc + 1]):
                if not core[j]:
                    continue
                dx = Ps[j, 0] - x
                dy = Ps[j, 1] - y
                dz = Ps[j, 2] - z
                if dx * dx + dy * dy + dz * dz <= e2:
                    if best < 0 or core_label[j] < best:
                        best = core_label[j]
        lab[i] = best
    return lab


@nb.njit(cache=True, nogil=True)
def _number(order, core_s, root_s, start):
    """Cluster ids of the core points (sorted order), numbered by each cluster's lowest original index; cell of each point."""
    n = order.shape[0]
    first = np.full(n, n, np.int64)
    for j in range(n):
        if core_s[j]:
            r = root_s[j]
            if order[j] < first[r]:
                first[r] = order[j]
    m = 0
    for r in range(n):
        if first[r] < n:
            m += 1
    roots = np.empty(m, np.int64)
    keys = np.empty(m, np.int64)
    m = 0
    for r in range(n):
        if first[r] < n:
            roots[m] = r
            keys[m] = first[r]
            m += 1
    rank = np.full(n, -1, np.int64)
    srt = np.argsort(keys)
    for q in range(m):
        rank[roots[srt[q]]] = q
    core_label = np.full(n, -1, np.int64)
    for j in range(n):
        if core_s[j]:
            core_label[j] = rank[root_s[j]]
    cell_of = np.empty(n, np.int64)
    for c in range(start.shape[0] - 1):
        for j in range(start[c], start[c + 1]):
            cell_of[j] = c
    return core_label, cell_of


def dbscan_cells(pts: np.ndarray, eps: float, min_samples: int):
    """(labels, core) for (n, 3) finite float64 points; clusters numbered by their lowest-indexed core point."""
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    n = pts.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    s = eps / np.sqrt(3.0) * (1.0 - 1e-12)  # a hair under eps/sqrt(3): rounding never puts a pair > eps in one cell
    lo, hi = _bounds(pts)
    span = np.floor((hi - lo) / s) + 5  # in floats first: a cast of 1e30 to int64 wraps, and can pass the check
    with np.errstate(over="ignore"):  # an overflow to inf is refused below
        total = float(np.prod(span))
    if not total <= 2.0**62:
        raise InvalidParameter(f"eps {eps!r} is too small for the extent of the points: the grid would need {total:.3g} cells")
    dims = span.astype(np.int64)
    key = _keys(pts, lo, s, dims)
    order = np.argsort(key, kind="quicksort")
    Ps, start, nbr, core_s, root_s, _ = _run(pts, key, order, dims, float(eps), int(min_samples), bool(total <= _DENSE_LIMIT))
    # clusters numbered by the lowest original index of their core points (as scikit-learn numbers them)
    core_label, cell_of = _number(order, core_s, root_s, start)
    lab_s = _border(Ps, start, nbr, core_s, core_label, cell_of, float(eps))
    labels = np.empty(n, np.int64)
    labels[order] = lab_s
    core = np.empty(n, bool)
    core[order] = core_s
    return labels, core
