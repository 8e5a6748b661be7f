"""``leafkit fuse FRAME --boxes truth|WEIGHTS [--json]``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from leafkit.cli import main


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    synth = pytest.importorskip("leafkit.synth")
    from leafkit.io.dataset import write_frame

    root = tmp_path_factory.mktemp("ds")
    for seed in range(9201, 9231):  # the first frame with at least two target leaves
        f = synth.render_frame(seed)
        if len(f.boxes()) >= 2:
            break
    write_frame(root, "test", "f0", f.rgb, f.depth_mm, f.boxes(), truth=f.truth)
    write_frame(root, "test", "nodepth", f.rgb)
    return root, f


def test_truth_boxes_json(dataset, capsys):
    root, f = dataset
    assert main(["fuse", str(root / "images" / "test" / "f0.png"), "--boxes", "truth", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    targets = [lf for lf in f.truth["leaves"] if lf["target"]]
    assert out["synthetic"] is True and out["frame"].endswith("f0.png")
    assert [lf["box"] for lf in out["leaves"]] == [list(map(float, t["box"])) for t in targets]  # truth order
    from leafkit.camera import CameraRig
    from leafkit.fusion import fuse
    from leafkit.io.dataset import read_depth_png

    # the depth as the command reads it (float32 metres): float64 millimetres would move points by ~1e-9 m,
    # enough to move a border point of DBSCAN and so the fitted subsample
    depth = read_depth_png(root / "depth" / "test" / "f0.png")
    assert np.array_equal(np.round(depth * 1000).astype(np.uint16), f.depth_mm)
    ref = fuse(depth, f.boxes(), CameraRig.thesis_d435i())
    for got, want in zip(out["leaves"], ref, strict=True):
        assert set(got) >= {"box", "status", "angles_deg", "variances", "weights", "grasp_points", "best_grasp_point"}
        assert got["status"] == want.status
        if want.ok:
            assert np.allclose(got["angles_deg"], want.angles_deg)
            assert np.allclose(got["best_grasp_point"], want.best_grasp_point)


def test_text_output(dataset, capsys):
    root, _ = dataset
    assert main(["fuse", str(root / "images" / "test" / "f0.png"), "--boxes", "truth"]) == 0
    text = capsys.readouterr().out
    assert "box(es) from truth (synthetic)" in text and "deg" in text


def test_bad_input_exits_2_with_one_line(dataset, capsys, tmp_path):
    root, _ = dataset
    cases = [
        ([str(tmp_path / "missing.png"), "--boxes", "truth"], "does not exist"),
        ([str(root / "images" / "test" / "nodepth.png"), "--boxes", "truth"], "depth image"),
        ([str(root / "images" / "test" / "f0.png"), "--boxes", str(tmp_path / "w.pt")], "weights"),
    ]
    for argv, word in cases:
        assert main(["fuse", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and word in err and err.startswith("leafkit fuse: error:")


def test_set_reaches_fuse_and_bad_settings_are_said(dataset, capsys):
    """--set NAME=VALUE is any FusionParams setting: the command's angles are the API's with the same
    settings; an unknown name, max_depth (it has --max-depth) and a value out of range are refused."""
    from leafkit.camera import CameraRig
    from leafkit.fusion import fuse
    from leafkit.io.dataset import read_depth_png

    root, f = dataset
    frame = str(root / "images" / "test" / "f0.png")
    depth = read_depth_png(root / "depth" / "test" / "f0.png")
    rig = CameraRig.thesis_d435i()
    outs = {}
    for argv, kw in (([], {}), (["--set", "component_angle=mean", "--set", "level_power=0"],
                                {"component_angle": "mean", "level_power": 0.0})):
        assert main(["fuse", frame, "--boxes", "truth", "--json", *argv]) == 0
        out = json.loads(capsys.readouterr().out)
        ref = fuse(depth, f.boxes(), rig, **kw)
        assert [lf["status"] for lf in out["leaves"]] == [e.status for e in ref]
        for got, want in zip(out["leaves"], ref, strict=True):
            if want.ok:
                assert np.allclose(got["angles_deg"], want.angles_deg)
        outs[bool(kw)] = out
    ok = [i for i, lf in enumerate(outs[False]["leaves"]) if lf["status"] == "ok"]
    assert ok and any(outs[False]["leaves"][i]["angles_deg"] != outs[True]["leaves"][i]["angles_deg"] for i in ok)
    for argv, word in ((["--set", "no_such=1"], "no FusionParams setting 'no_such'"),
                       (["--set", "max_depth=2"], "--max-depth")):  # usage errors, from argparse
        with pytest.raises(SystemExit) as exc:
            main(["fuse", frame, "--boxes", "truth", *argv])
        assert exc.value.code == 2 and word in capsys.readouterr().err
    # --max-depth inf: no depth limit, as FusionParams(max_depth=math.inf); a finite limit drops the far points
    for value, kw in (("inf", {"max_depth": float("inf")}), ("0.4", {"max_depth": 0.4})):
        assert main(["fuse", frame, "--boxes", "truth", "--json", "--max-depth", value]) == 0
        out = json.loads(capsys.readouterr().out)
        ref = fuse(depth, f.boxes(), rig, **kw)
        assert [lf["status"] for lf in out["leaves"]] == [e.status for e in ref]
        assert [lf["angles_deg"] for lf in out["leaves"]] == [e.to_dict()["angles_deg"] for e in ref]
        outs[value] = out
    assert outs["0.4"]["leaves"] != outs[False]["leaves"]  # the limit reached fuse
    assert main(["fuse", frame, "--boxes", "truth", "--set", "level_max_deg=0"]) == 2  # FusionParams' own check
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "level_max_deg" in err and err.startswith("leafkit fuse: error:")


def test_console_script(dataset):
    root, _ = dataset
    r = subprocess.run(
        [sys.executable, "-m", "leafkit", "fuse", str(root / "images" / "test" / "f0.png"), "--boxes", "truth", "--json"],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["leaves"]


def _stand_in_detector(monkeypatch, tmp_path, boxes, scores, meta=None):
    """Detector.load(path) returns a stand-in whose predict gives ``boxes`` and ``scores`` and records
    each call's image shape and threshold; returns (weights path, calls)."""
    infer = pytest.importorskip("leafkit.detect.infer")
    weights = tmp_path / "model.pt"
    weights.write_bytes(b"stand-in")
    calls = []

    class StandIn:
        input = "rgb"  # a colour-only detector: no depth cue asked for

        def __init__(self):
            self.meta = {} if meta is None else meta

        def predict(self, image, conf_threshold=None, cue=None):
            assert cue is None
            calls.append((image.shape, conf_threshold))
            return boxes, np.asarray(scores)

    monkeypatch.setattr(infer.Detector, "load", classmethod(lambda cls, path, **kw: StandIn()))
    return weights, calls


