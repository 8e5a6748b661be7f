"""estimate_leaf and fuse on analytic surfaces, boxes through the camera model, empty boxes, cluster choice."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.errors import InvalidParameter
from leafkit.fusion import FusionParams, choose_cluster, estimate_leaf, fuse, grasp_points, points_in_boxes
from leafkit.fusion.dbscan import dbscan


def fold_normal(theta_deg):
    """Unit normal at rolling angle theta to [0, 1, 0], facing a camera at the origin looking along +z."""
    t = np.radians(theta_deg)
    return np.array([0.0, np.cos(t), -np.sin(t)])


def folded_sheet(angles=(40.0, 75.0), centre=(0.0, 0.02, 0.45), half=(0.03, 0.035), n=4000, seed=0):
    """Two flat parts meeting on a fold line along x: points (2n, 3) and the part of each point."""
    rng = np.random.default_rng(seed)
    c = np.asarray(centre)
    pts, part = [], []
    for i, (a, sign) in enumerate(zip(angles, (1.0, -1.0), strict=True)):
        nrm = fold_normal(a)
        d = np.cross(nrm, [1.0, 0.0, 0.0])  # in the part, perpendicular to the fold
        s = rng.uniform(-half[0], half[0], n)
        t = sign * rng.uniform(0, half[1], n)
        pts.append(c + s[:, None] * [1.0, 0, 0] + t[:, None] * d)
        part.append(np.full(n, i))
    return np.concatenate(pts), np.concatenate(part)


def test_estimate_leaf_folded_sheet_recovers_both_angles():
    P, part = folded_sheet()
    est = estimate_leaf(P)
    assert est.ok, est.reason
    for truth in (40.0, 75.0):
        j = int(np.argmin(np.abs(est.angles_deg - truth)))
        assert abs(est.angles_deg[j] - truth) < 0.5
        assert est.weights[j] > 0.3
        # the grasp point lies on that part's plane, inside its half of the sheet
        g = est.grasp_points[j]
        on = part == (0 if truth == 40.0 else 1)
        assert abs((g - P[on].mean(0)) @ fold_normal(truth)) < 1e-3
    assert abs(est.mean_angle_deg - 57.5) < 1.0
    assert np.isclose(est.weights.sum(), 1.0)
    assert est.best_grasp_point is not None and est.cluster_sizes[est.best] == est.cluster_sizes.max()


def test_rotation_about_camera_y_leaves_angles_unchanged():
    from leafkit.camera import rotation_about

    P, _ = folded_sheet(angles=(30.0, 60.0), seed=1)
    a = estimate_leaf(P)
    R = rotation_about([0, 1, 0], 25.0)
    b = estimate_leaf(P @ R.T)
    assert np.allclose(a.angles_deg, b.angles_deg, atol=1e-6)
    assert np.allclose(b.grasp_points, a.grasp_points @ R.T, atol=1e-9)


def test_best_grasp_point_is_the_biggest_cluster_not_the_biggest_weight():
    """As in the thesis's example: the winning component need not have the largest weight."""
    rng = np.random.default_rng(2)
    pts = []
    comp = []
    # component 0: 60 % of the points, but in two separate patches of 30 % each
    for x0 in (-0.06, 0.06):
        pts.append(np.c_[rng.uniform(x0 - 0.01, x0 + 0.01, 300), rng.uniform(0, 0.02, 300), np.full(300, 0.5)])
        comp.append(np.zeros(300, int))
    # component 1: 40 % in one patch
    pts.append(np.c_[rng.uniform(-0.01, 0.01, 400), rng.uniform(0.04, 0.06, 400), np.full(400, 0.5)])
    comp.append(np.ones(400, int))
    P, c = np.concatenate(pts), np.concatenate(comp)
    grasp, sizes, kept, best = grasp_points(P, c, 2, lambda m: dbscan(P[m], 0.005, 5)[0])
    assert best == 1 and sizes.tolist() == [300, 400]
    assert np.allclose(grasp[1], P[c == 1].mean(0))
    assert (kept[c == 1] == 1).all() and (kept == 0).sum() == 300


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_components_in_one_dbscan_pass_equal_one_dbscan_per_component(seed):
    """The pipeline clusters all mixture components in one DBSCAN call (components moved apart):
    the same core points, noise and partition as one call per component (scikit-learn's DBSCAN)."""
    from sklearn.cluster import DBSCAN

    from leafkit.fusion.pipeline import _component_dbscan

    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-0.05, 0.05, (3000, 2)), 0.5 + 0.004 * rng.standard_normal(3000)]
    comp = rng.integers(-1, 4, 3000)
    comp[np.abs(P[:, 0]) < 0.01] = 2  # components overlap in space: only the shift keeps them apart
    lab = _component_dbscan(0.006, 8)(P, comp)
    assert (lab[comp < 0] == -1).all()
    for j in range(4):
        m = comp == j
        ref = DBSCAN(eps=0.006, min_samples=8).fit(P[m]).labels_
        got = lab[m]
        assert np.array_equal(got == -1, ref == -1)
        # same partition: a one-to-one map between the two labelings
        pairs = set(zip(got[got >= 0].tolist(), ref[ref >= 0].tolist(), strict=True))
        assert len(pairs) == len({a for a, _ in pairs}) == len({b for _, b in pairs})


