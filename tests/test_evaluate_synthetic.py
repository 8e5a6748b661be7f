"""End to end on rendered frames: synth -> boxes -> fusion -> matched against truth; batch == sequential."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from leafkit import batch, cli, evaluate

synth = pytest.importorskip("leafkit.synth")
pytest.importorskip("leafkit.fusion")


N_FRAMES = 6  # seed 4242: frames 2, 4 and 5 hold near, visible target leaves (frames 0, 1 and 3 none)


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    root = tmp_path_factory.mktemp("field") / "field_ds"
    return synth.ensure_dataset(root, n=N_FRAMES, seed=4242, split=(0, N_FRAMES), progress=False)


def _truths(field):
    return [json.loads(p.read_text()) for p in sorted((field / "truth" / "test").glob("*.json"))]


@pytest.fixture(scope="module")
def truth_rows(field):
    return batch.run_sequential(batch.dataset_frames(field, "test"), batch.FusionStep(boxes="truth"))


def test_truth_boxes_end_to_end_counts_are_consistent(field, truth_rows):
    from leafkit.fusion.synthetic import select_leaves

    res = evaluate.synthetic_field_evaluation(field, split="test", n_frames=N_FRAMES, detector=False, progress=False)
    m = res.metrics
    tm = m["truth_boxes"]
    truths = _truths(field)
    n_targets = sum(leaf["target"] for t in truths for leaf in t["leaves"])
    # the leaves scored are fusion's candidate leaves (leafkit.fusion.synthetic.select_leaves)
    scored = [leaf for t in truths for leaf in select_leaves(t)]
    assert tm["n_truth_leaves"] == tm["n_matched_leaves"] == len(scored) > 0
    # truth boxes find every target leaf with IoU 1, and nothing else; the others are counted
    assert tm["n_estimates"] == n_targets == len(scored) + m["n_excluded_leaves"]
    assert m["n_excluded_leaves"] == m["n_excluded_far"] + m["n_excluded_occluded"] > 0
    assert tm["n_estimates_on_excluded"] == m["n_excluded_leaves"] and tm["n_false_positives"] == 0
    assert tm["n_missed_leaves"] == 0 and tm["recall"] == 1.0 and tm["recall_all_targets"] == 1.0
    table = res.tables["truth_boxes"]
    assert (table.iou == 1.0).all() and len(table) == m["n_segments"] == tm["n_matched_segments"]
    # every segment of a scored leaf is scored, or counted as hidden, edge-on or merged; nothing vanishes
    n_seg = sum(len(leaf["segments"]) for leaf in scored)
    parts = tm["n_truth_segments"]
    assert parts + tm["n_hidden_segments"] + tm["n_edge_on_segments"] + tm["n_merged_segments"] == n_seg
    assert 0 < tm["n_matched_segments"] <= parts
    assert tm["segment_recall"] == pytest.approx(tm["n_matched_segments"] / parts)
    # without merging and the view limit, the scored parts are the segments of >= 400 px
    plain = evaluate.synthetic_field_evaluation(
        field, split="test", n_frames=N_FRAMES, detector=False, progress=False, merge_within_deg=0, max_view_deg=None
    ).metrics["truth_boxes"]
    visible = sum(s["n_pixels"] >= evaluate.DEFAULT_MIN_SEGMENT_PIXELS for leaf in scored for s in leaf["segments"])
    assert plain["n_truth_segments"] == visible and plain["n_hidden_segments"] == n_seg - visible
    # the table's truth angles are the truth file's, and the RMSE is the table's
    ref = {round(s["rolling_angle_deg"], 6) for t in truths for leaf in t["leaves"] for s in leaf["segments"]}
    assert set(np.round(table.truth_deg, 6)) <= ref
    assert m["rmse_deg_truth_boxes"] == pytest.approx(float(np.sqrt(np.mean(table.error_deg**2))))
    assert m["synthetic"] is True and m["rmse_deg_detector_boxes"] is None
    assert m["detector_boxes_missing"].startswith("not requested")
    # the evaluation scores exactly the rows `leafkit batch` would write
    assert int((truth_rows.box_index >= 0).sum()) == tm["n_estimates"]
    assert tm["n_failed_estimates"] <= int((truth_rows.status == "empty").sum())


def test_dataset_on_disk_scores_like_frames_in_memory(field):
    """The evaluation path (files -> FusionStep -> match_frame) and fusion's own synthetic check
    (render_frame -> fuse -> select_leaves -> segment_errors) give the same pairs, to the bit."""
    from leafkit.camera import CameraRig
    from leafkit.fusion import fuse
    from leafkit.fusion.synthetic import segment_errors, select_leaves
    from leafkit.synth.dataset import frame_seed

    res = evaluate.synthetic_field_evaluation(
        field, split="test", n_frames=N_FRAMES, detector=False, progress=False, merge_within_deg=0, max_view_deg=None
    )  # segment_errors' defaults: every segment of >= 400 px
    table = res.tables["truth_boxes"]
    truths = dict(zip((f"{field.name}/test/synth_{i:05d}" for i in range(N_FRAMES)), _truths(field), strict=True))
    got = set()
    for r in table.itertuples():
        leaf = [lf for lf in truths[r.frame]["leaves"] if lf["target"]][r.truth_leaf]
        got.add((r.frame, leaf["id"], r.segment, round(r.truth_deg, 6), r.computed_deg))
    want, n_unmatched = set(), 0
    for i in range(N_FRAMES):
        fr = synth.render_frame(frame_seed(4242, i), rig=CameraRig.thesis_d435i(), noise=True)
        leaves = select_leaves(fr.truth)
        if not leaves:
            continue
        ests = fuse(fr.depth_mm, np.array([lf["box"] for lf in leaves], float), CameraRig.thesis_d435i())
        for row in segment_errors(fr.depth_leaf, leaves, ests, evaluate.DEFAULT_MIN_SEGMENT_PIXELS, frame=i):
            if np.isfinite(row["estimate_deg"]):
                # truth angles: the file's 4-decimal JSON vs the in-memory float (last bit may differ)
                key = (f"{field.name}/test/synth_{i:05d}", row["leaf"], row["segment"], round(row["truth_deg"], 6))
                want.add((*key, row["estimate_deg"]))
            else:
                n_unmatched += 1
    assert got == want and len(got) > 0
    assert res.metrics["n_truth_segments"] == len(want) + n_unmatched


def test_batch_on_localcluster_equals_sequential_with_fusion(field, truth_rows, tmp_path):
    from distributed import Client, LocalCluster

    refs = batch.dataset_frames(field, "test")
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster,
        Client(cluster) as c,
    ):
        s = batch.run_batch(refs, batch.FusionStep(boxes="truth"), tmp_path / "rows", client=c, progress=False)
    got = batch.read_results(tmp_path / "rows")
    assert s.frames_processed == N_FRAMES and s.frames_failed == 0
    pd.testing.assert_frame_equal(got, truth_rows)
    assert (got.boxes_source == "truth").all() and got.score.isna().all()
    ok = got[got.status == "ok"]
    assert len(ok) and all(len(a) == len(w) == len(v) for a, w, v in zip(ok.angles_deg, ok.weights, ok.variances))
    assert all(abs(sum(w) - 1) < 1e-6 for w in ok.weights)
    assert all(((0 <= np.asarray(a)) & (np.asarray(a) <= 180)).all() for a in ok.angles_deg)
    empty = got[got.status == "empty"]
    assert empty.reason.notna().all()


def test_scoring_rule_is_fusions_measurable_parts():
    from leafkit.fusion import synthetic as fs

    if not hasattr(fs, "MEASURABLE"):
        pytest.skip("leafkit.fusion.synthetic has no MEASURABLE rules")
    assert evaluate.DEFAULT_MERGE_WITHIN_DEG == fs.MEASURABLE["merge_within_deg"]
    assert evaluate.DEFAULT_MAX_VIEW_DEG == fs.MEASURABLE["max_view_deg"]


def test_cli_synthetic_json(field, capsys):
    code = cli.main(["evaluate", "synthetic", "--dataset", str(field), "--frames", "3", "--no-detector", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["synthetic"] is True and out["n_frames"] == 3 and out["box_sources"] == ["truth_boxes"]
    assert out["rmse_deg_truth_boxes"] is not None and out["n_segments"] > 0
    assert out["max_distance_m"] == 0.8 and out["min_visible_fraction"] == 0.8
    code = cli.main(["evaluate", "synthetic", "--dataset", str(field), "--frames", "3", "--no-detector",
                     "--all-leaves", "--json"])  # fmt: skip
    every = json.loads(capsys.readouterr().out)
    assert (
        every["n_excluded_leaves"] == 0 and every["n_truth_leaves"] == out["n_truth_leaves"] + out["n_excluded_leaves"]
    )
    assert cli.main(["evaluate", "synthetic", "--dataset", str(field), "--frames", "3", "--no-detector"]) == 0
    text = capsys.readouterr().out
    assert "not scored" in text and "Synthetic field: 3 frames of" in text
    assert cli.main(["evaluate", "synthetic", "--dataset", str(field), "--frames", "1", "--no-detector"]) == 0
    assert "Synthetic field: 1 frame of" in capsys.readouterr().out


def test_missing_detector_weights_are_named(field, tmp_path):
    from leafkit.errors import DataNotFound

    with pytest.raises(DataNotFound, match="nope.pt"):
        evaluate.synthetic_field_evaluation(field, split="test", n_frames=1, detector=tmp_path / "nope.pt")


class _ShiftedTruthDetector:
    """Stands in for a trained detector: each target box moved by 2 px (score 0.9), one false box (0.8)
    and one weak box (0.1) that the score threshold must drop."""

    def __init__(self, field):
        self.by_checksum = {}
        self.truths = {p.stem: json.loads(p.read_text()) for p in sorted((field / "truth" / "test").glob("*.json"))}

    input = "rgb"  # colour only: no depth cue

    def predict(self, rgb, conf_threshold=None, cue=None):
        key = int(rgb.astype(np.int64).sum())
        truth = self.truths[self.by_checksum[key]]
        boxes = [np.add(leaf["box"], [2, 2, 2, 2]) for leaf in truth["leaves"] if leaf["target"]]
        boxes += [[600, 440, 639, 479], [0, 0, 30, 30]]
        scores = [0.9] * (len(boxes) - 2) + [0.8, 0.1]
        return np.array(boxes, dtype=float), np.array(scores)


def test_detector_boxes_are_scored_and_counted(field, tmp_path, monkeypatch):
    from leafkit.io import dataset as layout

    weights = tmp_path / "model.pt"
    weights.write_bytes(b"stand-in weights")
    det = _ShiftedTruthDetector(field)
    for name in det.truths:
        det.by_checksum[int(layout.read_rgb(field / "images" / "test" / f"{name}.png").astype(np.int64).sum())] = name
    monkeypatch.setitem(batch._DETECTORS, str(weights), det)
    res = evaluate.synthetic_field_evaluation(
        field, split="test", n_frames=N_FRAMES, detector=weights, score_threshold=0.5, progress=False, n_resamples=200
    )
    d = res.metrics["detector_boxes"]
    t = res.metrics["truth_boxes"]
    # the weak boxes were dropped, the false ones kept (one per frame)
    assert d["n_estimates"] == t["n_estimates"] + N_FRAMES
    assert d["n_matched_leaves"] == t["n_truth_leaves"] and d["n_false_positives"] == N_FRAMES
    # the same leaves are scored and counted with detector boxes as with truth boxes
    for k in ("n_truth_leaves", "n_excluded_far", "n_excluded_occluded", "n_estimates_on_excluded", "n_truth_segments"):
        assert d[k] == t[k], k
    assert res.metrics["recall"] == 1.0 and res.metrics["precision"] == pytest.approx(
        (d["n_matched_leaves"] + d["n_estimates_on_excluded"]) / d["n_estimates"]
    )
    assert res.metrics["rmse_deg_detector_boxes"] is not None and res.metrics["detector"] == str(weights)
    assert (res.tables["detector_boxes"].iou < 1.0).all() and (res.tables["detector_boxes"].iou > 0.5).all()
    rows = batch.run_sequential(batch.dataset_frames(field, "test"), batch.FusionStep(boxes=str(weights)))
    assert (rows.boxes_source == "detector").all() and set(rows.score.round(3)) == {0.9, 0.8}


def test_truth_box_field_rmse_within_four_degrees(tmp_path):
    """The truth-box accuracy goal on the quick field's first 12 frames (seed 2021, never used in
    training or tuning): RMSE <= 4 deg over every scored part (1.90 deg over 27 parts at the time of
    writing; 1.69 deg over 81 parts on notebook 06's 40 frames, docs/evaluation.md)."""
    root = synth.ensure_dataset(tmp_path / "field", n=12, seed=2021, split=(0, 12), progress=False)
    res = evaluate.synthetic_field_evaluation(root, n_frames=12, detector=False, progress=False, n_resamples=200)
    m = res.metrics
    assert m["synthetic"] is True and m["frames_failed_truth_boxes"] == 0
    assert m["n_segments_truth_boxes"] >= 20 and m["segment_recall_truth_boxes"] >= 0.9
    assert m["rmse_deg_truth_boxes"] <= 4.0
    # the goal lets each part take the nearest of its leaf's angles; paired only with the k heaviest
    # (what a user reading the main angles gets) the same frames give 12.78 deg (docs/evaluation.md):
    # a floor of what is reached, not a goal
    heavy = evaluate.synthetic_field_evaluation(root, n_frames=12, detector=False, progress=False, n_resamples=200,
                                                pairing="heaviest").metrics
    assert heavy["n_segments_truth_boxes"] == m["n_segments_truth_boxes"]
    assert m["rmse_deg_truth_boxes"] < heavy["rmse_deg_truth_boxes"] <= 14.0
    # the default run gives the heaviest pairing's figure too, from its own estimates: the same number
    assert m["rmse_deg_truth_boxes_heaviest"] == pytest.approx(heavy["rmse_deg_truth_boxes"], abs=1e-12)
    assert heavy["rmse_deg_truth_boxes_heaviest"] == heavy["rmse_deg_truth_boxes"]
    assert m["rmse_deg_detector_boxes_heaviest"] is None  # detector=False
