"""Bad input to the detector, training, evaluate-detector and fuse: one clear line, nothing half-written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from leafkit.cli import main as _main
from leafkit.detect.data import YoloDataset, letterbox, read_data_yaml
from leafkit.detect.infer import Detector, load_checkpoint, model_from_checkpoint, save_checkpoint
from leafkit.detect.model import build_model
from leafkit.detect.toy import make_shapes_dataset
from leafkit.detect.train import TrainConfig
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter
from leafkit.fusion import FusionParams


def main(argv):
    """Exit status of ``leafkit argv``: argparse's usage errors (SystemExit) included."""
    try:
        return _main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    anchors = [(8, 8), (16, 16), (24, 24), (32, 32), (48, 48), (64, 64)]
    model = build_model("yolov3-tiny", 1, anchors, 0.25, img_size=64)
    return save_checkpoint(tmp_path_factory.mktemp("w") / "model.pt", model, {"synthetic": True})


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_shapes_dataset(tmp_path_factory.mktemp("toy"), n_train=4, n_test=2, seed=1)


def _png(path, array):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), array)
    return path


def test_detect_checks_every_image_before_writing_overlays(weights, tmp_path, capsys):
    good = _png(tmp_path / "good.png", np.full((48, 64, 3), 90, np.uint8))
    trunc = tmp_path / "trunc.png"
    trunc.write_bytes(good.read_bytes()[:40])
    overlays = tmp_path / "ov"
    assert main(["detect", "--weights", str(weights), str(good), str(trunc), "--save-overlays", str(overlays)]) == 2
    assert "trunc.png" in capsys.readouterr().err
    assert not overlays.exists() or not any(overlays.iterdir())
    # the same two good images do write both overlays
    assert main(["detect", "--weights", str(weights), str(good), str(good), "--save-overlays", str(overlays)]) == 0
    assert [p.name for p in overlays.iterdir()] == ["good_detections.png"]


