"""Synthetic corn-row scenes: determinism, truth, depth model, labels, dataset reuse."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from leafkit.camera import CameraRig, transform_points
from leafkit.errors import InvalidParameter
from leafkit.io import dataset as layout
from leafkit.synth import (
    TARGET_MAX_TILT_DEG,
    TARGET_MAX_VIEW_DEG,
    TARGET_MIN_VISIBLE,
    DepthNoise,
    SceneParams,
    build_scene,
    depth_rms,
    ensure_dataset,
    frame_seed,
    render_frame,
)
from leafkit.synth.dataset import parse_split

RIG = CameraRig.thesis_d435i()


@pytest.fixture(scope="module")
def clean_frames():
    return [render_frame(s, noise=False) for s in (11, 12)]


@pytest.fixture(scope="module")
def noisy_frame():
    return render_frame(11)


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_files(tmp_path):
    a = ensure_dataset(tmp_path / "a", n=2, seed=7, split=(1, 1), progress=False)
    b = ensure_dataset(tmp_path / "b", n=2, seed=7, split=(1, 1), progress=False, workers=2)  # 2 processes
    fa, fb = _files(a), _files(b)
    # everything but the folder path written into data.yaml is byte-identical
    fa.pop("data.yaml"), fb.pop("data.yaml")
    assert fa.keys() == fb.keys()
    assert len([k for k in fa if k.startswith("images/")]) == 2
    for k in fa:
        assert fa[k] == fb[k], k
    c = ensure_dataset(tmp_path / "c", n=1, seed=8, split=(1, 0), progress=False)
    assert _files(c)["images/train/synth_00000.png"] != fa["images/train/synth_00000.png"]


def test_frame_in_dataset_rerenders_from_its_seed(tmp_path):
    root = ensure_dataset(tmp_path / "d", n=2, seed=3, split=(1, 1), progress=False)
    rec = layout.read_frame(root, "test", "synth_00001")
    assert rec.truth["seed"] == frame_seed(3, 1)
    f = render_frame(rec.truth["seed"])
    np.testing.assert_array_equal(f.rgb, rec.rgb)  # cv2.imread gives the true (RGB) colours back
    np.testing.assert_array_equal(f.depth_mm, rec.depth_mm)


def test_labels_parse_and_lie_inside_the_image(tmp_path):
    root = ensure_dataset(tmp_path / "l", n=2, seed=1, split=(1, 1), progress=False)
    n_boxes = 0
    for split in layout.SPLITS:
        for rec in layout.iter_frames(root, split):
            H, W = rec.rgb.shape[:2]
            assert (W, H) == RIG.color.size
            b = rec.boxes
            n_boxes += len(b)
            assert np.all(rec.classes == 0)
            assert np.all(b[:, 0] >= 0) and np.all(b[:, 2] <= W) and np.all(b[:, 1] >= 0) and np.all(b[:, 3] <= H)
            assert np.all(b[:, 2] > b[:, 0]) and np.all(b[:, 3] > b[:, 1])
            truth_boxes = np.array([lf["box"] for lf in rec.truth["leaves"] if lf["target"]], float).reshape(-1, 4)
            np.testing.assert_allclose(b, truth_boxes, atol=0.01)  # 6-decimal YOLO text
            assert rec.truth["synthetic"] is True
    assert n_boxes > 0
    d = layout.read_data_yaml(root)
    assert d["nc"] == 1 and d["names"] == ["leaf"] and d["synthetic"] is True
    assert (root / d["train"]).is_dir() and (root / d["test"]).is_dir()


def _segment_normals_from_depth(frame, min_pixels=300):
    """(truth angle, angle from a PCA plane fit of the rendered depth) per flat segment."""
    pts, px = RIG.depth.depth_to_points(frame.depth_m, return_pixels=True)
    pc = transform_points(RIG.T_depth_to_color, pts)
    out = []
    for lf in frame.truth["leaves"]:
        for s in lf["segments"]:
            mask = (frame.depth_leaf == lf["id"]) & (frame.depth_segment == s["index"])
            mask = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)  # away from edges
            sel = mask[px[:, 1], px[:, 0]]
            if sel.sum() < min_pixels:
                continue
            P = pc[sel]
            c = P.mean(axis=0)
            n = np.linalg.eigh(np.cov((P - c).T))[1][:, 0]
            if n @ -c < 0:  # orient towards the viewpoint, as the thesis does
                n = -n
            out.append((s["rolling_angle_deg"], np.degrees(np.arccos(np.clip(n[1], -1, 1)))))
    return np.array(out)


def test_truth_angles_agree_with_noise_free_depth(clean_frames):
    pairs = np.concatenate([_segment_normals_from_depth(f) for f in clean_frames])
    assert len(pairs) >= 20
    err = np.abs(pairs[:, 0] - pairs[:, 1])
    assert err.max() < 1.0, err.max()
    # the angles span the thesis's range: mostly small, some large
    assert pairs[:, 0].min() < 20 and pairs[:, 0].max() > 90


def test_truth_fields_and_target_rule(clean_frames):
    for f in clean_frames:
        t = f.truth
        assert t["synthetic"] is True
        assert np.allclose(t["camera"]["color"]["K"], RIG.color.K)
        assert np.allclose(t["camera"]["T_depth_to_color"], RIG.T_depth_to_color)
        assert len(t["leaves"]) > 5
        for lf in t["leaves"]:
            x1, y1, x2, y2 = lf["box"]
            assert 0 <= x1 < x2 <= 640 and 0 <= y1 < y2 <= 480
            assert 0 <= lf["visible_fraction"] <= 1
            main = [s for s in lf["segments"] if s["index"] == lf["main_segment"]][0]
            if lf["target"]:
                assert main["tilt_deg"] <= TARGET_MAX_TILT_DEG and lf["visible_fraction"] >= TARGET_MIN_VISIBLE
                assert main["view_angle_deg"] <= TARGET_MAX_VIEW_DEG
            for s in lf["segments"]:
                n = np.array(s["normal"])
                assert abs(np.linalg.norm(n) - 1) < 1e-5
                assert n @ -np.array(s["center"]) > 0  # oriented towards the viewpoint
                assert abs(np.degrees(np.arccos(n[1])) - s["rolling_angle_deg"]) < 1e-3
            # pixel counts: the label map agrees with the truth
            assert (f.color_leaf == lf["id"]).sum() == lf["n_pixels"]
        assert any(lf["target"] for lf in t["leaves"])
        assert not all(lf["target"] for lf in t["leaves"])


def test_truth_geometry_is_what_the_rendered_maps_show(clean_frames):
    """Each leaf's box, segment pixel counts, centres, tilt, view angle and distance, re-derived from the
    rendered colour label maps, the exact colour-camera depth and the camera pose."""
    for f in clean_frames:
        H, W = f.color_leaf.shape
        rays = RIG.color.rays(RIG.color.pixel_grid(1).reshape(-1, 2).astype(float)).reshape(H, W, 3)
        P = rays * f.color_depth_m[..., None]  # colour-camera points of every pixel
        R_cw = np.asarray(f.truth["camera"]["T_color_to_world"])[:3, :3]
        for lf in f.truth["leaves"]:
            m = f.color_leaf == lf["id"]
            vv, uu = np.nonzero(m)
            assert lf["box"] == pytest.approx([uu.min(), vv.min(), uu.max() + 1, vv.max() + 1], abs=1e-6)
            centres_z = []
            for seg in lf["segments"]:
                ms = m & (f.color_segment == seg["index"])
                assert int(ms.sum()) == seg["n_pixels"]
                n, c = np.array(seg["normal"]), np.array(seg["center"])
                if ms.any():
                    assert np.linalg.norm(P[ms].mean(axis=0) - c) < 1e-5  # metres
                    centres_z.append(P[ms].mean(axis=0)[2])
                view = np.degrees(np.arccos(np.clip(n @ -c / np.linalg.norm(c), -1, 1)))
                assert abs(view - seg["view_angle_deg"]) < 0.01
                tilt = np.degrees(np.arccos(min(1.0, abs((R_cw @ n)[2]))))  # from the world's vertical
                assert abs(tilt - seg["tilt_deg"]) < 0.01
            if centres_z and lf["distance_m"] is not None:
                assert abs(np.median(centres_z) - lf["distance_m"]) < 1e-3


def test_depth_points_land_on_the_same_leaf_in_the_colour_image(clean_frames):
    """Depth (depth camera) and colour (colour camera, D2 distortion) agree through the rig."""
    f = clean_frames[0]
    pts, px = RIG.depth.depth_to_points(f.depth_m, return_pixels=True)
    leaf = f.depth_leaf[px[:, 1], px[:, 0]]
    keep = leaf >= 0
    pc = transform_points(RIG.T_depth_to_color, pts[keep])
    uv, ok = RIG.color.project(pc, return_valid=True)
    iu = np.round(uv[ok]).astype(int)
    same = f.color_leaf[iu[:, 1], iu[:, 0]] == leaf[keep][ok]
    assert same.mean() > 0.9  # the rest: parallax occlusion (15 mm baseline) and edges


def test_depth_noise_spread_matches_the_model():
    model = DepthNoise(flying_prob=0.0, missing_near=0.0, missing_start_m=10.0, shadows=False)
    rng = np.random.default_rng(0)
    for z in (0.5, 1.0):
        img = np.full((480, 640), z)
        d = model.apply(img, RIG.depth.fx, rng)
        mm = np.round(d[d > 0] * 1000) / 1000  # as stored: uint16 millimetres
        expected = depth_rms(z, RIG.depth.fx, 0.050, 0.08)
        assert abs(mm.std() - expected) / expected < 0.2, (z, mm.std(), expected)
        assert abs(mm.mean() - z) < 0.3 * expected + 5e-4
    # the formula itself: z^2 * subpixel / (f * baseline)
    assert depth_rms(1.0, 385.0) == pytest.approx(0.08 / (385 * 0.05))


def test_missing_pixels_grow_with_distance_and_min_range():
    model = DepthNoise(flying_prob=0.0)
    rng = np.random.default_rng(1)
    rates = []
    for z in (0.5, 1.0, 2.0, 3.0):
        d = model.apply(np.full((240, 320), z), 385.0, rng)
        rates.append(float((d == 0).mean()))
    assert all(a < b for a, b in zip(rates, rates[1:], strict=False)), rates
    near = model.apply(np.full((50, 50), 0.2), 385.0, rng)
    assert np.all(near == 0)  # nothing nearer than the minimum range


def test_flying_pixels_at_depth_edges():
    img = np.full((100, 100), 1.5)
    img[:, :50] = 0.5
    model = DepthNoise(subpixel=0.0, missing_near=0.0, missing_start_m=10.0, flying_prob=1.0)
    d = model.apply(img, 385.0, np.random.default_rng(2))
    between = (d > 0.52) & (d < 1.48)
    assert between[:, 49:51].mean() > 0.9  # the two columns either side of the edge
    assert not between[:, :45].any() and not between[:, 55:].any()


def test_rendered_noise_and_holes(clean_frames, noisy_frame):
    clean, noisy = clean_frames[0].depth_mm, noisy_frame.depth_mm
    both = (clean > 0) & (noisy > 0)
    assert both.mean() > 0.3
    assert (noisy == 0).mean() > (clean == 0).mean()  # holes, shadows
    diff = (noisy[both].astype(float) - clean[both]) / 1000
    assert 0 < np.median(np.abs(diff)) < 0.05
    np.testing.assert_array_equal(clean_frames[0].rgb, noisy_frame.rgb)  # same scene, same picture


def test_scene_mesh_labels_match_the_rendered_pixels(clean_frames):
    import open3d as o3d

    f = clean_frames[1]
    v, faces = f.scene.mesh("color")
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    rng = np.random.default_rng(0)
    vv, uu = np.nonzero(f.color_leaf >= 0)
    pick = rng.choice(len(uu), 200, replace=False)
    px = np.stack([uu[pick], vv[pick]], 1).astype(float)
    rays = RIG.color.rays(px)
    r = np.concatenate([np.zeros_like(rays), rays], 1).astype(np.float32)
    prim = rs.cast_rays(o3d.core.Tensor(r))["primitive_ids"].numpy().astype(int)
    assert np.mean(f.scene.face_leaf[prim] == f.color_leaf[vv[pick], uu[pick]]) > 0.98


def test_build_scene_is_deterministic():
    a = build_scene(np.random.default_rng(5))
    b = build_scene(np.random.default_rng(5))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.face_segment, b.face_segment)
    assert a.faces.shape[0] == a.face_leaf.shape[0] == a.face_kind.shape[0]


def test_ensure_dataset_reuses_and_regenerates(tmp_path):
    root = ensure_dataset(tmp_path / "r", n=1, seed=0, split=(1, 0), progress=False)
    img = root / "images" / "train" / "synth_00000.png"
    stamp = img.stat().st_mtime_ns
    assert ensure_dataset(root, n=1, seed=0, split=(1, 0), progress=False) == root
    assert img.stat().st_mtime_ns == stamp  # reused
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["synthetic"] is True and manifest["n"] == 1
    ensure_dataset(root, n=1, seed=1, split=(1, 0), progress=False)  # other seed: regenerated
    assert json.loads((root / "manifest.json").read_text())["seed"] == 1
    img.unlink()  # incomplete: regenerated
    ensure_dataset(root, n=1, seed=1, split=(1, 0), progress=False)
    assert img.exists()


def test_ensure_dataset_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "mine.txt").write_text("keep me")
    with pytest.raises(InvalidParameter, match="not empty"):
        ensure_dataset(tmp_path, n=1, progress=False)
    assert (tmp_path / "mine.txt").exists()


def test_bad_parameters_name_the_input():
    with pytest.raises(InvalidParameter, match="split"):
        parse_split("10-5", 15)
    with pytest.raises(InvalidParameter, match="n=15"):
        parse_split("10/4", 15)
    assert parse_split(None, 1100) == (990, 110)
    assert parse_split("1000/100", 1100) == (1000, 100)
    with pytest.raises(InvalidParameter, match="seed"):
        render_frame(-1)
    with pytest.raises(InvalidParameter, match="noise"):
        render_frame(0, noise="loud")
    with pytest.raises(InvalidParameter, match="subpixel"):
        DepthNoise(subpixel=-1)
    with pytest.raises(InvalidParameter, match="unknown"):
        SceneParams.from_dict({"leaf_colour": 1})


def test_cli_synth(tmp_path, capsys):
    from leafkit.cli import main

    out = tmp_path / "cli"
    assert main(["synth", "--n", "1", "--out", str(out), "--split", "1/0", "--seed", "4", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["train"]["frames"] == 1 and summary["test"]["frames"] == 0 and summary["synthetic"] is True
    assert main(["synth", "--n", "2", "--out", str(out), "--split", "2/1"]) == 2
    err = capsys.readouterr().err
    assert "split" in err and "n=2" in err and "Traceback" not in err


def test_aligned_depth_matches_the_colour_camera_surface(clean_frames):
    from leafkit.synth import aligned_depth, depth_in_boxes

    f = clean_frames[0]
    a = aligned_depth(RIG, f.depth_m)
    both = (a > 0) & (f.color_depth_m > 0)
    assert both.mean() > 0.4
    err = np.abs(a[both] - f.color_depth_m[both])
    assert np.median(err) < 0.003 and np.mean(err < 0.01) > 0.9  # the rest: occlusion edges, 15 mm parallax
    near = (f.color_depth_m > 0.3) & (f.color_depth_m < 1.5)
    assert np.mean(a[near] > 0) > 0.9  # no sampling holes from the depth camera's coarser grid
    boxes = f.boxes()
    v = depth_in_boxes(a, boxes, max_depth=1.0)
    x1, y1, x2, y2 = boxes[0].astype(int)
    assert np.isfinite(v[y1:y2, x1:x2]).all()
    inside = np.zeros(a.shape, bool)
    for b in boxes.astype(int):
        inside[b[1] : b[3], b[0] : b[2]] = True
    assert np.isnan(v[~inside]).all() and np.nanmax(v) <= 1.0
    with pytest.raises(InvalidParameter, match="depth_m"):
        aligned_depth(RIG, np.zeros((10, 10)))


def test_other_rig_sizes():
    small = CameraRig(
        color=RIG.color.scaled((320, 240)), depth=RIG.depth.scaled((424, 240)), T_depth_to_color=RIG.T_depth_to_color
    )
    f = render_frame(3, rig=small)
    assert f.rgb.shape == (240, 320, 3) and f.depth_mm.shape == (240, 424)
    assert f.truth["camera"]["depth"]["size"] == [424, 240]
    assert f.truth["target_rule"]["min_pixels"] == 300  # the 1200-pixel rule at a quarter of the area
    for lf in f.truth["leaves"]:
        x1, y1, x2, y2 = lf["box"]
        assert 0 <= x1 < x2 <= 320 and 0 <= y1 < y2 <= 240
