"""The benchmarks' measuring logic (not their timings): baselines do the same work as the measured
path, settings alternate, warm-ups are not timed, nothing carries over between repetitions, and a
missing dependency is one clear line.  The scripts live in benchmarks/ (not a package)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


# --- bench_camera -------------------------------------------------------------------------------

def test_camera_sides_alternate_after_one_warmup_each():
    bc = _load("bench_camera")
    calls = []
    a, b = bc.median_times(lambda: calls.append("ours"), lambda: calls.append("base"), 4)
    assert calls[:2] == ["ours", "base"]  # warm-up, untimed
    assert calls[2:] == ["ours", "base", "base", "ours", "ours", "base", "base", "ours"]
    assert len(a) == len(b) == 4
    e = bc.entry(lambda: None, lambda: None, 3, "cv2.projectPoints_s")
    assert {"leafkit_s", "cv2.projectPoints_s", "ratio", "leafkit_range_s", "cv2.projectPoints_range_s"} <= set(e)


# --- bench_cad ----------------------------------------------------------------------------------

def test_cad_baseline_gets_shapes_without_an_earlier_triangulation(tmp_path):
    """OpenCASCADE keeps a mesh on the shape: re-exporting the same objects would skip the meshing."""
    pytest.importorskip("cadquery")
    from OCP.BRep import BRep_Tool
    from OCP.TopLoc import TopLoc_Location

    from leafkit import cad

    bc = _load("bench_cad")
    p = cad.load()

    def meshed(shape) -> bool:
        return any(BRep_Tool.Triangulation_s(f.wrapped, TopLoc_Location()) is not None for f in shape.Faces())

    first = bc.fresh_shapes(p, ["punch"])["punch"]
    bc.baseline_export(p, tmp_path, ["punch"])
    import cadquery as cq

    cq.exporters.export(first, str(tmp_path / "again.stl"))
    assert meshed(first)
    assert not meshed(bc.fresh_shapes(p, ["punch"])["punch"])  # the next repetition meshes again
    assert (tmp_path / "punch.stl").stat().st_size > 0 and (tmp_path / "punch.step").stat().st_size > 0


# --- bench_detector -----------------------------------------------------------------------------

class _FakeDetector:
    input = "rgb"

    def __init__(self, name, log):
        self.name, self.log = name, log

    def predict(self, frame, depth=None):
        self.log.append(self.name)
        return np.zeros((0, 4)), np.zeros(0)


def test_detector_quick_and_baseline_interleave_after_warmup():
    bd = _load("bench_detector")
    log: list[str] = []
    tq, tf = bd._interleaved_ms(_FakeDetector("q", log), _FakeDetector("f", log), (None, None), 15, 5, warmup=2)
    assert len(tq) == 15 and len(tf) == 5
    timed = "".join(log[4:])
    assert log[:4] == ["q", "f", "q", "f"]
    assert timed == "qqqf" * 5  # one baseline call after every third quick call
    tq, tf = bd._interleaved_ms(_FakeDetector("q", log), _FakeDetector("f", log), (None, None), 2, 3, warmup=0)
    assert len(tq) == 2 and len(tf) == 3


def test_detector_missing_weights_is_one_line(tmp_path, capsys):
    pytest.importorskip("torch")
    bd = _load("bench_detector")
    assert bd.main(["--weights", str(tmp_path / "model.pt"), "--json"]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "leafkit train" in err and "Traceback" not in err


# --- bench_device -------------------------------------------------------------------------------

def test_device_settings_alternate_and_warmup_is_untimed(monkeypatch):
    bv = _load("bench_device")
    calls = []
    monkeypatch.setattr(bv, "simulate_campaign", lambda runs, faults, seed: calls.append((faults, seed, runs)))
    t = bv._time_both(7, 3)
    assert calls[:2] == [("none", 10_000, 5), ("default", 10_000, 5)]  # warm-up
    assert [c[0] for c in calls[2:]] == ["none", "default", "default", "none", "none", "default"]
    assert all(c[2] == 7 for c in calls[2:])
    assert set(t) == {"none", "default"} and all(len(v) == 4 for v in t.values())


# --- bench_fusion -------------------------------------------------------------------------------

def test_fusion_interleaving_gives_each_function_its_calls():
    bf = _load("bench_fusion")
    log: list[str] = []
    got = bf.time_interleaved({"a": lambda: log.append("a"), "b": lambda: log.append("b")}, {"a": 5, "b": 2})
    assert log[:2] == ["a", "b"]  # warm-up
    assert len(got["a"]) == 5 and len(got["b"]) == 2
    assert "".join(log[2:]) == "aab" + "baaa"  # two rounds, the second in reverse order


def test_fusion_baseline_finds_the_same_leaves_as_fuse():
    """The library baseline does fuse's work: the same points, the same cluster, the same angles."""
    pytest.importorskip("open3d")
    pytest.importorskip("sklearn")
    from leafkit.fusion import fuse

    bf = _load("bench_fusion")
    depth, boxes, rig, truth = bf.make_frame(noise=False)
    ours = fuse(depth, boxes, rig)
    base = bf.baseline_fuse(depth, boxes, rig)
    assert len(base) == len(ours) == len(truth) == 3
    for e, (means, grasp), angles in zip(ours, base, truth, strict=True):
        for a in angles:  # each true part's angle is found by both (the BIC mixture splits more, its means
            assert np.min(np.abs(np.asarray(e.angles_deg) - a)) < 2.0  # pulled by the fold: within 3 deg)
            assert np.min(np.abs(means - a)) < 3.0
        assert grasp.shape == (len(means), 3) and np.isfinite(grasp).all()