def test_choose_cluster_score():
    P = np.r_[np.tile([0, 0, 0.5], (1000, 1)), np.tile([0, 0, 1.0], (1500, 1))]
    lab = np.r_[np.zeros(1000, int), np.ones(1500, int)]
    ch = choose_cluster(P, lab)
    assert ch.label == 0 and np.allclose(ch.scores, [2000, 1500])
    assert choose_cluster(P, lab, distance_power=0).label == 1
    assert choose_cluster(P, lab, min_size=1200).label == 1
    assert choose_cluster(P, np.full(2500, -1)).label == -1
    # coverage: a strip across the box loses against the leaf that fills it
    uv = np.r_[np.c_[np.full(1000, 50.0), np.linspace(0, 99, 1000)], np.c_[np.linspace(0, 99, 1500), np.linspace(0, 99, 1500)]]
    ch = choose_cluster(P, lab, uv=uv, box=[0, 0, 100, 100], coverage_power=2)
    assert ch.label == 1 and ch.coverage[0] < 0.05 < 0.9 < ch.coverage[1]
    # a cluster with a point on every pixel of the box covers it all (pixel centres 10..49 are the box
    # 10..50 of fusion.points' convention), one that misses the first column covers 39/40 of it
    u, v = np.meshgrid(np.arange(10, 50, dtype=float), np.arange(20, 40, dtype=float))
    full = np.c_[u.ravel(), v.ravel()]
    Pf = np.tile([0, 0, 0.5], (len(full), 1))
    ch = choose_cluster(Pf, np.zeros(len(full), int), uv=full, box=[10, 20, 50, 40])
    assert ch.coverage[0] == pytest.approx(1.0)
    keep = full[:, 0] > 10
    ch = choose_cluster(Pf[keep], np.zeros(int(keep.sum()), int), uv=full[keep], box=[10, 20, 50, 40])
    assert ch.coverage[0] == pytest.approx(39 / 40)


# ----------------------------------------------------------------------------- through the camera


def sheet_depth(rig, angles=(40.0, 75.0), centre=(0.0, 0.02, 0.45), half=(0.03, 0.035)):
    """Exact depth image of the folded sheet (colour frame geometry) seen by the rig's depth camera."""
    T = np.asarray(rig.T_depth_to_color)
    R, t = T[:3, :3], T[:3, 3]
    cam = rig.depth
    rays_d = cam.rays(cam.pixel_grid(1).reshape(-1, 2).astype(float))  # z = 1
    o_c = t  # depth origin in the colour frame
    r_c = rays_d @ R.T
    best = np.full(len(rays_d), np.inf)
    c = np.asarray(centre)
    for a, sign in zip(angles, (1.0, -1.0), strict=True):
        n = fold_normal(a)
        d = np.cross(n, [1.0, 0.0, 0.0])
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = ((c - o_c) @ n) / (r_c @ n)  # depth-frame z of the hit (rays have z = 1)
        hit = o_c + lam[:, None] * r_c
        s = (hit - c) @ [1.0, 0, 0]
        tt = sign * ((hit - c) @ d)
        ok = (lam > 0) & (np.abs(s) <= half[0]) & (tt >= 0) & (tt <= half[1])
        best = np.where(ok & (lam < best), lam, best)
    depth = np.where(np.isfinite(best), best, 0.0).reshape(cam.height, cam.width)
    return depth


