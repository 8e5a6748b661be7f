"""PCA normals (Eq. 4.10-4.11) against open3d, orientation, organized and window variants; rolling angles."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.errors import InvalidParameter
from leafkit.fusion import (
    estimate_normals,
    estimate_normals_organized,
    estimate_normals_window,
    gravity_reference,
    rolling_angles,
)
from leafkit.fusion.normals import auto_radius

FX = FY = 385.0


def _organized(rng, H=50, W=60, noise=0.0):
    u, v = np.meshgrid(np.arange(W) + 280, np.arange(H) + 210)
    z = 0.45 + 0.0008 * (u - 280) + 2e-5 * (v - 210) ** 2 + rng.normal(0, noise, u.shape)
    return np.dstack([(u - 320) * z / FX, (v - 240) * z / FY, z])


def test_matches_open3d_radius_normals():
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(0)
    P = _organized(rng, noise=0.0005).reshape(-1, 3)
    ours = estimate_normals(P, 0.006)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamRadius(0.006))
    ref = np.asarray(pc.normals)
    dot = np.abs(np.sum(ours * ref, axis=1))  # open3d's sign is arbitrary
    has = np.linalg.norm(ref, axis=1) > 0.5  # open3d gives every point of this surface a normal
    assert has.all() and np.isfinite(ours).all()  # and so do we: no NaN normal skipped by the check below
    assert dot.min() > 0.99999


def test_plane_normal_exact_and_oriented_to_viewpoint():
    rng = np.random.default_rng(1)
    n_true = np.array([0.2, -0.6, -0.77])
    n_true /= np.linalg.norm(n_true)
    a = np.cross(n_true, [1, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n_true, a)
    s, t = rng.uniform(-0.03, 0.03, (2, 800))
    P = np.array([0, 0.1, 0.5]) + s[:, None] * a + t[:, None] * b
    N = estimate_normals(P, 0.01)
    assert np.allclose(N, n_true, atol=1e-9)  # the viewpoint (origin) is on this side
    N2 = estimate_normals(P, 0.01, viewpoint=(0, 0, 2.0))  # from behind: flipped
    assert np.allclose(N2, -n_true, atol=1e-9)
    assert (np.einsum("ij,ij->i", N, -P) >= 0).all()


def test_organized_equals_grid():
    rng = np.random.default_rng(2)
    P = _organized(rng, noise=0.0005)
    valid = rng.random(P.shape[:2]) < 0.9
    org = estimate_normals_organized(P, valid, 0.008, FX, FY)
    grid = estimate_normals(P[valid], 0.008)
    assert np.allclose(org[valid], grid, atol=1e-12, equal_nan=True)
    assert np.isnan(org[~valid]).all()


def test_window_normals_close_to_radius_normals():
    rng = np.random.default_rng(3)
    P = _organized(rng, noise=0.0002)
    valid = np.ones(P.shape[:2], bool)
    win = estimate_normals_window(P, valid, 7)
    rad = estimate_normals(P.reshape(-1, 3), 0.006).reshape(P.shape)
    inner = np.zeros_like(valid)
    inner[5:-5, 5:-5] = True
    dev = np.degrees(np.arccos(np.clip(np.sum(win * rad, axis=2)[inner], -1, 1)))
    assert np.median(dev) < 1.5 and np.percentile(dev, 95) < 5


def test_too_few_neighbours_give_nan_and_auto_radius():
    P = np.array([[0, 0, 0.5], [1, 0, 0.5], [0, 1, 0.5]], float)
    assert np.isnan(estimate_normals(P, 0.01)).all()
    rng = np.random.default_rng(4)
    grid = np.stack(np.meshgrid(np.arange(40), np.arange(40)), -1).reshape(-1, 2) * 0.001
    Q = np.c_[grid, np.full(len(grid), 0.5)] + rng.normal(0, 1e-6, (len(grid), 3))
    r = auto_radius(Q, 20)
    assert 0.002 < r < 0.004  # 20 neighbours on a 1 mm lattice: about 2.5 mm


def test_points_on_a_line_have_no_normal_but_a_thin_strip_has():
    """On a line every direction across it is a least-squares normal (two zero eigenvalues): NaN, not
    whichever direction rounding picks; a strip only 0.2 mm wide still has its plane's normal."""
    rng = np.random.default_rng(5)
    for d in ([1, 0, 0], [1, 0.3, 0.2], [0.3, 1, 0.5]):
        d = np.array(d, float) / np.linalg.norm(d)
        line = np.array([0.02, -0.01, 0.5]) + np.linspace(0, 0.1, 500)[:, None] * d
        assert np.isnan(estimate_normals(line, 0.01)).all()
        assert np.isnan(estimate_normals_window(line.reshape(20, 25, 3), np.ones((20, 25), bool), 5)).all()
    n_true = np.array([0.0, -0.6, -0.8])
    along = np.array([1.0, 0.0, 0.0])
    across = np.cross(n_true, along)
    s, t = rng.uniform(-0.02, 0.02, 400), rng.uniform(-1e-4, 1e-4, 400)
    strip = np.array([0, 0.1, 0.5]) + s[:, None] * along + t[:, None] * across
    N = estimate_normals(strip, 0.01)
    assert np.isfinite(N).all() and np.allclose(N, n_true, atol=1e-9)