def test_detect_overlays_of_images_that_share_a_name_do_not_overwrite_each_other(weights, tmp_path, capsys):
    a = _png(tmp_path / "a" / "x.png", np.full((48, 64, 3), 90, np.uint8))
    b = _png(tmp_path / "b" / "x.png", np.full((48, 64, 3), 200, np.uint8))
    overlays = tmp_path / "ov"
    assert main(["detect", "--weights", str(weights), str(a), str(b), "--save-overlays", str(overlays), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)["images"]
    assert [Path(r["overlay"]).name for r in got] == ["x_detections.png", "x_2_detections.png"]
    import cv2

    # each overlay is its own image (the two inputs differ in brightness)
    ov = [cv2.imread(r["overlay"]) for r in got]
    assert ov[0].mean() < ov[1].mean()


def test_detect_rejects_strips_and_folders(weights, tmp_path, capsys):
    strip = _png(tmp_path / "strip.png", np.zeros((2, 4000, 3), np.uint8))
    assert main(["detect", "--weights", str(weights), str(strip)]) == 2
    err = capsys.readouterr().err
    assert "4000 x 2 pixels" in err and "at least 8" in err
    assert main(["detect", "--weights", str(tmp_path), str(strip)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["detect", "--weights", str(weights), str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["detect", "--weights", str(weights), str(strip), "--conf", "nan"]) == 2
    # the ranges the detector takes, named by their options
    for opt, value, want in (("--conf", "1", "[0, 1)"), ("--iou", "0", "(0, 1]")):
        capsys.readouterr()
        assert main(["detect", "--weights", str(weights), str(strip), opt, value]) == 2
        err = capsys.readouterr().err
        assert opt in err and want in err
    # letterboxing itself keeps at least one row of a thin strip instead of failing in OpenCV
    out, r, _ = letterbox(np.zeros((8, 4000, 3), np.uint8), 320)
    assert out.shape == (320, 320, 3) and round(8 * r) == 1


def test_malformed_checkpoints_are_file_format_errors(weights, tmp_path):
    state = load_checkpoint(weights)
    for key, value, match in (("sections", "not a list", "network description"),
                              ("img_size", "abc", "img_size 'abc' is not an integer")):
        bad = dict(state, **{key: value})
        path = tmp_path / f"bad_{key}.pt"
        torch.save(bad, path)
        with pytest.raises(FileFormatError, match=match):
            Detector.load(path)
    with pytest.raises(FileFormatError, match="network description"):
        model_from_checkpoint(dict(state, sections=[{"type": "net"}, {"type": "convolutional"}]), "x.pt")
    # a tampered input size or operating point: named with the file at load, not a MemoryError or
    # a ValueError at the first frame
    for change, match in (({"img_size": 10**6}, r"bad_size\.pt: img_size must be an integer from 32 to 4096"),
                          ({"config": {"score_threshold": "high"}}, r"bad_conf\.pt: its configuration's score_threshold"),
                          ({"config": {"score_threshold": 1.5}}, r"bad_conf\.pt: its configuration's score_threshold")):
        path = tmp_path / ("bad_size.pt" if "img_size" in change else "bad_conf.pt")
        torch.save(dict(state, **change), path)
        with pytest.raises(FileFormatError, match=match):
            Detector.load(path)
    torch.save(dict(state, config={"score_threshold": 0.3}), tmp_path / "ok.pt")
    from leafkit.detect.infer import operating_point

    assert operating_point(Detector.load(tmp_path / "ok.pt").meta) == 0.3
    assert main(["detect", "--weights", str(tmp_path / "bad_size.pt"), str(tmp_path / "none.png")]) == 2


def test_labels_classes_and_yaml(toy, tmp_path):
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(toy, root)
    label = sorted((root / "labels" / "train").glob("*.txt"))[0]
    label.write_text("7 0.5 0.5 0.2 0.2\n")
    with pytest.raises(FileFormatError, match=r"\.txt:1: class 7, but the dataset has one class"):
        YoloDataset(root, "train", 64)
    label.write_bytes(b"\xff\xfe\x00\x81binary")
    with pytest.raises(FileFormatError, match="not a text file"):
        YoloDataset(root, "train", 64)
    (root / "data.yaml").write_text("train: [images/train\nnames: leaf\n")
    with pytest.raises(FileFormatError, match=r"not valid YAML \(at line \d+, column \d+: ") as info:
        read_data_yaml(root)
    assert "\n" not in str(info.value)
    with pytest.raises(DataNotFound, match="is a file"):
        YoloDataset(root / "data.yaml", "train", 64)


def test_train_arguments_and_no_empty_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--data", str(tmp_path / "missing"), "--config", "smoke", "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not out.exists()
    for opt, value in (("--threads", "-1"), ("--threads", "0"), ("--seed", "-1"), ("--epochs", "0")):
        assert main(["train", "--data", str(tmp_path), "--out", str(out), opt, value]) == 2
        assert opt in capsys.readouterr().err
    with pytest.raises(InvalidParameter, match="threads"):
        TrainConfig(threads=0)
    with pytest.raises(InvalidParameter, match="seed"):
        TrainConfig(seed=-3)


def test_evaluate_detector_score_threshold_range(weights, toy, capsys):
    for bad in ("2", "-0.1", "nan"):
        assert main(["evaluate-detector", "--weights", str(weights), "--data", str(toy), "--score-threshold", bad]) == 2
        assert "--score-threshold" in capsys.readouterr().err


def test_fusion_parameters_are_checked():
    FusionParams()  # the defaults pass
    for kw in ({"max_depth": float("nan")}, {"max_depth": 0.0}, {"max_depth": -1.0}, {"eps": float("inf")},
               {"min_samples": 0}, {"gmeans_alpha": 1.5}, {"normals": "ball"}, {"fragment_max_behind_share": 2.0}):
        with pytest.raises(InvalidParameter, match=next(iter(kw))):
            FusionParams(**kw)
    assert FusionParams(fragment_gap_px=0, stalk_max_width=0.0, coverage_power=0.0).fragment_gap_px == 0
    assert FusionParams(max_depth=float("inf")).max_depth == float("inf")  # no depth limit


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    synth = pytest.importorskip("leafkit.synth")
    from leafkit.io.dataset import write_frame

    root = tmp_path_factory.mktemp("fuse")
    f = synth.render_frame(9201)
    write_frame(root, "test", "f0", f.rgb, f.depth_mm, f.boxes(), truth=f.truth)
    return root / "images" / "test" / "f0.png"


def test_fuse_bad_options_and_truth(frame, tmp_path, capsys):
    for opt, value in (("--max-depth", "-1"), ("--max-depth", "0"), ("--max-depth", "nan"), ("--index", "-2")):
        assert main(["fuse", str(frame), "--boxes", "truth", opt, value]) == 2
        assert opt in capsys.readouterr().err
    assert main(["fuse", str(frame), "--boxes", "truth", "--index", "3"]) == 2
    assert "--index picks a frame of a recording" in capsys.readouterr().err
    assert main(["fuse", str(frame), "--boxes", "truth", "--rig", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["fuse", str(frame), "--boxes", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    truth = frame.parent.parent.parent / "truth" / "test" / "f0.json"
    good = truth.read_text()
    big = json.loads(good)
    big["leaves"][0].update(target=True, box=[10**400, 0, 1, 1])
    data_yaml = frame.parent.parent.parent / "data.yaml"
    good_yaml = data_yaml.read_bytes() if data_yaml.exists() else None
    try:
        # each a side file of the frame: one line naming what is wrong, no traceback
        for text, boxes, needle in [
            (json.dumps({"leaves": [1, 2]}).encode(), "truth", "expected 'leaves', a list of objects with a 'box'"),
            (b"\xff\xfe{}", "truth", "is not text"),
            (b"[" * 100_000 + b"]" * 100_000, "truth", "nested too deeply"),
            (b"[1, 2]", "labels", "expected a JSON object"),
            (json.dumps(big).encode(), "truth", "4 numbers"),  # an integer past a float's range
        ]:
            truth.write_bytes(text)
            assert main(["fuse", str(frame), "--boxes", boxes]) == 2
            err = capsys.readouterr().err
            assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        truth.write_text(good)
        data_yaml.write_bytes(b"a: " + b"[" * 5000 + b"]" * 5000)
        assert main(["fuse", str(frame), "--boxes", "truth"]) == 2
        assert "nested too deeply" in capsys.readouterr().err
    finally:
        truth.write_text(good)
        if good_yaml is None:
            data_yaml.unlink(missing_ok=True)
        else:
            data_yaml.write_bytes(good_yaml)
    assert main(["fuse", str(frame), "--boxes", "truth", "--json"]) == 0


@pytest.mark.parametrize("argv, head, needle", [
    (["fuse"], "leafkit fuse: error:", "the following arguments are required: FRAME"),
    (["detect", "--weights", "w.pt", "a.png", "--conf", "2"], "leafkit detect: error:", "--conf"),
    (["no-such-command"], "leafkit: error:", "invalid choice: 'no-such-command'"),
    (["device", "run", "--port", "sim://", "--log", "x", "--samples", "two"], "leafkit device run: error:", "--samples"),
])
def test_usage_errors_are_one_line_naming_the_command(capsys, argv, head, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(head) and needle in err
    assert err.rstrip().endswith(f"(see '{head.split(': error:')[0]} --help')")