def sheet_box(rig, depth):
    P = rig.depth_points_in_color(depth)
    uv = rig.color.project(P)
    return np.array([uv[:, 0].min() - 3, uv[:, 1].min() - 3, uv[:, 0].max() + 4, uv[:, 1].max() + 4])


@pytest.fixture(scope="module")
def rig():
    return CameraRig.thesis_d435i()


def test_points_in_boxes_equals_brute_force_projection(rig):
    depth = sheet_depth(rig)
    box = sheet_box(rig, depth)
    half = box.copy()
    half[2] = (box[0] + box[2]) / 2
    bps = points_in_boxes((depth * 1000).round().astype(np.uint16), [box, half], rig)
    d_mm = np.round(depth * 1000) / 1000  # the uint16 image's depth
    pts, px = rig.depth_points_in_color(d_mm, return_pixels=True)
    uv = rig.color.project(pts)
    for bp, b in zip(bps, [box, half], strict=True):
        inside = (uv[:, 0] >= b[0] - 0.5) & (uv[:, 0] < b[2] - 0.5) & (uv[:, 1] >= b[1] - 0.5) & (uv[:, 1] < b[3] - 0.5)
        inside &= pts[:, 2] <= 1.0
        want = np.sort(px[inside, 1] * rig.depth.width + px[inside, 0])
        assert np.array_equal(bp.index, want)
        assert np.allclose(bp.points, pts[inside][np.argsort(px[inside, 1] * rig.depth.width + px[inside, 0])])
    assert bps[1].n < bps[0].n


def test_fuse_folded_sheet_through_the_rig(rig):
    depth = sheet_depth(rig)
    box = sheet_box(rig, depth)
    est = fuse(depth, [box], rig)[0]  # float depth in metres
    assert est.ok, est.reason
    for truth in (40.0, 75.0):
        assert np.min(np.abs(est.angles_deg - truth)) < 1.0
    inter = est.intermediate
    assert inter["chosen"].sum() == est.n_points
    assert len(inter["dbscan_labels"]) == len(inter["box_points"])
    # threads do not change the result
    two = fuse(depth, [box, box], rig, workers=2)
    one = fuse(depth, [box, box], rig, workers=1)
    assert all(np.array_equal(a.angles_deg, b.angles_deg) for a, b in zip(two, one, strict=True))
    assert np.array_equal(two[0].angles_deg, est.angles_deg)
    # radius normals (3-D balls) instead of pixel windows: the same angles
    est_r = fuse(depth, [box], rig, normals="radius")[0]
    for truth in (40.0, 75.0):
        assert np.min(np.abs(est_r.angles_deg - truth)) < 1.0
    # the same through uint16 millimetres
    est2 = fuse((depth * 1000).round().astype(np.uint16), [box], rig)[0]
    assert est2.ok and np.allclose(np.sort(est2.angles_deg)[[0, -1]], np.sort(est.angles_deg)[[0, -1]], atol=1.0)


