"""Review of the synthetic data-set generator: defects found by using it as a course's teacher would."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.errors import InvalidParameter
from leafkit.io import dataset as layout
from leafkit.synth import DepthNoise, SceneParams, build_scene, ensure_dataset, generate_dataset
from leafkit.synth import dataset as synth_dataset
from leafkit.synth.dataset import parse_split

RIG = CameraRig.thesis_d435i()
#: a small rig, so that each frame renders in a fraction of a second
TINY = CameraRig(color=RIG.color.scaled((160, 120)), depth=RIG.depth.scaled((160, 120)),
                 T_depth_to_color=RIG.T_depth_to_color)


def test_interrupted_worker_run_stops_its_worker_processes(tmp_path, monkeypatch):
    """Ctrl-C (or any error) in the parent must not leave worker processes rendering on their own."""
    started = []
    real_popen = subprocess.Popen

    def popen(*args, **kwargs):
        p = real_popen(*args, **kwargs)
        started.append(p)
        return p

    monkeypatch.setattr(subprocess, "Popen", popen)

    class InterruptedBar:
        def update(self, k=1):
            raise KeyboardInterrupt  # the user presses Ctrl-C while the bar moves

    jobs = [(i, "train") for i in range(6)]
    with pytest.raises(KeyboardInterrupt):
        synth_dataset._run_workers(tmp_path, jobs, 0, SceneParams(), False, TINY, 2, InterruptedBar())
    assert len(started) == 2
    assert all(p.poll() is not None for p in started), "worker processes still running after the interrupt"


def test_generate_dataset_replaces_an_earlier_dataset_instead_of_mixing_frames(tmp_path):
    root = ensure_dataset(tmp_path / "g", n=3, seed=0, split=(3, 0), rig=TINY, progress=False, workers=1)
    generate_dataset(root, n=1, seed=5, split=(1, 0), rig=TINY, progress=False, workers=1)
    names = layout.list_frames(root, "train")
    assert names == ["synth_00000"]  # not two stale frames of seed 0 beside the new one
    assert json.loads((root / "manifest.json").read_text())["seed"] == 5
    # and asking for the seed-0 dataset again renders it, rather than reusing a mix of seeds
    ensure_dataset(root, n=3, seed=0, split=(3, 0), rig=TINY, progress=False, workers=1)
    seeds = [layout.read_frame(root, "train", n).truth["dataset_seed"] for n in layout.list_frames(root, "train")]
    assert seeds == [0, 0, 0]


def test_numpy_values_in_parameters_are_plain_json():
    p = SceneParams(n_rows=np.int64(2), row_distance=np.array([0.42, 0.62]), row_spacing=np.float32(0.76))
    json.dumps(p.to_dict())
    assert SceneParams.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    n = DepthNoise(subpixel=np.float32(0.08), hole_blob_px=np.int64(8), shadows=np.bool_(True))
    json.dumps(n.to_dict())


def test_numpy_scene_parameters_dataset_is_reused(tmp_path):
    p = SceneParams(n_rows=np.int64(2), row_spacing=np.float32(0.76))
    root = ensure_dataset(tmp_path / "np", n=1, split=(1, 0), params=p, rig=TINY, progress=False, workers=1)
    img = root / "images" / "train" / "synth_00000.png"
    stamp = img.stat().st_mtime_ns
    ensure_dataset(root, n=1, split=(1, 0), params=p, rig=TINY, progress=False, workers=1)  # was a TypeError
    assert img.stat().st_mtime_ns == stamp


def test_leaves_shorter_than_their_joints_are_refused():
    with pytest.raises(InvalidParameter, match="leaf_length"):
        SceneParams(leaf_length=(0.05, 0.06))
    with pytest.raises(InvalidParameter, match="transition_length"):
        SceneParams(transition_length=(0.5, 0.6))
    # one flat segment needs no joint: short leaves are fine then
    p = SceneParams(leaf_length=(0.05, 0.06), segment_probs=(1.0, 0.0, 0.0))
    s = build_scene(np.random.default_rng(1), p)
    assert all(seg.length > 0 for lf in s.leaves for seg in lf.segments)


def test_every_segment_length_is_positive_at_the_limit():
    p = SceneParams(leaf_length=(0.105, 0.11), transition_length=(0.05, 0.05))
    s = build_scene(np.random.default_rng(3), p)
    assert s.leaves and all(seg.length > 0 for lf in s.leaves for seg in lf.segments)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"plant_spacing": (0.001, 0.002)}, "plant_spacing"),
        ({"node_step": (0.001, 0.002)}, "node_step"),
    ],
)
def test_scene_sizes_that_would_build_millions_of_faces_are_refused(kwargs, needle):
    with pytest.raises(InvalidParameter, match=needle):
        SceneParams(**kwargs)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"hole_blob_px": 0}, "hole_blob_px"),
        ({"hole_blob_px": 2.5}, "hole_blob_px"),
        ({"subpixel": "0.1"}, "subpixel"),
        ({"baseline_m": None}, "baseline_m"),
        ({"edge_jump_m": -1}, "edge_jump_m"),
        ({"edge_jump_rel": float("nan")}, "edge_jump_rel"),
        ({"min_range_m": 5.0, "max_range_m": 1.0}, "min_range_m"),
        ({"shadows": "no"}, "shadows"),
        ({"missing_start_m": -1}, "missing_start_m"),
    ],
)
def test_bad_depth_noise_parameters_name_the_field(kwargs, needle):
    with pytest.raises(InvalidParameter, match=needle) as exc:
        DepthNoise(**kwargs)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("split", [(1.5, 0.4), (True, False), ("1", "0")])
def test_split_counts_must_be_integers(split):
    with pytest.raises(InvalidParameter, match="split"):
        parse_split(split, 1)
    assert parse_split((1.0, 0.0), 1) == (1, 0)  # integral numbers are counts
    assert parse_split([np.int64(1), 0], 1) == (1, 0)


@pytest.mark.parametrize(
    "boxes, max_depth, needle",
    [
        ([[np.nan, 0, 5, 5]], None, "boxes"),
        (np.zeros((1, 3)), None, "boxes"),
        ("x", None, "boxes"),
        ([[0, 0, 5, 5]], "a", "max_depth"),
        ([[0, 0, 5, 5]], float("nan"), "max_depth"),
        ([[0, 0, 5, 5]], -1.0, "max_depth"),
    ],
)
def test_depth_in_boxes_checks_its_inputs(boxes, max_depth, needle):
    from leafkit.synth import depth_in_boxes

    with pytest.raises(InvalidParameter, match=needle):
        depth_in_boxes(np.ones((10, 10), np.float32), boxes, max_depth=max_depth)
    assert np.isfinite(depth_in_boxes(np.ones((10, 10)), [[0, 0, 5, 5]])).sum() == 25
    assert np.isnan(depth_in_boxes(np.ones((10, 10)), np.zeros((0, 4)))).all()