def test_rolling_angles_and_gravity():
    n = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [0, 1, 1], [np.nan, 0, 0], [0, 0, 0]], float)
    a = rolling_angles(n)
    assert np.allclose(a[:4], [0, 180, 90, 45]) and np.isnan(a[4]) and np.isnan(a[5])  # NaN and zero normals
    # any (..., 3) shape, the same angles
    img = rolling_angles(n[:4].reshape(2, 2, 3))
    assert img.shape == (2, 2) and np.allclose(img.ravel(), [0, 180, 90, 45])
    assert rolling_angles([0.0, 0.0, -1.0]).shape == ()
    g = gravity_reference([0, -9.81, 0])  # a level D435i at rest
    assert np.allclose(g, [0, 1, 0])
    tilted = gravity_reference([0, -9.81 * np.cos(0.2), 9.81 * np.sin(0.2)])
    assert np.isclose(rolling_angles([0, 1, 0], tilted), np.degrees(0.2))
    # normals need not be unit length, at any scale: squares of 1e200 overflowed (90 deg), of 1e-200
    # underflowed (NaN); an infinite one has no direction
    for s in (1e200, 1e-200, 1e-310):
        assert np.allclose(rolling_angles([[s, s, 0], [0, -s, 0]]), [45, 180])
        assert np.allclose(gravity_reference([0, -s, 0]) if s > 1e-12 else [0, 1, 0], [0, 1, 0])
    assert np.isnan(rolling_angles([np.inf, 1, 0]))
    assert np.allclose(rolling_angles([[1, 1, 0]], reference=(0, 1e300, 0)), 45)


@pytest.mark.parametrize(
    "call, word",
    [
        (lambda: estimate_normals(np.zeros((3, 2)), 0.01), "points"),
        (lambda: estimate_normals(np.zeros((3, 3)), -1), "radius"),
        (lambda: estimate_normals(np.zeros((3, 3)), 0.01, viewpoint=(0, 0)), "viewpoint"),
        (lambda: estimate_normals_window(np.zeros((4, 4, 3)), np.ones((4, 4)), 4), "window"),
        (lambda: rolling_angles(np.zeros((2, 3)), reference=(0, 0, 0)), "reference"),
        (lambda: gravity_reference([0, 0]), "accel"),
    ],
)
def test_bad_input_names_the_input(call, word):
    with pytest.raises(InvalidParameter, match=word):
        call()


def test_cluster_window_normals_equal_the_image_version():
    """fuse's compiled path (points made from depth and rays on the fly, rotated) = estimate_normals_window."""
    from leafkit.camera import CameraRig
    from leafkit.fusion import estimate_normals_window
    from leafkit.fusion.normals import _cluster_window_normals
    from leafkit.fusion.points import _depth_rays

    rig = CameraRig.thesis_d435i()
    H, W = rig.depth.height, rig.depth.width
    rng = np.random.default_rng(3)
    vv, uu = np.mgrid[0:H, 0:W]
    d = 0.5 + 0.0004 * (uu - 320) + 0.0007 * (vv - 240) + 0.0005 * rng.standard_normal((H, W))
    d[rng.random((H, W)) < 0.1] = np.nan  # holes
    rays = _depth_rays(rig.depth)
    v0, v1, u0, u1 = 100, 220, 250, 420
    cluster = np.zeros((H, W), bool)
    cluster[v0:v1, u0:u1] = np.isfinite(d[v0:v1, u0:u1]) & (rng.random((v1 - v0, u1 - u0)) < 0.8)
    idx = np.flatnonzero(cluster)
    R = np.asarray(rig.T_depth_to_color, float)[:3, :3].copy()
    vp = np.array([0.015, 0.0, 0.0])
    got = _cluster_window_normals(d.ravel(), rays, W, v0, v1, u0, u1, idx, 3, 6, vp, R)
    P = (rays * d.ravel()[:, None]).reshape(H, W, 3)[v0:v1, u0:u1]
    ref = estimate_normals_window(P, cluster[v0:v1, u0:u1], 7, vp)
    r, c = np.nonzero(cluster[v0:v1, u0:u1])
    ref = ref[r, c] @ R.T
    assert np.array_equal(np.isnan(got), np.isnan(ref)) and np.isfinite(got).mean() > 0.9
    np.testing.assert_allclose(got[np.isfinite(got)], ref[np.isfinite(ref)], atol=1e-9)
