"""What a dataset's data.yaml says about reading its frames: depth units, and a recording extracted
without its calibration (fuse and batch then refuse to guess a rig)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from leafkit import batch
from leafkit.cli import main
from leafkit.errors import FileFormatError
from leafkit.io import dataset


@pytest.fixture(scope="module")
def frame_ds(tmp_path_factory):
    synth = pytest.importorskip("leafkit.synth")
    root = tmp_path_factory.mktemp("units") / "ds"
    f = synth.render_frame(9302)
    dataset.write_frame(root, "test", "f0", f.rgb, f.depth_mm, f.boxes(), truth=f.truth)
    dataset.write_data_yaml(root, synthetic=True)
    return root, f


def _angles(rows):
    return [r["angles_deg"] for r in rows]


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_depth_in_tenths_of_a_millimetre_reads_as_the_same_metres(frame_ds, tmp_path, capsys):
    root, f = frame_ds
    tenth = _copy(root, tmp_path / "tenth")
    d = cv2.imread(str(root / "depth" / "test" / "f0.png"), cv2.IMREAD_UNCHANGED)
    assert d.max() * 10 < 65536
    cv2.imwrite(str(tenth / "depth" / "test" / "f0.png"), (d.astype(np.uint32) * 10).astype(np.uint16))
    y = yaml.safe_load((tenth / "data.yaml").read_text())
    y["depth_units_m"] = 0.0001
    (tenth / "data.yaml").write_text(yaml.safe_dump(y))

    assert dataset.read_depth_png(tenth / "depth" / "test" / "f0.png") == pytest.approx(
        dataset.read_depth_png(root / "depth" / "test" / "f0.png"), abs=1e-6)
    [ref0], [ref1] = batch.dataset_frames(root), batch.dataset_frames(tenth)
    a0, a1 = _angles(batch.FusionStep()(ref0)), _angles(batch.FusionStep()(ref1))
    assert len(a0) == len(f.boxes()) and len(a1) == len(a0)
    for x, y_ in zip(a0, a1):
        assert y_ == pytest.approx(x, abs=1e-6)
    assert main(["fuse", str(tenth / "images" / "test" / "f0.png"), "--boxes", "truth", "--json"]) == 0
    fused = json.loads(capsys.readouterr().out)
    assert sum(lf["status"] == "ok" for lf in fused["leaves"]) == sum(bool(a) for a in a0)

    y["depth_units_m"] = 5  # metres per unit: not a depth unit
    (tenth / "data.yaml").write_text(yaml.safe_dump(y))
    with pytest.raises(FileFormatError, match=r"depth_units_m must be the metres of one depth unit"):
        dataset.read_depth_png(tenth / "depth" / "test" / "f0.png")


def test_a_dataset_extracted_without_calibration_needs_a_rig(frame_ds, tmp_path, capsys):
    root, _ = frame_ds
    ext = _copy(root, tmp_path / "ext")
    y = yaml.safe_load((ext / "data.yaml").read_text())
    y["synthetic"] = False
    y["extraction"] = {"frames": 1, "rig": None, "note": "recording row7.bag: no camera_info for the colour stream"}
    (ext / "data.yaml").write_text(yaml.safe_dump(y))
    assert not (ext / "rig.yaml").exists()
    img = str(ext / "images" / "test" / "f0.png")
    assert main(["fuse", img, "--boxes", "truth"]) == 2
    err = capsys.readouterr().err
    assert "extracted from a recording without a usable rig (recording row7.bag: no camera_info" in err
    assert "--rig RIG.yaml" in err
    [ref] = batch.dataset_frames(ext)
    with pytest.raises(FileFormatError, match="batch does not guess a rig for it"):
        batch.FusionStep()(ref)
    from leafkit import calib_io
    from leafkit.camera import CameraRig

    calib_io.write_rig(tmp_path / "rig.yaml", CameraRig.thesis_d435i())
    assert main(["fuse", img, "--boxes", "truth", "--rig", str(tmp_path / "rig.yaml"), "--json"]) == 0
    capsys.readouterr()
    # given the rig it was made with, the extracted copy fuses as the original frame does
    given = batch.FusionStep(rig=str(tmp_path / "rig.yaml"))(ref)
    [orig] = batch.dataset_frames(root)
    assert given and _angles(given) == _angles(batch.FusionStep()(orig))


def test_fuse_finds_the_depth_files_batch_finds(frame_ds, tmp_path, capsys):
    root, _ = frame_ds
    up = _copy(root, tmp_path / "up")
    (up / "depth" / "test" / "f0.png").rename(up / "depth" / "test" / "f0.PNG")
    assert main(["fuse", str(up / "images" / "test" / "f0.png"), "--boxes", "truth", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["leaves"]


def test_batch_names_an_identity_extrinsic_once_per_input(frame_ds, tmp_path):
    from leafkit.io.recordings import NO_EXTRINSIC

    root, _ = frame_ds
    ext = _copy(root, tmp_path / "ext_notf")
    y = yaml.safe_load((ext / "data.yaml").read_text())
    y["extraction"] = {"frames": 1, "rig": "rig.yaml", "warning": NO_EXTRINSIC}
    (ext / "data.yaml").write_text(yaml.safe_dump(y))
    refs = batch.dataset_frames(ext) + batch.dataset_frames(root)
    assert batch.extrinsic_warnings(refs) == [f"{ext}: {NO_EXTRINSIC}"]


def test_an_extracted_folders_frame_times_reach_the_rows(frame_ds, tmp_path):
    root, _ = frame_ds
    ext = _copy(root, tmp_path / "ext_t")
    for p in (ext / "truth" / "test").iterdir():
        p.unlink()  # a recording's frames have no truth: the time comes from frames.csv
    (ext / "frames.csv").write_text("name,t_color_ns,t_depth_ns,dt_ms\nf0,1700000000033000000,1700000000030000000,3.0\n")
    [ref] = batch.dataset_frames(ext)
    assert batch.load_frame(ref)["timestamp"] == pytest.approx(1700000000.03)
    (ext / "frames.csv").write_text("name,t_color_ns,t_depth_ns\nf0,1,x\n")
    with pytest.raises(FileFormatError, match="expected columns name and t_depth_ns"):
        batch.load_frame(ref)


def test_hand_labelled_yolo_boxes_are_fused_like_truth_boxes(frame_ds, tmp_path, capsys):
    root, f = frame_ds
    lab = _copy(root, tmp_path / "lab")
    for p in (lab / "truth" / "test").iterdir():
        p.unlink()  # a field team's frames: labels, no truth
    [ref] = batch.dataset_frames(lab)
    [ref_truth] = batch.dataset_frames(root)
    rows = batch.FusionStep(boxes="labels")(ref)
    rows_truth = batch.FusionStep(boxes="truth")(ref_truth)
    assert len(rows) == len(f.boxes()) > 0 and {r["boxes_source"] for r in rows} == {"labels"}
    # write_frame's label file is the truth boxes normalised: the same boxes to rounding, the same leaves
    for a, b in zip(rows, rows_truth):
        assert a["box"] == pytest.approx(b["box"], abs=0.01)
        assert len(a["angles_deg"]) == len(b["angles_deg"])
    assert main(["fuse", str(lab / "images" / "test" / "f0.png"), "--boxes", "labels", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["boxes"] == "labels" and len(doc["leaves"]) == len(rows)
    (lab / "labels" / "test" / "f0.txt").write_text("0 0.5 0.5 0.2\n")
    assert main(["fuse", str(lab / "images" / "test" / "f0.png"), "--boxes", "labels"]) == 2
    assert "expected 'class cx cy w h' (5 numbers)" in capsys.readouterr().err
    import shutil

    shutil.rmtree(lab / "labels")
    with pytest.raises(Exception, match="has no labels folder"):
        batch.FusionStep(boxes="labels")(ref)


def test_evaluating_ones_own_truth_files_is_not_called_synthetic(frame_ds, tmp_path, capsys):
    root, f = frame_ds
    own = _copy(root, tmp_path / "own")
    y = yaml.safe_load((own / "data.yaml").read_text())
    y["synthetic"] = False
    (own / "data.yaml").write_text(yaml.safe_dump(y))
    tp = own / "truth" / "test" / "f0.json"
    truth = json.loads(tp.read_text())
    truth.pop("synthetic", None)
    for leaf in truth["leaves"]:  # a hand-written truth: boxes, target flags and part angles only
        for key in ("distance_m", "visible_fraction"):
            leaf.pop(key, None)
        for sg in leaf["segments"]:
            sg.pop("n_pixels", None)
    tp.write_text(json.dumps(truth))
    n_targets = sum(1 for leaf in truth["leaves"] if leaf.get("target", True))
    assert main(["evaluate", "synthetic", "--dataset", str(own), "--no-detector", "--frames", "1"]) == 0
    out = capsys.readouterr().out
    assert "(its truth files; not synthetic)" in out and "SYNTHETIC" not in out
    assert f"not checked (scored as passing): {n_targets} target leaves without distance_m" in out
    assert main(["evaluate", "synthetic", "--dataset", str(own), "--no-detector", "--frames", "1", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["synthetic"] is False and m["unchecked"]["visible_fraction"] == n_targets
    assert m["unchecked"]["n_pixels"] == sum(len(lf["segments"]) for lf in truth["leaves"] if lf.get("target", True))
    # the rendered set says synthetic, and every key is there
    assert main(["evaluate", "synthetic", "--dataset", str(root), "--no-detector", "--frames", "1", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["synthetic"] is True and not any(m["unchecked"].values())
