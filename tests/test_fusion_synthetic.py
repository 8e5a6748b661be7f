"""Rolling angles on synthetic RGB-D frames with truth boxes (leafkit.synth), noise-free and with D435i noise.

The seeds below were not used to choose any setting.  The population is the
leaves a robot would sample: target leaves within 0.8 m, at least 80 % visible,
segments of at least 400 pixels (leafkit.fusion.synthetic).  The angle checks
are on boxes where the chosen cluster is the leaf; the cluster choice is checked
on its own.
"""

from __future__ import annotations

import pytest

from leafkit.camera import CameraRig
from leafkit.fusion import fuse
from leafkit.fusion.synthetic import segment_errors, select_leaves, summarize

SEEDS = (9101, 9102, 9103, 9104, 9105, 9106)


def _rows(noise):
    synth = pytest.importorskip("leafkit.synth")
    rig = CameraRig.thesis_d435i()
    rows = []
    for seed in SEEDS:
        f = synth.render_frame(seed, noise=noise)
        leaves = select_leaves(f.truth)
        if leaves:
            est = fuse(f.depth_mm, [lf["box"] for lf in leaves], rig)
            rows += segment_errors(f.depth_leaf, leaves, est, frame=seed)
    return rows


def test_noise_free_segments_within_two_degrees():
    s = summarize(_rows(noise=False))
    assert s["segments"] >= 10
    assert s["cluster_is_leaf_rate"] >= 0.75
    assert s["right_cluster"]["n"] >= 8
    assert s["right_cluster"]["max_abs_deg"] <= 2.0


def test_d435i_noise_rmse_within_four_degrees():
    s = summarize(_rows(noise=True))
    assert s["cluster_is_leaf_rate"] >= 0.75
    assert s["right_cluster"]["n"] >= 8
    assert s["right_cluster"]["rmse_deg"] <= 4.0
