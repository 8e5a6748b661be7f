"""Real leaf clouds (../shared/reference/leaves): mean angle against the reconstruction's own normals, invariance."""

from __future__ import annotations

import numpy as np
import pytest

from leafkit.camera import rotation_about
from leafkit.fusion import estimate_leaf, rolling_angles
from leafkit.io.pointclouds import read_reference_leaf


def _placed(path):
    """The leaf in metres, centred 0.4 m in front of the camera (a rigid move of our choosing)."""
    pc = read_reference_leaf(path)
    shift = np.array([0.0, 0.0, 0.4]) - pc.points.mean(axis=0)
    return pc, pc.points + shift


def test_soybean_mean_angle_matches_reference_normals(reference_leaves):
    files = sorted((reference_leaves / "soybean").glob("*.txt"))
    assert len(files) == 4
    for f in files:
        pc, P = _placed(f)
        N = pc.normals * np.where(np.einsum("ij,ij->i", pc.normals, -P) < 0, -1.0, 1.0)[:, None]
        ref = float(rolling_angles(N).mean())
        est = estimate_leaf(P)
        assert est.ok, (f.name, est.reason)
        assert abs(est.mean_angle_deg - ref) < 3.0, (f.name, est.mean_angle_deg, ref)


@pytest.mark.parametrize("species", ["soybean", "sugarbeet"])
def test_rotation_about_camera_y_changes_little(reference_leaves, species):
    f = sorted((reference_leaves / species).glob("*.txt"))[0]
    _, P = _placed(f)
    base = estimate_leaf(P).mean_angle_deg
    for deg in (-20.0, 35.0):
        R = rotation_about([0.0, 1.0, 0.0], deg)
        assert abs(estimate_leaf(P @ R.T).mean_angle_deg - base) < 0.5
    # a rotation about x does move the estimate (the check can fail)
    Rx = rotation_about([1.0, 0.0, 0.0], 15.0)
    assert abs(estimate_leaf(P @ Rx.T).mean_angle_deg - base) > 2.0
