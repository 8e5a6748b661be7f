"""End to end on rendered frames: synth -> boxes -> fusion -> matched against truth; batch == sequential."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from leafkit import batch, cli, evaluate

synth = pytest.importorskip("leafkit.synth")
pytest.importorskip("leafkit.fusion")


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    root = tmp_path_factory.mktemp("field") / "field_ds"
    return synth.ensure_dataset(root, n=2, seed=4242, split=(0, 2), progress=False)


@pytest.fixture(scope="module")
def truth_rows(field):
    return batch.run_sequential(batch.dataset_frames(field, "test"), batch.FusionStep(boxes="truth"))


def test_truth_boxes_end_to_end_counts_are_consistent(field, truth_rows):
    res = evaluate.synthetic_field_evaluation(field, split="test", n_frames=2, detector=False, progress=False)
    m = res.metrics
    tm = m["truth_boxes"]
    truths = [json.loads(p.read_text()) for p in sorted((field / "truth" / "test").glob("*.json"))]
    n_targets = sum(leaf["target"] for t in truths for leaf in t["leaves"])
    # truth boxes find every target leaf with IoU 1, and nothing else
    assert tm["n_truth_leaves"] == tm["n_estimates"] == tm["n_matched_leaves"] == n_targets > 0
    assert tm["n_false_positives"] == 0 and tm["n_missed_leaves"] == 0 and tm["recall"] == 1.0
    table = res.tables["truth_boxes"]
    assert (table.iou == 1.0).all() and len(table) == m["n_segments"] == tm["n_matched_segments"]
    # every visible truth segment is either matched or counted as not found; nothing vanishes
    visible = sum(
        sum(s["n_pixels"] >= evaluate.DEFAULT_MIN_SEGMENT_PIXELS for s in leaf["segments"])
        for t in truths
        for leaf in t["leaves"]
        if leaf["target"]
    )
    assert tm["n_truth_segments"] == visible and tm["n_matched_segments"] <= visible
    assert tm["segment_recall"] == pytest.approx(tm["n_matched_segments"] / visible)
    # the table's truth angles are the truth file's, and the RMSE is the table's
    ref = {
        (leaf["id"], s["index"]): s["rolling_angle_deg"]
        for t in truths
        for leaf in t["leaves"]
        for s in leaf["segments"]
    }
    assert set(np.round(table.truth_deg, 6)) <= {round(v, 6) for v in ref.values()}
    assert m["rmse_deg_truth_boxes"] == pytest.approx(float(np.sqrt(np.mean(table.error_deg**2))))
    assert m["synthetic"] is True and m["rmse_deg_detector_boxes"] is None
    assert m["detector_boxes_missing"].startswith("not requested")
    # the evaluation scores exactly the rows `leafkit batch` would write
    assert int((truth_rows.status == "ok").sum()) == tm["n_estimates"] - tm["n_failed_estimates"]


def test_batch_on_localcluster_equals_sequential_with_fusion(field, truth_rows, tmp_path):
    from distributed import Client, LocalCluster

    refs = batch.dataset_frames(field, "test")
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster,
        Client(cluster) as c,
    ):
        s = batch.run_batch(refs, batch.FusionStep(boxes="truth"), tmp_path / "rows", client=c, progress=False)
    got = batch.read_results(tmp_path / "rows")
    assert s.frames_processed == 2 and s.frames_failed == 0
    pd.testing.assert_frame_equal(got, truth_rows)
    assert (got.boxes_source == "truth").all() and got.score.isna().all()
    ok = got[got.status == "ok"]
    assert len(ok) and all(len(a) == len(w) == len(v) for a, w, v in zip(ok.angles_deg, ok.weights, ok.variances))
    assert all(abs(sum(w) - 1) < 1e-6 for w in ok.weights)
    assert all(((0 <= np.asarray(a)) & (np.asarray(a) <= 180)).all() for a in ok.angles_deg)
    empty = got[got.status == "empty"]
    assert empty.reason.notna().all()


def test_cli_synthetic_json(field, capsys):
    code = cli.main(["evaluate", "synthetic", "--dataset", str(field), "--frames", "1", "--no-detector", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["synthetic"] is True and out["n_frames"] == 1 and out["box_sources"] == ["truth_boxes"]
    assert out["rmse_deg_truth_boxes"] is not None and out["n_segments"] > 0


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

    def predict(self, rgb, conf_threshold=None):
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
        field, split="test", n_frames=2, detector=weights, score_threshold=0.5, progress=False, n_resamples=200
    )
    d = res.metrics["detector_boxes"]
    t = res.metrics["truth_boxes"]
    assert d["n_estimates"] == t["n_truth_leaves"] + 2  # the weak boxes were dropped, the false ones kept
    assert d["n_matched_leaves"] == t["n_truth_leaves"] and d["n_false_positives"] == 2
    assert res.metrics["recall"] == 1.0 and res.metrics["precision"] == pytest.approx(
        d["n_matched_leaves"] / d["n_estimates"]
    )
    assert res.metrics["rmse_deg_detector_boxes"] is not None and res.metrics["detector"] == str(weights)
    assert (res.tables["detector_boxes"].iou < 1.0).all() and (res.tables["detector_boxes"].iou > 0.5).all()
    rows = batch.run_sequential(batch.dataset_frames(field, "test"), batch.FusionStep(boxes=str(weights)))
    assert (rows.boxes_source == "detector").all() and set(rows.score.round(3)) == {0.9, 0.8}