def test_empty_boxes_give_a_reason_not_an_exception(rig):
    H, W = rig.depth.height, rig.depth.width
    box = [100, 100, 200, 200]
    e = fuse(np.zeros((H, W), np.uint16), [box], rig)[0]
    assert e.status == "empty" and "no depth points" in e.reason and e.angles_deg.size == 0
    e = fuse(np.full((H, W), np.nan), [box], rig)[0]
    assert e.status == "empty" and "no depth points" in e.reason
    w, h = rig.color.size
    for far in ([w + 10, 10, w + 50, 60], [-80, -60, -1, -2]):  # boxes off the image: said so, not "no depth"
        e = fuse(np.full((H, W), 0.5), [far], rig)[0]
        assert e.status == "empty" and e.reason == f"the box lies outside the colour image ({w}x{h} pixels)"
    # a few scattered points: only noise
    rng = np.random.default_rng(0)
    d = np.zeros((H, W))
    d[rng.integers(0, H, 40), rng.integers(0, W, 40)] = rng.uniform(0.3, 0.9, 40)
    e = fuse(d, [[0, 0, W, H]], rig)[0]
    assert e.status == "empty" and "only noise" in e.reason
    assert e.to_dict()["status"] == "empty" and e.to_dict()["best_grasp_point"] is None
    # far points are dropped by max_depth
    depth = sheet_depth(rig, centre=(0.0, 0.02, 0.45))
    box2 = sheet_box(rig, depth)
    assert fuse(depth, [box2], rig, max_depth=0.3)[0].status == "empty"
    assert estimate_leaf(np.zeros((0, 3))).status == "empty"
    assert estimate_leaf([]).status == "empty" and "no points" in estimate_leaf([]).reason  # a plain empty list too


def test_bad_input_names_the_input(rig):
    H, W = rig.depth.height, rig.depth.width
    with pytest.raises(InvalidParameter, match="boxes"):
        fuse(np.zeros((H, W)), [[10, 10, 5, 20]], rig)
    with pytest.raises(InvalidParameter, match="depth"):
        fuse(np.zeros((10, 10)), [[0, 0, 5, 5]], rig)
    with pytest.raises(InvalidParameter, match="normals"):
        fuse(np.zeros((H, W)), [[0, 0, 5, 5]], rig, normals="knn")
    with pytest.raises(InvalidParameter, match="unknown fusion parameter"):
        FusionParams().replace(epsilon=1)
    with pytest.raises(InvalidParameter, match="viewpoint"):
        estimate_leaf(np.zeros((10, 3)), viewpoint=(0, 0))


def _fold(theta_a, theta_b, len_a=0.06, len_b=0.025, step=0.0015):
    """Two flat parts meeting at a fold along x, 0.4 m in front of the camera, rolling angles theta_a / theta_b."""
    c = np.array([0.0, 0.0, 0.4])
    parts = []
    for th, lo, hi in ((theta_a, 0.0, len_a), (theta_b, -len_b, 0.0)):
        t = np.radians(th)
        along = np.array([0.0, np.sin(t), np.cos(t)])  # in the part's plane, across the fold
        u, v = np.meshgrid(np.arange(-0.03, 0.03, step), np.arange(lo, hi, step))
        parts.append(c + u.reshape(-1, 1) * [1.0, 0.0, 0.0] + v.reshape(-1, 1) * along)
    return np.vstack(parts)


def test_component_median_stays_on_the_part_where_the_fold_pulls_the_mean():
    """The fold's in-between normals pull the smaller part's mixture mean towards the larger part;
    the median of the points each component is given does not move (docs/fusion.md, median angles)."""
    P = _fold(25.0, 41.0)
    med = estimate_leaf(P)  # component_angle="median" is the default
    mean = estimate_leaf(P, component_angle="mean")
    assert med.ok and mean.ok

    def err(est, truth):
        return float(np.min(np.abs(est.angles_deg - truth)))

    for truth in (25.0, 41.0):
        assert err(med, truth) < 0.05
    assert err(mean, 41.0) > 0.1 and err(mean, 41.0) > 3 * err(med, 41.0)
    # the mixture is the same either way: its means are kept, and the leaf's mean angle comes from them
    assert np.allclose(med.mixture_means_deg, mean.angles_deg)
    assert np.allclose(med.weights, mean.weights) and np.allclose(med.variances, mean.variances)
    assert med.mean_angle_deg == pytest.approx(mean.mean_angle_deg, abs=1e-9)
    # = the mean angle of the fitted points (EM's fixed point), which the medians would not give
    assert med.mean_angle_deg != pytest.approx(float(np.sum(med.weights * med.angles_deg)), abs=1e-3)
    assert med.to_dict()["mixture_means_deg"] == pytest.approx(mean.angles_deg.tolist())
    with pytest.raises(InvalidParameter, match="component_angle"):
        estimate_leaf(P, component_angle="mode")