# --- bench_synth --------------------------------------------------------------------------------

def test_synth_one_and_all_threads_render_the_same_scenes_alternating():
    bs = _load("bench_synth")
    calls = []
    one, every, cpu = bs._render_times(lambda seed, single: calls.append((seed, single)), 3)
    assert calls == [(1000, True), (1000, False), (1001, False), (1001, True), (1002, True), (1002, False)]
    assert len(one) == len(every) == len(cpu) == 3


def test_synth_numpy_baseline_hits_what_open3d_hits():
    o3d = pytest.importorskip("open3d")
    bs = _load("bench_synth")
    V = np.array([[-1, -1, 2], [1, -1, 2], [0, 1, 2], [-1, -1, 1], [1, -1, 1], [0, 1, 1]], float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    rng = np.random.default_rng(0)
    dirs = np.c_[rng.uniform(-0.8, 0.8, (200, 2)), np.ones(200)]
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    out = rs.cast_rays(o3d.core.Tensor(np.c_[np.zeros((200, 3)), dirs].astype(np.float32)), nthreads=1)
    prim = np.where(np.isfinite(out["t_hit"].numpy()), out["primitive_ids"].numpy().astype(int), -1)
    ref = bs._numpy_first_hit(np.zeros((200, 3)), dirs, V, F, chunk=16)
    assert (ref == 1).any() and (ref == -1).any()  # the nearer triangle wins where both are hit
    assert np.mean(ref == prim) > 0.98  # rays grazing an edge may go either way in float32


# --- bench_batch --------------------------------------------------------------------------------

def test_batch_cpu_stand_in_measures_the_planes_it_is_given(tmp_path):
    bb = _load("bench_batch")
    from leafkit import batch

    ds = bb.make_cpu_dataset(tmp_path / "ds", 1)
    refs = batch.dataset_frames(ds, "field")
    assert len(refs) == 1
    rows = bb.cpu_frame(refs[0])
    assert len(rows) == 4
    assert all(r["boxes_source"] == "truth" for r in rows)
    assert all(abs(r["angles_deg"][0] - 90.0) < 5.0 for r in rows)  # planes tilted about y only
