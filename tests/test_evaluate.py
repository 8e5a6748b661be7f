"""Field evaluation: Table 5.1 metrics, bootstrap, Bland-Altman, matching to truth."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from leafkit import cli, evaluate
from leafkit.errors import FileFormatError, InvalidParameter

# ------------------------------------------------------------------ Table 5.1


def test_table_5_1_rows_as_printed_in_the_thesis():
    df = evaluate.load_table_5_1()
    assert len(df) == 46
    assert df["leaf"].nunique() == 24
    assert list(df["leaf"].unique()) == list(range(1, 25))
    # first row, the rows either side of the page break and the last row
    assert df.iloc[0].tolist() == [1, 2.60, 6.73]
    assert df.iloc[42].tolist() == [22, 126.25, 111.06]
    assert df.iloc[43].tolist() == [23, 1.85, 8.51]
    assert df.iloc[45].tolist() == [24, 19.75, 17.72]
    # the thesis: 46 angles from 24 leaves, all rolling angles in 0..180
    assert df[["measured_deg", "computed_deg"]].stack().between(0, 180).all()


def test_table_5_1_cell_by_cell_against_the_thesis_text(thesis_text):
    """Every row of Table 5.1 read from the thesis's own text (its two pages), not from leafkit's copy."""
    import re

    start = thesis_text.index("Table 5.1: The experimental result of leaf re")
    block = thesis_text[start:thesis_text.index("RMSE", start)]
    rows = [(int(a), float(b), float(c)) for a, b, c in re.findall(r"^(\d+)\t([\d.]+)\t([\d.]+)\s*$", block, re.M)]
    assert len(rows) == 46
    df = evaluate.load_table_5_1()
    assert list(df.itertuples(index=False, name=None)) == rows
    # and the RMSE line under it, as printed
    assert re.search(r"RMSE\s+6\.53", thesis_text[start:])


def test_table_5_1_rmse_matches_thesis_and_sklearn():
    from sklearn.metrics import mean_absolute_error, mean_squared_error

    s = evaluate.table_5_1_summary(n_resamples=500)
    df = evaluate.load_table_5_1()
    ref_rmse = float(np.sqrt(mean_squared_error(df.measured_deg, df.computed_deg)))
    assert s["n"] == 46
    assert s["rmse_deg"] == pytest.approx(6.5327, abs=5e-5)
    assert s["rmse_deg"] == pytest.approx(ref_rmse, abs=5e-5)
    assert round(s["rmse_deg"], 2) == evaluate.THESIS_RMSE_TABLE_DEG  # the table's printed 6.53
    assert s["mae_deg"] == pytest.approx(mean_absolute_error(df.measured_deg, df.computed_deg), abs=5e-5)
    assert s["bias_deg"] == pytest.approx((df.computed_deg - df.measured_deg).mean(), abs=5e-5)
    # the conclusion's 6.5535 does not follow from the rows: reported, not hidden
    assert len(s["discrepancies"]) == 1 and "6.5535" in s["discrepancies"][0]
    lo, hi = s["ci95"]["rmse_deg"]
    assert lo < s["rmse_deg"] < hi
    assert s["synthetic"] is False


def test_cli_table_json(capsys):
    assert cli.main(["evaluate", "table-5-1", "--json", "--resamples", "500"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n"] == 46 and out["rmse_deg"] == 6.5327
    assert set(out["ci95"]) == {"rmse_deg", "mae_deg", "bias_deg"}
    assert out["thesis"]["rmse_conclusion_deg"] == 6.5535


def test_cli_table_text_and_bad_file(capsys, tmp_path):
    assert cli.main(["evaluate", "table-5-1", "--resamples", "500"]) == 0
    text = capsys.readouterr().out
    assert "6.5327" in text and "discrepancy" in text
    bad = tmp_path / "t.csv"
    bad.write_text("a,b\n1,2\n")
    assert cli.main(["evaluate", "table-5-1", "--csv", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "expected columns" in err


def test_load_table_rejects_empty_cells(tmp_path):
    bad = tmp_path / "t.csv"
    bad.write_text("leaf,measured_deg,computed_deg\n1,2.0,\n")
    with pytest.raises(FileFormatError, match="t.csv"):
        evaluate.load_table_5_1(bad)


# ------------------------------------------------------------------ metrics


def test_metrics_small_case_by_hand():
    m, c = [10.0, 20.0, 30.0], [12.0, 17.0, 30.0]  # errors +2, -3, 0
    assert evaluate.rmse(m, c) == pytest.approx(np.sqrt(13 / 3))
    assert evaluate.mae(m, c) == pytest.approx(5 / 3)
    assert evaluate.bias(m, c) == pytest.approx(-1 / 3)
    ba = evaluate.bland_altman(m, c)
    sd = np.std([2, -3, 0], ddof=1)
    assert ba.sd_deg == pytest.approx(sd)
    assert ba.loa_low_deg == pytest.approx(-1 / 3 - 1.96 * sd)
    assert ba.loa_high_deg == pytest.approx(-1 / 3 + 1.96 * sd)
    np.testing.assert_allclose(ba.mean, [11, 18.5, 30])
    assert evaluate.bland_altman(m, c, z=1.0).loa_high_deg == pytest.approx(-1 / 3 + sd)
    for z in (-1.96, 0, float("nan"), "2"):  # -1.96 swapped the limits, NaN gave NaN limits
        with pytest.raises(InvalidParameter, match="z .*must be a number > 0"):
            evaluate.bland_altman(m, c, z=z)


def test_batch_rows_without_the_batch_columns():
    assert evaluate.estimates_from_rows([]) == {}  # a batch that wrote nothing: no frames (a KeyError before)
    with pytest.raises(InvalidParameter, match="missing box_index, box"):
        evaluate.estimates_from_rows([{"frame": "a", "angles_deg": [], "weights": [], "status": "ok"}])


def test_metric_input_errors_name_the_input():
    with pytest.raises(InvalidParameter, match="same length"):
        evaluate.rmse([1, 2], [1])
    with pytest.raises(InvalidParameter, match="finite"):
        evaluate.mae([1, np.nan], [1, 2])
    with pytest.raises(InvalidParameter, match="statistic"):
        evaluate.bootstrap_ci([1, 2], [1, 2], "median")


def test_bootstrap_seeded_and_sensible():
    rng = np.random.default_rng(3)
    m = rng.uniform(20, 160, 60)
    c = m + rng.normal(0, 5, 60)  # stays inside 0..180, as rolling angles do
    a = evaluate.bootstrap_ci(m, c, n_resamples=1000, seed=7)
    b = evaluate.bootstrap_ci(m, c, n_resamples=1000, seed=7)
    d = evaluate.bootstrap_ci(m, c, n_resamples=1000, seed=8)
    assert a == b and a != d
    r = evaluate.rmse(m, c)
    assert a[0] < r < a[1]
    # the noise sd is 5, the interval brackets it and is not absurdly wide
    assert a[0] < 5.0 < a[1] and a[1] - a[0] < 3.0
    # resampling whole groups of strongly correlated pairs gives a wider interval than pairs
    groups = np.repeat(np.arange(12), 5)
    c2 = m + np.repeat(rng.normal(0, 5, 12), 5)
    pairs = evaluate.bootstrap_ci(m, c2, "bias_deg", n_resamples=1000, seed=1)
    clusters = evaluate.bootstrap_ci(m, c2, "bias_deg", n_resamples=1000, seed=1, groups=groups)
    assert clusters[1] - clusters[0] > 1.5 * (pairs[1] - pairs[0])


# ------------------------------------------------------------------ box IoU and matching


def _raster_iou(a, b):
    """Independent reference: count integer pixels of two integer boxes."""
    grid = np.zeros((2, 40, 40), bool)
    for k, (x1, y1, x2, y2) in enumerate((a, b)):
        grid[k, y1:y2, x1:x2] = True
    inter = np.logical_and(grid[0], grid[1]).sum()
    union = np.logical_or(grid[0], grid[1]).sum()
    return inter / union if union else 0.0


_int_box = st.tuples(st.integers(0, 30), st.integers(0, 30), st.integers(1, 9), st.integers(1, 9)).map(
    lambda t: (t[0], t[1], t[0] + t[2], t[1] + t[3])
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_int_box, min_size=1, max_size=4), st.lists(_int_box, min_size=1, max_size=4))
def test_box_iou_matches_pixel_count(a, b):
    iou = evaluate.box_iou(a, b)
    ref = np.array([[_raster_iou(p, q) for q in b] for p in a])
    np.testing.assert_allclose(iou, ref, atol=1e-12)


def test_box_iou_rejects_bad_shape():
    with pytest.raises(InvalidParameter, match=r"boxes a.*\(N, 4\)"):
        evaluate.box_iou([[0, 0, 1]], [[0, 0, 1, 1]])


def test_match_boxes_prefers_total_iou_and_counts_leftovers():
    truth = [[0, 0, 10, 10], [20, 0, 30, 10], [50, 50, 60, 60]]
    pred = [[21, 0, 31, 10], [1, 0, 11, 10], [100, 100, 110, 110]]
    m = evaluate.match_boxes(pred, truth, 0.5)
    assert sorted(map(tuple, m.pairs.tolist())) == [(0, 1), (1, 0)]
    assert m.unmatched_a.tolist() == [2]  # a false positive, counted
    assert m.unmatched_b.tolist() == [2]  # a missed leaf, counted
    # a greedy matcher would take the single best pair; the optimum maximises the sum
    truth = [[0, 0, 10, 10], [4, 0, 14, 10]]
    pred = [[2, 0, 12, 10], [5, 0, 15, 10]]
    m = evaluate.match_boxes(pred, truth, 0.1)
    iou = evaluate.box_iou(pred, truth)
    best = max(iou[0, p[0]] + iou[1, p[1]] for p in itertools.permutations(range(2)))
    assert m.scores.sum() == pytest.approx(best)


def test_match_boxes_threshold_and_empty():
    m = evaluate.match_boxes([[0, 0, 10, 10]], [[5, 0, 15, 10]], 0.5)  # IoU 1/3
    assert len(m.pairs) == 0 and m.unmatched_a.tolist() == [0] and m.unmatched_b.tolist() == [0]
    m = evaluate.match_boxes(np.zeros((0, 4)), [[0, 0, 1, 1]])
    assert len(m.pairs) == 0 and m.unmatched_b.tolist() == [0]
    with pytest.raises(InvalidParameter, match="iou_threshold"):
        evaluate.match_boxes([[0, 0, 1, 1]], [[0, 0, 1, 1]], 1.5)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0, 180), min_size=0, max_size=4),
    st.lists(st.floats(0, 180), min_size=0, max_size=4),
)
def test_match_angles_is_optimal(est, truth):
    m = evaluate.match_angles(est, truth)
    k = min(len(est), len(truth))
    assert len(m.pairs) == k
    assert len(m.unmatched_a) == len(est) - k and len(m.unmatched_b) == len(truth) - k
    if k:
        small, big = (est, truth) if len(est) <= len(truth) else (truth, est)
        best = min(
            sum(abs(small[i] - big[j]) for i, j in enumerate(perm))
            for perm in itertools.permutations(range(len(big)), len(small))
        )
        assert m.scores.sum() == pytest.approx(best, abs=1e-9)


def test_match_angles_gate():
    m = evaluate.match_angles([10, 90], [12, 170], max_error_deg=20)
    assert m.pairs.tolist() == [[0, 0]]
    assert m.unmatched_a.tolist() == [1] and m.unmatched_b.tolist() == [1]


def _truth():
    return {
        "synthetic": True,
        "leaves": [
            {
                "box": [0, 0, 10, 10],
                "target": True,
                "segments": [{"rolling_angle_deg": 20.0}, {"rolling_angle_deg": 60.0}],
            },
            {"box": [20, 0, 30, 10], "target": True, "segments": [{"rolling_angle_deg": 100.0}]},
            {"box": [40, 0, 50, 10], "target": True, "segments": [{"rolling_angle_deg": 5.0}]},
            {"box": [60, 0, 70, 10], "target": False, "segments": [{"rolling_angle_deg": 150.0}]},
        ],
    }


def test_match_frame_counts_everything():
    boxes = [[0, 0, 10, 10], [20, 0, 30, 10], [80, 80, 90, 90], [60, 0, 70, 10]]
    est = [
        {"angles_deg": [58.0, 23.0, 90.0], "status": "ok"},  # one extra mode
        {"angles_deg": [], "status": "no_points"},  # fusion failed in this box
        {"angles_deg": [40.0], "status": "ok"},  # nothing there: false positive
        {"angles_deg": [149.0], "status": "ok"},  # a non-target leaf: not a target, so a false positive
    ]
    fm = evaluate.match_frame(est, boxes, _truth(), frame="f0")
    assert fm.n_truth_leaves == 3 and fm.n_estimates == 4
    assert fm.n_matched_leaves == 2 and fm.n_missed_leaves == 1 and fm.n_false_positives == 2
    assert fm.n_failed_estimates == 1
    assert fm.n_truth_segments == 4 and fm.n_matched_segments == 2 and fm.n_extra_angles == 1
    pairs = sorted((r["truth_deg"], r["computed_deg"]) for r in fm.rows)
    assert pairs == [(20.0, 23.0), (60.0, 58.0)]
    table, met = evaluate.summarize_matches([fm, fm], n_resamples=200)
    assert list(table.leaf.unique()) == [1]  # same frame name twice -> same leaf key
    assert met["n_segments"] == 4 and met["recall"] == pytest.approx(2 / 3)
    assert met["segment_recall"] == pytest.approx(0.5)
    assert met["precision"] == pytest.approx(0.5)
    assert met["rmse_deg"] == pytest.approx(np.sqrt((9 + 4) / 2))
    fm2 = evaluate.match_frame(est, boxes, _truth(), frame="f0", targets_only=False)
    assert fm2.n_truth_leaves == 4 and fm2.n_matched_segments == 3


def test_match_frame_input_errors():
    with pytest.raises(InvalidParameter, match="one per box"):
        evaluate.match_frame([], [[0, 0, 1, 1]], _truth())
    with pytest.raises(FileFormatError, match="truth: leaf 0"):
        evaluate.match_frame([], np.zeros((0, 4)), {"leaves": [{"box": [0, 0, 1, 1]}]})
    # what leaked a ValueError, KeyError or TypeError from inside, or read "false" as true
    for leaf, needle in (({"box": [0, 10, 10], "segments": []}, "'box' must be 4 finite numbers"),
                         ({"box": [0, 0, 1, 1], "segments": [{"n_pixels": 5}]}, "segment 0: expected a finite 'rolling_angle_deg'"),
                         ({"box": [0, 0, 1, 1], "segments": None}, "'segments' must be a list"),
                         ({"box": [0, 0, 1, 1], "segments": [], "target": "false"}, "'target' must be true or false")):
        with pytest.raises(FileFormatError, match="frame f: truth: leaf 0[:,] " + needle):
            evaluate.match_frame([], np.zeros((0, 4)), {"leaves": [leaf]}, frame="f")
    # a box as a numpy row (a truth built in Python) is a box: the leaf is scored (and missed)
    leaf = {"box": np.array([0, 0, 10, 10.0]), "segments": [{"rolling_angle_deg": 20.0, "n_pixels": 50}]}
    fm = evaluate.match_frame([], np.zeros((0, 4)), {"leaves": [leaf]})
    assert fm.n_truth_leaves == 1 and fm.rows == []


def test_summary_of_nothing_matched():
    fm = evaluate.match_frame([], np.zeros((0, 4)), _truth(), frame="x")
    table, met = evaluate.summarize_matches([fm])
    assert len(table) == 0 and met["rmse_deg"] is None and met["recall"] == 0.0
    assert met["n_missed_leaves"] == 3


def test_hidden_segments_are_counted_not_evaluated():
    truth = {
        "leaves": [
            {
                "box": [0, 0, 10, 10],
                "target": True,
                "segments": [
                    {"index": 0, "rolling_angle_deg": 30.0, "n_pixels": 5},  # hidden behind another leaf
                    {"index": 1, "rolling_angle_deg": 90.0, "n_pixels": 400},
                ],
            }
        ]
    }
    est = [{"angles_deg": [35.0], "status": "ok"}]
    all_segments = evaluate.match_frame(est, [[0, 0, 10, 10]], truth)
    assert all_segments.rows[0]["truth_deg"] == 30.0  # nearest angle wins without visibility
    seen = evaluate.match_frame(est, [[0, 0, 10, 10]], truth, min_segment_pixels=50)
    assert seen.n_truth_segments == 1 and seen.n_hidden_segments == 1
    assert seen.rows[0]["truth_deg"] == 90.0 and seen.rows[0]["segment"] == 1


def test_minor_components_are_counted_not_matched():
    truth = {
        "leaves": [{"box": [0, 0, 10, 10], "segments": [{"rolling_angle_deg": 50.0}, {"rolling_angle_deg": 90.0}]}]
    }
    est = [{"angles_deg": [52.0, 88.0, 120.0], "weights": [0.6, 0.05, 0.35], "status": "ok"}]
    fm = evaluate.match_frame(est, [[0, 0, 10, 10]], truth, min_weight=0.1)
    assert fm.n_minor_angles == 1 and fm.n_extra_angles == 0 and fm.n_matched_segments == 2
    assert sorted((r["truth_deg"], r["computed_deg"]) for r in fm.rows) == [(50.0, 52.0), (90.0, 120.0)]
    every = evaluate.match_frame(est, [[0, 0, 10, 10]], truth)
    assert every.n_minor_angles == 0 and every.n_extra_angles == 1
    assert sorted((r["truth_deg"], r["computed_deg"]) for r in every.rows) == [(50.0, 52.0), (90.0, 88.0)]


def test_far_and_occluded_leaves_are_counted_not_scored():
    seg = [{"index": 0, "rolling_angle_deg": 30.0, "n_pixels": 900}]
    truth = {
        "leaves": [
            {"box": [0, 0, 10, 10], "target": True, "distance_m": 0.5, "visible_fraction": 0.9, "segments": seg},
            {"box": [20, 0, 30, 10], "target": True, "distance_m": 1.2, "visible_fraction": 1.0, "segments": seg},
            {"box": [40, 0, 50, 10], "target": True, "distance_m": 0.6, "visible_fraction": 0.5, "segments": seg},
            {"box": [60, 0, 70, 10], "target": True, "distance_m": None, "visible_fraction": 0.0, "segments": seg},
        ]
    }
    boxes = [[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10], [90, 90, 99, 99]]
    est = [{"angles_deg": [31.0], "status": "ok"}, {"angles_deg": [95.0], "status": "ok"},
           {"angles_deg": [80.0], "status": "ok"}, {"angles_deg": [10.0], "status": "ok"}]  # fmt: skip
    fm = evaluate.match_frame(est, boxes, truth, max_distance_m=0.8, min_visible_fraction=0.8)
    # only the near, visible leaf is scored; the far one (and the one of unknown distance) and the
    # occluded one are counted; boxes on them are neither matches nor false positives
    assert [(r["truth_deg"], r["computed_deg"]) for r in fm.rows] == [(30.0, 31.0)]
    assert fm.n_truth_leaves == 1 and fm.n_matched_leaves == 1 and fm.n_missed_leaves == 0
    assert fm.n_excluded_far == 2 and fm.n_excluded_occluded == 1 and fm.n_estimates_on_excluded == 2
    assert fm.n_false_positives == 1 and fm.n_truth_segments == 1
    _, met = evaluate.summarize_matches([fm], n_resamples=200)
    assert met["recall"] == 1.0 and met["recall_all_targets"] == pytest.approx(3 / 4)
    assert met["precision"] == pytest.approx(3 / 4) and met["n_excluded_leaves"] == 3
    # without a rule every target leaf is scored (the defaults of match_frame)
    every = evaluate.match_frame(est, boxes, truth)
    assert every.n_truth_leaves == 4 and every.n_matched_segments == 3 and every.n_excluded_far == 0
    assert evaluate.leaf_exclusion(truth["leaves"][1], 0.8, 0.8) == "far"
    assert evaluate.leaf_exclusion(truth["leaves"][2], 0.8, 0.8) == "occluded"
    assert evaluate.leaf_exclusion(truth["leaves"][0], 0.8, 0.8) is None


def test_pairing_with_the_heaviest_means_only():
    truth = {"leaves": [{"box": [0, 0, 10, 10], "segments": [{"rolling_angle_deg": 30.0}]}]}
    # a heavy mean far from the part and a light one right on it
    est = [{"angles_deg": [31.0, 80.0, 120.0], "weights": [0.1, 0.6, 0.3], "status": "ok"}]
    every = evaluate.match_frame(est, [[0, 0, 10, 10]], truth)
    assert [r["computed_deg"] for r in every.rows] == [31.0] and every.n_extra_angles == 2
    heavy = evaluate.match_frame(est, [[0, 0, 10, 10]], truth, pairing="heaviest")
    assert [r["computed_deg"] for r in heavy.rows] == [80.0] and heavy.n_extra_angles == 2
    with pytest.raises(InvalidParameter, match="pairing"):
        evaluate.match_frame(est, [[0, 0, 10, 10]], truth, pairing="best")


def test_match_angles_does_not_depend_on_input_order():
    # two estimates below two truths: either pairing has total |difference| 120; the order-preserving
    # one (smallest sum of squares) is taken whatever the order of the inputs
    for est, truth in [([10.0, 20.0], [70.0, 80.0]), ([20.0, 10.0], [70.0, 80.0]), ([10.0, 20.0], [80.0, 70.0])]:
        m = evaluate.match_angles(est, truth)
        assert sorted((est[a], truth[b]) for a, b in m.pairs) == [(10.0, 70.0), (20.0, 80.0)]
        assert m.scores.sum() == pytest.approx(120.0)
    # with more estimates than truths the chosen subset is the L1-optimal one
    m = evaluate.match_angles([5.0, 31.0, 90.0], [30.0])
    assert m.pairs.tolist() == [[1, 0]]


def test_parts_a_few_degrees_apart_are_one_part_and_edge_on_parts_are_counted():
    segs = [
        {"index": 0, "rolling_angle_deg": 20.0, "n_pixels": 300, "view_angle_deg": 30.0},
        {"index": 1, "rolling_angle_deg": 24.0, "n_pixels": 900, "view_angle_deg": 40.0},  # chains with 0 and 2
        {"index": 2, "rolling_angle_deg": 29.0, "n_pixels": 600, "view_angle_deg": 50.0},
        {"index": 3, "rolling_angle_deg": 60.0, "n_pixels": 800, "view_angle_deg": 80.0},  # edge-on
        {"index": 4, "rolling_angle_deg": 90.0, "n_pixels": 0, "view_angle_deg": 10.0},  # not seen at all
    ]
    parts = evaluate.merge_parts([s for s in segs if s["n_pixels"] > 0], 6.0)
    assert [p["index"] for p in parts] == [1, 3] and parts[0]["merged"] == [0, 1, 2]
    assert parts[0]["n_pixels"] == 1800
    assert parts[0]["rolling_angle_deg"] == pytest.approx((20 * 300 + 24 * 900 + 29 * 600) / 1800)
    assert evaluate.merge_parts(segs[:3], 0.0) == [{**s, "merged": [s["index"]]} for s in segs[:3]]
    truth = {"leaves": [{"box": [0, 0, 10, 10], "target": True, "segments": segs}]}
    est = [{"angles_deg": [25.0, 61.0], "status": "ok"}]
    fm = evaluate.match_frame(est, [[0, 0, 10, 10]], truth, min_segment_pixels=400, merge_within_deg=6.0,
                              max_view_deg=75.0)  # fmt: skip
    assert [(r["segment"], r["computed_deg"]) for r in fm.rows] == [(1, 25.0)]
    assert fm.n_truth_segments == 1 and fm.n_merged_segments == 2 and fm.n_edge_on_segments == 1
    assert fm.n_hidden_segments == 1 and fm.n_extra_angles == 1
    assert fm.n_truth_segments + fm.n_merged_segments + fm.n_edge_on_segments + fm.n_hidden_segments == len(segs)
    plain = evaluate.match_frame(est, [[0, 0, 10, 10]], truth, min_segment_pixels=400)
    assert plain.n_truth_segments == 3 and plain.n_hidden_segments == 2  # 20 deg (300 px) and 90 deg (0 px)


def test_angles_must_be_one_dimensional_rolling_angles_in_degrees():
    m = np.array([10.0, 20.0, 30.0, 40.0])
    with pytest.raises(InvalidParameter, match="must be 1-D"):
        evaluate.rmse(m.reshape(2, 2), m.reshape(2, 2).T)  # flattened, these would pair the wrong angles
    with pytest.raises(InvalidParameter, match=r"computed angles must be rolling angles in degrees, 0..180"):
        evaluate.rmse(m, np.radians(m) - 1)
    with pytest.raises(InvalidParameter, match=r"measured angles .* from -390 to -360"):
        evaluate.rmse(m - 400, m)
    assert evaluate.rmse(m, m + 1) == pytest.approx(1.0)


def test_angles_that_look_like_radians_are_flagged():
    deg = np.array([12.0, 25.0, 40.0, 8.0, 61.0])
    with pytest.warns(UserWarning, match="radians"):
        evaluate.rmse(np.radians(deg), deg)  # the hand measurements typed in radians
    with pytest.warns(UserWarning, match="truth angles lie within"):
        evaluate.match_angles(deg, np.radians(deg))
    with pytest.raises(InvalidParameter, match="estimated angles must be rolling angles in degrees"):
        evaluate.match_angles([200.0], [20.0])
    # four angles, or angles past pi, are taken as they are: no warning
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert evaluate.rmse(np.radians(deg[:4]), np.radians(deg[:4])) == 0.0
        assert evaluate.match_angles(deg, deg).pairs.shape[0] == 5


# ------------------------------------------------------------------ a field team's own table


def _reference_rows():
    """The rows of data/table_5_1.csv read with the csv module alone (independent of the loader)."""
    import csv

    from leafkit import paths

    lines = [ln for ln in paths.data_file("table_5_1.csv").read_text().splitlines() if not ln.startswith("#")]
    rows = list(csv.reader(lines))
    assert rows[0] == ["leaf", "measured_deg", "computed_deg"]
    return [(int(a), float(b), float(c)) for a, b, c in rows[1:]]


def _as_tuples(df):
    return [(int(a), float(b), float(c)) for a, b, c in df[["leaf", "measured_deg", "computed_deg"]].values]


def _team_tables():
    rows = _reference_rows()
    fmt = [(str(a), f"{b:.2f}", f"{c:.2f}") for a, b, c in rows]
    return {
        "columns in another order": "measured_deg,computed_deg,leaf\n" + "".join(f"{b},{c},{a}\n" for a, b, c in fmt),
        "an extra column first": "plot,leaf,measured_deg,computed_deg\n"
        + "".join(f"P1,{a},{b},{c}\n" for a, b, c in fmt),
        "spaces and capitals in the header": " Leaf , Measured_deg ,COMPUTED_DEG \n"
        + "".join(f"{a}, {b} , {c}\n" for a, b, c in fmt),
        "units in the header": "leaf,measured_deg (°),computed_deg [deg]\n"
        + "".join(f"{a},{b},{c}\n" for a, b, c in fmt),
        "semicolons and decimal commas": "leaf;measured_deg;computed_deg\n"
        + "".join(f"{a};{b.replace('.', ',')};{c.replace('.', ',')}\n" for a, b, c in fmt),
        "tabs": "leaf\tmeasured_deg\tcomputed_deg\n" + "".join(f"{a}\t{b}\t{c}\n" for a, b, c in fmt),
        "a BOM and Windows line endings": "\ufeffleaf,measured_deg,computed_deg\r\n"
        + "".join(f"{a},{b},{c}\r\n" for a, b, c in fmt),
        "emptied spreadsheet rows and comments": "# plot 3, July\nleaf,measured_deg,computed_deg\n"
        + "".join(f"{a},{b},{c}\n,,\n# re-measured\n\n" for a, b, c in fmt),
        "degree signs in the cells": "leaf,measured_deg,computed_deg\n"
        + "".join(f"{a},{b}°,{c} °\n" for a, b, c in fmt),
    }


@pytest.mark.parametrize("kind", list(_team_tables()))
def test_a_team_table_in_another_layout_reads_as_the_same_rows(tmp_path, kind):
    p = tmp_path / "ours.csv"
    p.write_bytes(_team_tables()[kind].encode("utf-8"))
    assert _as_tuples(evaluate.load_table_5_1(p)) == _reference_rows()
    s = evaluate.table_5_1_summary(p, n_resamples=200)
    assert s["n"] == 46 and s["n_leaves"] == 24 and s["rmse_deg"] == pytest.approx(6.5327, abs=5e-5)


@pytest.mark.parametrize(
    "body, why",
    [
        # a spreadsheet's decimal commas in a comma-separated file: 5 fields, not the rows 1 / 2,60 / 6,73
        (
            "1,2,60,6,73\n2,11,30,13,04\n",
            "row 1 (line 2): expected 3 fields separated by ',' as in the header, found 5",
        ),
        ("1,2.60,6,73\n", "row 1 (line 2): expected 3 fields separated by ',' as in the header, found 4"),
        ("1,2.60,6.73,\n", "found 4"),  # a trailing comma: not shifted into the wrong columns
        ("1,2.60,6.73\n2,11.30\n", "row 2 (line 3), column 'computed_deg': expected 3 fields"),
        ("1,2.60,6.73\n2,-3,13.04\n", "row 2 (line 3), column 'measured_deg': expected a rolling angle in degrees"),
        (
            "1,2.60,190\n",
            "row 1 (line 2), column 'computed_deg': expected a rolling angle in degrees, 0..180, found '190'",
        ),
        ("1,1_0,6.73\n", "expected a number, found '1_0'"),
        ('1,"1,000.5",6.73\n', "expected a number, found '1,000.5'"),
    ],
)
def test_a_team_table_that_cannot_be_read_as_is_names_row_line_and_column(tmp_path, capsys, body, why):
    p = tmp_path / "ours.csv"
    p.write_text("leaf,measured_deg,computed_deg\n" + body)
    with pytest.raises(FileFormatError) as exc:
        evaluate.load_table_5_1(p)
    assert str(p) in str(exc.value) and why in str(exc.value)
    assert cli.main(["evaluate", "table-5-1", "--csv", str(p), "--resamples", "200"]) == 2
    err = capsys.readouterr().err
    assert why in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "data, why",
    [
        (b"leaf,measured_deg,computed_deg,measured_deg\n1,2,3,4\n", "column 'measured_deg' appears 2 times"),
        ("leaf,measured_deg,computed_deg,note\n1,2,3,feuille é\n".encode("latin-1"), "expected UTF-8 text"),
        (b"", "found no lines"),
        (b"# only a comment\n\n", "found no lines"),
        (b"leaf,measured_deg,computed_deg\n", "found none"),
        (b"leaf;measured;computed\n1;2;3\n", "missing ['measured_deg', 'computed_deg']"),
    ],
)
def test_a_team_table_header_and_encoding_are_checked(tmp_path, data, why):
    p = tmp_path / "ours.csv"
    p.write_bytes(data)
    with pytest.raises(FileFormatError, match="ours.csv") as exc:
        evaluate.load_table_5_1(p)
    assert why in str(exc.value)


def test_a_folder_as_table_is_refused(tmp_path):
    with pytest.raises(FileFormatError, match="found a folder"):
        evaluate.load_table_5_1(tmp_path)


def test_one_leaf_one_row_and_zero_error_tables(tmp_path, capsys):
    import warnings

    one_leaf = tmp_path / "one_leaf.csv"
    one_leaf.write_text("leaf,measured_deg,computed_deg\n1,2.60,6.73\n1,18.15,18.10\n1,36.00,37.74\n")
    s = evaluate.table_5_1_summary(one_leaf, n_resamples=200)
    d = np.array([6.73 - 2.60, 18.10 - 18.15, 37.74 - 36.00])
    assert s["n"] == 3 and s["n_leaves"] == 1
    assert s["rmse_deg"] == pytest.approx(np.sqrt(np.mean(d**2)), abs=5e-5)
    assert set(s["ci95"]) == {"rmse_deg", "mae_deg", "bias_deg"}  # pairs can still be resampled
    assert s["ci95_by_leaf"] == {} and "at least 2 leaves" in s["ci95_by_leaf_method"]
    assert cli.main(["evaluate", "table-5-1", "--csv", str(one_leaf), "--resamples", "200"]) == 0
    assert "3 rolling angles of 1 leaf" in capsys.readouterr().out

    one_row = tmp_path / "one_row.csv"
    one_row.write_text("leaf,measured_deg,computed_deg\n7,20.0,23.5\n")
    s = evaluate.table_5_1_summary(one_row, n_resamples=200)
    assert (s["n"], s["rmse_deg"], s["bias_deg"], s["ci95"], s["bland_altman"]) == (1, 3.5, 3.5, {}, {})
    assert cli.main(["evaluate", "table-5-1", "--csv", str(one_row), "--resamples", "200"]) == 0
    out = capsys.readouterr().out
    assert "RMSE    3.5000" in out and "n/a" in out

    same = tmp_path / "same.csv"
    same.write_text(
        "leaf,measured_deg,computed_deg\n" + "".join(f"{i // 2 + 1},{10 + i},{10 + i}\n" for i in range(10))
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a degenerate BCa interval is handled, not warned about
        s = evaluate.table_5_1_summary(same, n_resamples=200)
    assert s["rmse_deg"] == s["mae_deg"] == s["bias_deg"] == 0.0
    assert s["ci95"]["rmse_deg"] == [0.0, 0.0] and s["ci95_by_leaf"]["bias_deg"] == [0.0, 0.0]
    assert s["bland_altman"]["loa_low_deg"] == s["bland_altman"]["loa_high_deg"] == 0.0
    assert "BCa undefined" in s["ci95_method"]  # the interval printed is the percentile one


def test_a_table_of_thousands_of_rows_is_read_whole(tmp_path):
    rng = np.random.default_rng(4)
    n = 3000
    leaf = np.arange(n) // 3 + 1
    m = rng.uniform(5, 170, n).round(2)
    c = np.clip(m + rng.normal(-2, 6, n), 0, 180).round(2)
    p = tmp_path / "big.csv"
    p.write_text(
        "leaf,measured_deg,computed_deg\r\n" + "".join(f"{a},{b:.2f},{x:.2f}\r\n" for a, b, x in zip(leaf, m, c))
    )
    s = evaluate.table_5_1_summary(p, n_resamples=100)
    assert s["n"] == n and s["n_leaves"] == n // 3
    assert s["rmse_deg"] == pytest.approx(float(np.sqrt(np.mean((c - m) ** 2))), abs=5e-5)
    assert s["bias_deg"] == pytest.approx(float(np.mean(c - m)), abs=5e-5)


def test_table_5_1_intervals_and_limits_against_independent_computations():
    """BCa on the differences (scipy, another seed), a leaf bootstrap by hand, Bland-Altman by definition."""
    from scipy import stats

    df = evaluate.load_table_5_1()
    d = (df.computed_deg - df.measured_deg).to_numpy()
    s = evaluate.table_5_1_summary(n_resamples=4000, seed=0)
    ref = stats.bootstrap(
        (d,), lambda x, axis=-1: np.sqrt(np.mean(x**2, axis=axis)), n_resamples=4000, method="BCa",
        rng=np.random.default_rng(123),
    ).confidence_interval  # fmt: skip
    assert s["ci95"]["rmse_deg"] == pytest.approx([ref.low, ref.high], abs=0.25)  # Monte Carlo error
    rng = np.random.default_rng(321)
    leaves = df.leaf.to_numpy()
    labels = np.unique(leaves)
    boot = [
        np.mean(d[np.concatenate([np.flatnonzero(leaves == k) for k in rng.choice(labels, labels.size)])])
        for _ in range(4000)
    ]
    assert s["ci95_by_leaf"]["bias_deg"] == pytest.approx(np.quantile(boot, [0.025, 0.975]), abs=0.25)
    sd = float(np.sqrt(np.sum((d - d.mean()) ** 2) / (d.size - 1)))
    ba = s["bland_altman"]
    assert ba["sd_deg"] == pytest.approx(sd, abs=5e-5)
    assert ba["loa_low_deg"] == pytest.approx(d.mean() - 1.96 * sd, abs=5e-5)
    assert ba["loa_high_deg"] == pytest.approx(d.mean() + 1.96 * sd, abs=5e-5)
    assert ba["n_outside_loa"] == int(np.sum(np.abs(d - d.mean()) > 1.96 * sd)) == 4


def test_interval_method_says_which_statistics_fell_back_to_percentile():
    """Errors of +-1: RMSE and MAE are 1 in every resample (BCa undefined, percentile used), the bias varies (BCa)."""
    from leafkit.evaluate import angle_metrics, bootstrap_ci

    m, c = [10, 20, 30, 40], [11, 19, 31, 39]
    assert bootstrap_ci(m, c, "rmse_deg", n_resamples=200, return_method=True)[2] == "percentile"
    assert bootstrap_ci(m, c, "bias_deg", n_resamples=200, return_method=True)[2] == "BCa"
    met = angle_metrics(m, c, n_resamples=200)
    assert met.ci95["rmse_deg"] == (1.0, 1.0)
    assert met.ci95_method.startswith("paired BCa (rmse_deg, mae_deg: percentile")
    assert angle_metrics(m, [12, 22, 31, 41], n_resamples=200).ci95_method.startswith("paired BCa bootstrap")
    assert angle_metrics([10], [12]).ci95_method.startswith("not computed")


def test_cli_prints_a_radians_warning_once_in_one_line(tmp_path, capsys):
    table = tmp_path / "mine.csv"
    table.write_text("leaf,measured_deg,computed_deg\n1,0.2,12\n2,0.4,24\n3,0.5,30\n4,0.1,5\n5,0.9,50\n")
    assert cli.main(["evaluate", "table-5-1", "--csv", str(table), "--resamples", "200"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["leafkit evaluate: warning: all 5 measured angles lie within 0..3.1416: radians? "
                   "leafkit's rolling angles are in degrees (0..180)"]