def test_points_on_a_line_are_empty_not_made_up_angles():
    """A line of points has no surface: status "empty" with the reason, in estimate_leaf and in fuse
    (a depth image with one row of depth), not angles picked by rounding."""
    from leafkit.camera import CameraRig
    from leafkit.fusion import estimate_leaf, fuse

    t = np.linspace(0, 0.1, 500)[:, None]
    for d in ([1, 0, 0], [1, 0.3, 0.2], [0.3, 1, 0.5]):
        e = estimate_leaf(np.array([0, 0, 0.5]) + t * (np.array(d) / np.linalg.norm(d)))
        assert e.status == "empty" and "one line" in e.reason and e.angles_deg.size == 0
    v, u = np.mgrid[0:480, 0:640]
    depth = np.where(v == 240, 0.5 + 0.0003 * (u - 320), 0.0)
    (e,) = fuse(depth, [[150, 100, 490, 380]], CameraRig.thesis_d435i())
    assert e.status == "empty" and e.angles_deg.size == 0


# ----------------------------------------------------------------------------- the level factor


def _two_patches(rig, level_angle=40.0):
    """Depth of an upright strip (rolling angle 90 deg, facing the camera) at 0.38 m across a level sheet
    (``level_angle``) at 0.5 m, hiding most of it, and the box of both."""
    sheet = sheet_depth(rig, angles=(level_angle, level_angle), centre=(0.0, 0.03, 0.5), half=(0.06, 0.05))
    strip = sheet_depth(rig, angles=(90.0, 90.0), centre=(0.0, 0.03, 0.38), half=(0.05, 0.016))
    depth = np.where((strip > 0) & ((sheet == 0) | (strip < sheet)), strip, sheet)
    return depth, sheet_box(rig, depth)


def test_level_factor_takes_the_level_leaf_behind_an_upright_one(rig):
    """A nearer upright leaf across the box outscores the level leaf by the thesis's score with coverage;
    the level factor gives the box to the level leaf, and only there: with a tighter level_max_deg or the
    reference axis along the line of sight, the upright one is the level one."""
    depth, box = _two_patches(rig)
    off = fuse(depth, [box], rig, level_power=0)[0]
    assert off.ok and np.min(np.abs(off.angles_deg - 90.0)) < 1.0
    assert np.median(off.intermediate["points"][:, 2]) < 0.42  # the strip
    assert off.intermediate["choice"].level_share is None
    on = fuse(depth, [box], rig)[0]
    assert on.ok and np.abs(on.angles_deg - 40.0).min() < 1.0 and np.all(np.abs(on.angles_deg - 90.0) > 20)
    assert np.median(on.intermediate["points"][:, 2]) > 0.45  # the sheet
    ch = on.intermediate["choice"]
    strip_label = int(np.argmax(np.where(np.isfinite(off.intermediate["choice"].scores),
                                         off.intermediate["choice"].scores, -1)))
    assert ch.label != strip_label and ch.level_share[strip_label] < 0.05 < 0.95 < ch.level_share[ch.label]
    # the scores after the factor: the sheet's is its thesis score (share 1), the strip's the floor's 5 %
    base = off.intermediate["choice"].scores
    assert ch.scores[ch.label] == pytest.approx(base[ch.label] * ch.level_share[ch.label])
    assert ch.scores[strip_label] == pytest.approx(base[strip_label] * 0.05)
    # 30 deg: the 40 deg sheet is not level either, both get the floor and the strip wins again
    tight = fuse(depth, [box], rig, level_max_deg=30)[0]
    assert np.min(np.abs(tight.angles_deg - 90.0)) < 1.0
    # the reference axis along z (as if gravity pointed along the line of sight): the strip is level
    z_ref = fuse(depth, [box], rig, reference=(0, 0, 1))[0]
    assert np.median(z_ref.intermediate["points"][:, 2]) < 0.42
    with pytest.raises(InvalidParameter, match="level_max_deg"):
        fuse(depth, [box], rig, level_max_deg=0)
    with pytest.raises(InvalidParameter, match="level_power"):
        fuse(depth, [box], rig, level_power=-1)


