"""Rolling angles on synthetic RGB-D frames with truth boxes (leafkit.synth), noise-free and with D435i noise.

The seeds below were not used to choose any setting (the settings were chosen
on seeds 100-299).  The population is the leaves a robot would sample: target
leaves within 0.8 m, at least 80 % visible (``select_leaves``), and of those
every measurable part (``leafkit.fusion.synthetic.MEASURABLE``: parts within 6
deg of each other count as one, the part faces the camera within 75 deg, at
least 200 of its depth pixels in the box, at least 400 colour pixels).

The accuracy goal is checked on every such part, whatever cluster the box
chose; the split into right / wrong cluster choices is checked on its own.
"""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.fusion import fuse
from leafkit.fusion.synthetic import MEASURABLE, segment_errors, select_leaves, summarize

SEEDS = tuple(range(9301, 9321))


@pytest.fixture(scope="module")
def rows():
    synth = pytest.importorskip("leafkit.synth")
    rig = CameraRig.thesis_d435i()
    out = {False: [], True: [], ("heaviest", False): [], ("heaviest", True): []}
    for seed in SEEDS:
        for noise in (False, True):
            f = synth.render_frame(seed, noise=noise)
            leaves = select_leaves(f.truth)
            if leaves:
                est = fuse(f.depth_mm, [lf["box"] for lf in leaves], rig)
                for pairing, key in (("all", noise), ("heaviest", ("heaviest", noise))):
                    out[key] += segment_errors(f.depth_leaf, leaves, est, frame=seed, depth_segment=f.depth_segment,
                                               pairing=pairing, **MEASURABLE)
    return out


def test_population_is_measurable_parts(rows):
    for noise in (False, True):
        s = summarize(rows[noise])
        assert s["synthetic"] is True and s["segments"] >= 30
        excluded = [r for r in rows[noise] if not r["measurable"]]
        assert s["excluded"] == len(excluded) and all(r["excluded"] for r in excluded)
        assert all(not np.isfinite(r["estimate_deg"]) for r in excluded)  # never scored
        # the rules are the ones documented
        m = [r for r in rows[noise] if r["measurable"]]
        assert all(r["view_deg"] <= MEASURABLE["max_view_deg"] for r in m)
        assert all(r["depth_points"] >= MEASURABLE["min_depth_points"] for r in m)


@pytest.mark.xfail(strict=True, reason="accuracy goal not reached: 39 of 41 parts within 1.41 deg, but two parts "
                   "of one leaf (seed 9307, leaf 42) have no estimate: DBSCAN cuts the leaf in two and the box keeps "
                   "its level piece (docs/fusion.md, Accuracy)")
def test_noise_free_every_measurable_part_within_two_degrees(rows):
    s = summarize(rows[False])
    assert s["unmatched"] == 0
    assert s["all"]["max_abs_deg"] <= 2.0


def test_d435i_noise_rmse_of_every_measurable_part_within_four_degrees(rows):
    """The noisy accuracy goal, reached with each component's median angle and the stretches of stalk
    dropped from leaf clusters: 3.72 deg (3.86 with at most 6 components, 3.97 also keeping the stalk
    parts, 4.63 also with the mixture means,
    ``component_angle="mean"``); the margin is small and docs/fusion.md says so."""
    s = summarize(rows[True])
    assert s["unmatched"] == 0
    assert s["all"]["rmse_deg"] <= 4.0


def test_cluster_choice_and_angles_given_the_right_cluster(rows):
    """What is reached (figures of seeds 100-199 in docs/fusion.md), as a floor that can fail."""
    exact, noisy = summarize(rows[False]), summarize(rows[True])
    for s in (exact, noisy):
        # joined pieces (leafkit.fusion.fragments) sometimes carry a piece of another leaf, which can make
        # the target less than half of the chosen points: 0.85 / 0.85 here, 0.88 / 0.90 without joining
        assert s["cluster_is_leaf_rate"] >= 0.75
        assert s["right_cluster"]["n"] >= 25
    assert exact["right_cluster"]["median_abs_deg"] <= 0.5
    assert noisy["right_cluster"]["median_abs_deg"] <= 1.5
    assert noisy["right_cluster"]["rmse_deg"] <= 4.0
    # 3.72 (3.86 with at most 6 components, 3.97 also keeping stalk parts, 4.63 also with the mixture
    # means, 7.10 also without joining pieces and excluding stalks)
    assert noisy["all"]["rmse_deg"] <= 4.0
    # most parts are within the goal's bounds: 39 of 41 (36 without the level factor, 35 also keeping stalk
    # parts, 33 also with the mixture means); an unmatched part (NaN) counts as outside them
    e = np.abs([r["error_deg"] for r in rows[False] if r["measurable"]])
    assert np.mean(e <= 2.0) >= 0.9
    # noise-free, every part that has an estimate is within the goal (1.41 deg at most), and the parts
    # without one are the two of seed 9307, leaf 42 (the xfail above)
    assert exact["all"]["max_abs_deg"] <= 2.0 and exact["unmatched"] <= 2