def test_detector_boxes_go_through_fusion(dataset, capsys, monkeypatch, tmp_path):
    """--boxes WEIGHTS: Detector.load(path).predict(image) gives the boxes (a stand-in detector here)."""
    root, f = dataset
    weights, calls = _stand_in_detector(monkeypatch, tmp_path, f.boxes(targets_only=False)[:2], [0.9, 0.7])
    argv = ["fuse", str(root / "images" / "test" / "f0.png"), "--boxes", str(weights), "--score-threshold", "0.6", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["boxes"] == "detector" and [lf["score"] for lf in out["leaves"]] == [0.9, 0.7]
    assert calls == [(f.rgb.shape, 0.6)]


def test_detector_boxes_default_to_the_detectors_operating_point(dataset, capsys, monkeypatch, tmp_path):
    """Without --score-threshold, fuse keeps boxes at the score the detector was trained for (as batch does)."""
    root, f = dataset
    for meta, want in (({"config": {"score_threshold": 0.25}}, 0.25), ({}, 0.5)):
        weights, calls = _stand_in_detector(monkeypatch, tmp_path, f.boxes(targets_only=False)[:1], [0.3], meta)
        assert main(["fuse", str(root / "images" / "test" / "f0.png"), "--boxes", str(weights), "--json"]) == 0
        capsys.readouterr()
        assert calls == [(f.rgb.shape, want)]