def test_level_choice_equals_scoring_every_cluster():
    """The search that stops early picks what scoring every cluster picks, and estimates normals only
    for the clusters it visits (the others' level_share stays NaN)."""
    from leafkit.fusion.pipeline import LEVEL_FLOOR, level_choice
    from leafkit.fusion.select import ClusterChoice

    rng = np.random.default_rng(3)
    p = FusionParams()
    cos_max = np.cos(np.radians(p.level_max_deg))
    for _ in range(300):
        k = int(rng.integers(1, 9))
        scores = rng.uniform(1, 100, k) * rng.choice([1.0, 0.01], k)
        if rng.random() < 0.3:  # ties: np.argmax takes the lowest label, and so must the search
            scores = rng.choice([4.0, 8.0], k)
        scores[rng.random(k) < 0.2] = -np.inf  # excluded or too small
        scores[rng.random(k) < 0.05] = np.inf  # a score overflowed by extreme powers
        if not np.isfinite(scores).any():
            scores[0] = 5.0
        labels = rng.integers(-1, k, 4000)
        labels[:k] = np.arange(k)
        tilt = rng.uniform(0, 90, k)  # each cluster's normals scattered about its own tilt
        tilt[rng.random(k) < 0.3] = 0.0  # all level: share 1, the score before the factor kept (ties stay ties)
        visited = []

        def normals_of(sel, tilt=tilt, visited=visited, labels=labels):
            c = int(labels[sel][0])
            visited.append(c)
            a = np.radians(np.clip(tilt[c] + (rng.normal(0, 20, sel.sum()) if tilt[c] else 0.0), 0, 180))
            N = np.c_[np.zeros(a.size), np.cos(a), -np.sin(a)]
            N[::7] = np.nan  # windows without enough pixels
            return None, N

        ch = ClusterChoice(int(np.argmax(scores)), np.bincount(labels[labels >= 0], minlength=k), np.ones(k), scores)
        got, (sel, _, N) = level_choice(ch, labels, normals_of, p)
        # every cluster, from the normals the search saw (the draw is random: reuse what it drew)
        assert set(visited) == set(np.flatnonzero(np.isfinite(got.level_share)))
        full = np.where(np.isfinite(got.level_share), got.scores, -np.inf)
        unvisited_best = max((scores[c] for c in range(k) if np.isnan(got.level_share[c])
                              and np.isfinite(scores[c])), default=-np.inf)
        assert unvisited_best <= full.max()  # no cluster left out could have won: its score is an upper bound
        assert got.label == int(np.argmax(full)) and np.array_equal(sel, labels == got.label)
        ok = np.isfinite(N[:, 0])
        share = np.mean(np.abs(N[ok, 1]) >= cos_max) if ok.any() else 0.0  # no normal at all: not level
        assert got.level_share[got.label] == pytest.approx(share)
        assert got.scores[got.label] == pytest.approx(scores[got.label] * max(share, LEVEL_FLOOR) ** p.level_power)
    # only NaN scores beside excluded ones (0 x inf from extreme powers): the choice before the factor stands
    ch = ClusterChoice(1, np.array([50, 50]), np.ones(2), np.array([-np.inf, np.nan]))
    lab2 = np.repeat([0, 1], 50)
    got, (sel, _, _) = level_choice(ch, lab2, lambda sel: (None, np.tile([[0.0, 1.0, 0.0]], (int(sel.sum()), 1))), p)
    assert got.label == 1 and np.array_equal(sel, lab2 == 1)
    # level_max_deg 90: every normal is level, one at right angles to the reference too
    flat = np.tile([[1.0, 0.0, 0.0]], (50, 1))
    ch = ClusterChoice(0, np.array([50]), np.ones(1), np.array([3.0]))
    got, _ = level_choice(ch, np.zeros(50, int), lambda sel: (None, flat), p.replace(level_max_deg=90))
    assert got.level_share[0] == 1.0 and got.scores[0] == 3.0