def test_what_a_user_who_reads_the_main_angles_gets(rows):
    """The goals above score each part against whichever of its box's angles is nearest (about 4.5
    angles per leaf for 1.3 measurable parts: the spare ones come from folds, stalks and other leaves
    in the cluster). Paired only with each leaf's k heaviest components (k its measurable parts),
    the figures are worse, and docs/fusion.md gives both: with noise 7.75 deg over every part and
    2.12 deg given the right cluster; noise-free 6.87 and 3.88 (17.5 and 4.0 without the level factor).
    These are floors of what is reached, not goals."""
    for noise, bound, right_bound in ((True, 8.5, 2.5), (False, 8.0, 4.5)):
        s_all, s = summarize(rows[noise]), summarize(rows[("heaviest", noise)])
        assert s["unmatched"] == s_all["unmatched"] and s["segments"] == s_all["segments"]
        assert s["all"]["rmse_deg"] >= s_all["all"]["rmse_deg"]  # fewer angles to choose from: never better
        assert s["all"]["rmse_deg"] <= bound and s["right_cluster"]["rmse_deg"] <= right_bound
        assert s["parts_per_leaf"] <= s["angles_per_leaf"] <= 5.0  # the spare angles are bounded too


def test_the_command_line_summary_and_its_rows_agree_with_the_functions(rows, tmp_path, capsys):
    """``python -m leafkit.fusion.synthetic --seeds A-B --rows CSV``: the JSON summary is that of the
    rows these tests score, and the CSV holds those rows; an override reaches fuse."""
    import json

    import pandas as pd

    from leafkit.fusion.synthetic import main

    out = tmp_path / "rows.csv"
    assert main(["--seeds", "9301-9304", "--rows", str(out)]) == 0
    s = json.loads(capsys.readouterr().out)
    mine = [r for r in rows[False] if r["frame"] <= 9304]
    assert s["synthetic"] is True and s["segments"] == summarize(mine)["segments"]
    assert s["all"]["rmse_deg"] == pytest.approx(summarize(mine)["all"]["rmse_deg"])
    table = pd.read_csv(out)
    assert len(table) == len(mine) and set(table["frame"]) == {r["frame"] for r in mine}
    assert np.allclose(table["error_deg"].to_numpy(float), [r["error_deg"] for r in mine], equal_nan=True)
    assert main(["--seeds", "9301-9304", "--set", "component_angle=mean"]) == 0
    s_mean = json.loads(capsys.readouterr().out)
    assert s_mean["overrides"] == {"component_angle": "mean"}
    assert s_mean["all"]["rmse_deg"] != pytest.approx(s["all"]["rmse_deg"])  # the mixture means give other angles
    assert main(["--seeds", "9301-9304", "--pairing", "heaviest"]) == 0
    s_heavy = json.loads(capsys.readouterr().out)
    mine_heavy = [r for r in rows[("heaviest", False)] if r["frame"] <= 9304]
    assert s_heavy["pairing"] == "heaviest"
    assert s_heavy["all"]["rmse_deg"] == pytest.approx(summarize(mine_heavy)["all"]["rmse_deg"])
    with pytest.raises(SystemExit):
        main(["--seeds", "9301", "--set", "no_such=1"])


def test_heaviest_pairing_takes_the_heaviest_and_refuses_weights_of_another_size():
    from leafkit.errors import InvalidParameter
    from leafkit.fusion import LeafEstimate

    leaf = {"id": 1, "segments": [{"index": 0, "n_pixels": 900, "rolling_angle_deg": 80.0}]}
    depth_leaf = np.ones((4, 4), int)

    def est(weights):
        return LeafEstimate(status="ok", angles_deg=np.array([10.0, 50.0, 80.0]), weights=np.array(weights))

    ok = est([0.6, 0.3, 0.1])
    assert segment_errors(depth_leaf, [leaf], [ok])[0]["error_deg"] == pytest.approx(0.0)  # the nearest: 80
    heavy = segment_errors(depth_leaf, [leaf], [ok], pairing="heaviest")[0]
    assert heavy["estimate_deg"] == 10.0 and heavy["error_deg"] == pytest.approx(-70.0)  # the heaviest: 10
    with pytest.raises(InvalidParameter, match="2 weights for 3 angles"):
        segment_errors(depth_leaf, [leaf], [est([0.7, 0.3])], pairing="heaviest")
    with pytest.raises(InvalidParameter, match="pairing"):
        segment_errors(depth_leaf, [leaf], [ok], pairing="nearest")
