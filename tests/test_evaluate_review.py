"""Review of leafkit.evaluate: RMSE by hand, the angle matching against brute force, bootstrap seeds,
bad estimates named, and JSON keys that are there whatever was matched."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from leafkit import evaluate
from leafkit.errors import InvalidParameter


def _brute_total(est, truth):
    """Minimum total |difference| over every one-to-one pairing of the smaller list into the larger."""
    small, big = (est, truth) if len(est) <= len(truth) else (truth, est)
    if not len(small):
        return 0.0
    return min(
        sum(abs(small[i] - big[j]) for i, j in enumerate(perm))
        for perm in itertools.permutations(range(len(big)), len(small))
    )


def _value_pairs(est, truth, m):
    return sorted((float(est[a]), float(truth[b])) for a, b in m.pairs)


# --------------------------------------------------------------------------- metrics by hand


def test_rmse_mae_bias_by_hand():
    measured, computed = [10.0, 20.0, 30.0, 40.0], [12.0, 17.0, 30.0, 44.0]  # errors +2, -3, 0, +4
    assert evaluate.rmse(measured, computed) == pytest.approx(np.sqrt((4 + 9 + 0 + 16) / 4))
    assert evaluate.mae(measured, computed) == pytest.approx(9 / 4)
    assert evaluate.bias(measured, computed) == pytest.approx(3 / 4)
    # rolling angles are not periodic: 179 against 1 is a 178 degree error, not 2
    assert evaluate.rmse([1.0], [179.0]) == pytest.approx(178.0)
    assert evaluate.match_angles([179.0], [1.0, 170.0]).pairs.tolist() == [[0, 1]]


def test_paired_interval_is_scipy_bootstrap_bca():
    df = evaluate.load_table_5_1()
    m, c = df["measured_deg"].to_numpy(), df["computed_deg"].to_numpy()
    ref = stats.bootstrap(
        (m, c), lambda a, b, axis=-1: np.sqrt(np.mean((b - a) ** 2, axis=axis)), paired=True, vectorized=True,
        n_resamples=999, method="BCa", rng=np.random.default_rng(5),
    ).confidence_interval  # fmt: skip
    assert evaluate.bootstrap_ci(m, c, n_resamples=999, seed=5) == pytest.approx((ref.low, ref.high), abs=1e-12)


# --------------------------------------------------------------------------- matching


def test_exact_ties_do_not_depend_on_input_order():
    # a part at 30 between means at 20 and 40 (|difference| 10 and sum of squares 100 either way): before, the
    # mean listed first was taken, so the error's sign (the bias) depended on the order fusion listed them in
    cases = [([20.0, 40.0], [30.0]), ([128.0, 65.0, 2.0, 95.0], [80.0, 0.0]), ([10.0], [20.0, 30.0, 25.0, 0.0])]
    for est, truth in cases:
        seen = set()
        for pe in itertools.permutations(range(len(est))):
            for pt in itertools.permutations(range(len(truth))):
                e, t = [est[i] for i in pe], [truth[i] for i in pt]
                seen.add(tuple(_value_pairs(e, t, evaluate.match_angles(e, t))))
        assert len(seen) == 1, (est, truth, seen)


def test_matching_is_optimal_and_order_free_against_brute_force_with_many_ties():
    rng = np.random.default_rng(7)
    for _ in range(300):
        est = (rng.integers(0, 8, rng.integers(0, 5)) * 5.0).tolist()  # multiples of 5: ties everywhere
        truth = (rng.integers(0, 8, rng.integers(0, 5)) * 5.0).tolist()
        m = evaluate.match_angles(est, truth)
        k = min(len(est), len(truth))
        assert len(m.pairs) == k and len(m.unmatched_a) == len(est) - k and len(m.unmatched_b) == len(truth) - k
        assert m.scores.sum() == pytest.approx(_brute_total(est, truth), abs=1e-6)
        assert sorted(m.pairs[:, 0].tolist() + m.unmatched_a.tolist()) == list(range(len(est)))
        assert sorted(m.pairs[:, 1].tolist() + m.unmatched_b.tolist()) == list(range(len(truth)))
        pe, pt = rng.permutation(len(est)), rng.permutation(len(truth))
        e2, t2 = [est[i] for i in pe], [truth[i] for i in pt]
        assert _value_pairs(e2, t2, evaluate.match_angles(e2, t2)) == _value_pairs(est, truth, m)


def test_gate_pairs_as_many_angles_within_it_as_it_can():
    # the unconstrained optimum pairs 0-10, 10-20, 20-30 (all 10 apart) and a 5 degree gate then dropped all
    # three, although 10-10 and 20-20 match exactly
    m = evaluate.match_angles([0.0, 10.0, 20.0], [10.0, 20.0, 30.0], max_error_deg=5)
    assert m.pairs.tolist() == [[1, 0], [2, 1]] and m.scores.tolist() == [0.0, 0.0]
    assert m.unmatched_a.tolist() == [0] and m.unmatched_b.tolist() == [2]


def test_match_angles_refuses_what_it_would_mis_pair():
    with pytest.raises(InvalidParameter, match="1-D"):
        evaluate.match_angles([[10.0, 20.0], [30.0, 40.0]], [10.0])
    with pytest.raises(InvalidParameter, match="expected numbers"):
        evaluate.match_angles(["ten"], [10.0])
    with pytest.raises(InvalidParameter, match="max_error_deg"):
        evaluate.match_angles([10.0], [10.0], max_error_deg=float("nan"))


def _one_leaf_truth():
    segs = [
        {"index": 0, "rolling_angle_deg": 20.0, "n_pixels": 500},
        {"index": 1, "rolling_angle_deg": 60.0, "n_pixels": 500},
    ]
    return {"leaves": [{"box": [0, 0, 10, 10], "target": True, "segments": segs}]}


def test_bad_estimates_are_named_not_mis_paired():
    box = [[0, 0, 10, 10]]
    with pytest.raises(InvalidParameter, match=r"^frame f7, estimate 0: angles_deg must be finite"):
        evaluate.match_frame([{"angles_deg": [21.0, float("nan")], "status": "ok"}], box, _one_leaf_truth(), frame="f7")
    # weights not one per angle: the weight filter and "heaviest" used to be skipped silently
    est = [{"angles_deg": [21.0, 59.0, 100.0], "weights": [0.5, 0.5], "status": "ok"}]
    for kw in ({"min_weight": 0.1}, {"pairing": "heaviest"}):
        with pytest.raises(InvalidParameter, match="2 weights for 3 angles_deg"):
            evaluate.match_frame(est, box, _one_leaf_truth(), **kw)


# --------------------------------------------------------------------------- bootstrap arguments


def test_integral_float_seed_is_that_seed():
    m, c = [10.0, 20.0, 30.0, 40.0], [12.0, 25.0, 30.0, 41.0]
    assert evaluate.bootstrap_ci(m, c, seed=3.0, n_resamples=200) == evaluate.bootstrap_ci(
        m, c, seed=3, n_resamples=200
    )
    am = evaluate.angle_metrics(m, c, seed=3.0, n_resamples=200)
    assert am.ci95 == evaluate.angle_metrics(m, c, seed=3, n_resamples=200).ci95
    assert am.ci95_method.endswith("seed 3")
    s = evaluate.table_5_1_summary(seed=1.0, n_resamples=200)
    assert s["ci95"] == evaluate.table_5_1_summary(seed=1, n_resamples=200)["ci95"]


def test_bad_level_and_statistic_are_invalid_parameters():
    m, c = [10.0, 20.0, 30.0], [12.0, 25.0, 30.0]
    for level in ("0.9", None, True, 1.0, float("nan")):
        with pytest.raises(InvalidParameter, match="level"):
            evaluate.bootstrap_ci(m, c, level=level)
    with pytest.raises(InvalidParameter, match="statistic"):
        evaluate.bootstrap_ci(m, c, statistic=["rmse_deg"])


# --------------------------------------------------------------------------- JSON keys


def test_summary_has_the_same_keys_whether_or_not_an_angle_was_matched():
    truth = _one_leaf_truth()
    box = [[0, 0, 10, 10]]
    none = evaluate.match_frame([{"angles_deg": [], "status": "no_points"}], box, truth)
    some = evaluate.match_frame([{"angles_deg": [21.0, 58.0], "status": "ok"}], box, truth)
    _, m0 = evaluate.summarize_matches([none], n_resamples=200)
    _, m1 = evaluate.summarize_matches([some], n_resamples=200)
    assert set(m0) == set(m1)
    assert m0["rmse_deg"] is None and m0["max_abs_error_deg"] is None and m0["bland_altman"] == {}
    assert m0["ci95_method"].startswith("not computed")


@pytest.fixture(scope="module")
def one_frame(tmp_path_factory):
    pytest.importorskip("leafkit.fusion")
    synth = pytest.importorskip("leafkit.synth")
    root = tmp_path_factory.mktemp("review") / "ds"
    return synth.ensure_dataset(root, n=1, seed=2021, split=(0, 1), progress=False)  # 2 scored leaves, 3 parts


def test_synthetic_without_detector_reports_every_detector_figure_as_null(one_frame):
    res = evaluate.synthetic_field_evaluation(one_frame, n_frames=1, detector=False, n_resamples=100, progress=False)
    m = res.metrics
    for key in ("rmse_deg", "mae_deg", "bias_deg", "ci95_rmse_deg", "n_segments", "segment_recall"):
        assert m[f"{key}_detector_boxes"] is None, key
        assert m[f"{key}_truth_boxes"] is not None, key


def test_synthetic_text_output_gives_the_interval_and_every_count(one_frame, capsys):
    from leafkit import cli

    assert cli.main(["evaluate", "synthetic", "--dataset", str(one_frame), "--frames", "1", "--no-detector"]) == 0
    out = capsys.readouterr().out
    assert "SYNTHETIC DATA" in out and "edge-on" in out and "merged parts" in out
    assert "RMSE" in out and "(95% CI " in out



def test_box_matching_keeps_the_best_total_iou_then_drops_pairs_under_the_threshold(monkeypatch):
    # docs/evaluation.md's example: IoU A-a 0.95, A-b 0.52, B-a 0.52, B-b 0.30 -> one match (A-a), as
    # PASCAL VOC's greedy matching gives, not the two 0.52 pairs a most-pairs rule would take
    from leafkit import evaluate

    iou = np.array([[0.95, 0.52], [0.52, 0.30]])
    monkeypatch.setattr(evaluate, "box_iou", lambda p, t: iou)
    m = evaluate.match_boxes(np.zeros((2, 4)), np.zeros((2, 4)), iou_threshold=0.5)
    assert m.pairs.tolist() == [[0, 0]] and m.unmatched_a.tolist() == [1] and m.unmatched_b.tolist() == [1]
    # with B-b at 0.6 both boxes match their own leaves
    iou[1, 1] = 0.6
    assert sorted(evaluate.match_boxes(np.zeros((2, 4)), np.zeros((2, 4))).pairs.tolist()) == [[0, 0], [1, 1]]
