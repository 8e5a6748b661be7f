"""`leafkit train`, `leafkit detect` and `leafkit evaluate-detector`: outputs, JSON keys, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from leafkit.cli import main
from leafkit.detect.toy import make_shapes_dataset


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    data = make_shapes_dataset(root / "data", n_train=8, n_test=4, seed=7)
    rc = main(["train", "--data", str(data), "--config", "smoke", "--out", str(root / "run"), "--img-size", "64"])
    assert rc == 0
    return data, root / "run"


def test_train_writes_run_folder(trained):
    _, run = trained
    for name in ("model.pt", "last.pt", "curves.csv", "metrics.json"):
        assert (run / name).is_file()
    m = json.loads((run / "metrics.json").read_text())
    assert m["config"] == "smoke" and m["n_train_images"] == 8


def test_a_trained_run_is_not_replaced_without_force(trained, capsys):
    data, run = trained
    before = (run / "model.pt").read_bytes()
    assert main(["train", "--data", str(data), "--config", "smoke", "--out", str(run), "--img-size", "64"]) == 2
    err = capsys.readouterr().err
    assert "holds a trained run (model.pt, last.pt)" in err and "--force" in err
    assert (run / "model.pt").read_bytes() == before


def test_evaluate_detector_json_keys(trained, capsys):
    data, run = trained
    capsys.readouterr()
    assert main(["evaluate-detector", "--weights", str(run / "model.pt"), "--data", str(data), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"ap50", "precision", "recall", "n_images"} <= set(out)
    assert out["n_images"] == 4 and 0.0 <= out["ap50"] <= 1.0 and out["synthetic"] is True
    # The same number as training wrote (same weights, same test split).
    assert out["ap50"] == pytest.approx(json.loads((run / "metrics.json").read_text())["ap50"])
    assert out["split"] == "test" and out["images"] == str(data / "images" / "test")


def test_evaluate_detector_names_the_folder_it_read_for_a_missing_val_split(trained, capsys):
    # the data set has train and test only: "val" is served by the test split, and the JSON says so
    data, run = trained
    capsys.readouterr()
    assert main(["evaluate-detector", "--weights", str(run / "model.pt"), "--data", str(data), "--json",
                 "--split", "val"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["split"] == "val" and out["images"] == str(data / "images" / "test")


def test_detect_json_and_overlays(trained, tmp_path, capsys):
    data, run = trained
    images = sorted((data / "images" / "test").glob("*.png"))[:2]
    capsys.readouterr()
    rc = main(["detect", "--weights", str(run / "model.pt"), *map(str, images), "--json", "--conf", "0.001",
               "--save-overlays", str(tmp_path / "ov")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["path"] for r in out["images"]] == [str(p) for p in images]
    for r in out["images"]:
        assert len(r["boxes"]) == len(r["scores"]) and (r["width"], r["height"]) == (128, 96)
        assert all(len(b) == 4 for b in r["boxes"]) and all(s >= 0.001 for s in r["scores"])
        assert (tmp_path / "ov" / (r["path"].rsplit("/", 1)[-1][:-4] + "_detections.png")).is_file()
    # the boxes and scores are the library's own: Detector.predict on the same image, rounded as the JSON is
    import numpy as np

    from leafkit.detect.data import read_image
    from leafkit.detect.infer import Detector

    det = Detector.load(run / "model.pt")
    for path, r in zip(images, out["images"], strict=True):
        boxes, scores = det.predict(read_image(path), conf_threshold=0.001)
        assert r["boxes"] == np.asarray(boxes, np.float64).round(2).tolist()
        assert r["scores"] == np.asarray(scores, np.float64).round(4).tolist()
    assert sum(len(r["boxes"]) for r in out["images"]) > 0  # something to compare (the 1-epoch model scores ~0.005)


def test_missing_weights_is_one_line_exit_2(trained, tmp_path, capsys):
    data, _ = trained
    capsys.readouterr()
    assert main(["evaluate-detector", "--weights", str(tmp_path / "none.pt"), "--data", str(data)]) == 2
    err = capsys.readouterr().err
    assert "none.pt" in err and err.count("\n") == 1
    assert main(["detect", "--weights", str(tmp_path / "none.pt"), "x.png"]) == 2
    assert "none.pt" in capsys.readouterr().err


def test_wrong_layout_and_missing_image(trained, tmp_path, capsys):
    data, run = trained
    (tmp_path / "flat").mkdir()
    capsys.readouterr()
    assert main(["train", "--data", str(tmp_path / "flat"), "--config", "smoke", "--out", str(tmp_path / "r")]) == 2
    assert "images/train" in capsys.readouterr().err
    assert main(["detect", "--weights", str(run / "model.pt"), str(tmp_path / "nope.png")]) == 2
    assert "nope.png" in capsys.readouterr().err
    assert main(["train", "--data", str(data), "--config", "huge", "--out", str(tmp_path / "r")]) == 2
    assert "huge" in capsys.readouterr().err


def test_console_script_bad_weights(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_text("hello")
    proc = subprocess.run([sys.executable, "-m", "leafkit", "detect", "--weights", str(bad), "a.png"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "bad.pt" in proc.stderr and "Traceback" not in proc.stderr


def test_a_users_own_export_trains_detects_and_evaluates(tmp_path, capsys):
    """Mixed sizes and formats (grey, RGBA, 16-bit), CRLF labels, a 'val' folder, no data.yaml."""
    import cv2
    import numpy as np

    data = tmp_path / "export"
    sizes = {"wide.jpg": (160, 90), "tall.JPG": (60, 100), "grey.png": (80, 60), "rgba.png": (64, 64), "deep.png": (96, 72)}
    for split in ("train", "val"):
        (data / "images" / split).mkdir(parents=True)
        (data / "labels" / split).mkdir(parents=True)
        for name, (w, h) in sizes.items():
            img = np.full((h, w, 3), 60, np.uint8)
            cv2.rectangle(img, (w // 4, h // 4), (w // 2, h // 2), (80, 220, 90), -1)
            if name == "grey.png":
                img = img[..., 1]
            elif name == "rgba.png":
                img = np.dstack([img, np.full((h, w), 255, np.uint8)])
            elif name == "deep.png":
                img = img.astype(np.uint16) * 257
            cv2.imwrite(str(data / "images" / split / name), img)
            (data / "labels" / split / f"{name.rsplit('.', 1)[0]}.txt").write_bytes(b"0 0.375 0.375 0.25 0.25\r\n")
    run = tmp_path / "run"
    assert main(["train", "--data", str(data), "--config", "smoke", "--out", str(run), "--img-size", "64"]) == 0
    capsys.readouterr()
    images = [str(data / "images" / "val" / n) for n in sizes]
    overlays = tmp_path / "overlays"
    assert main(["detect", "--weights", str(run / "model.pt"), *images, "--conf", "0.001", "--json",
                 "--save-overlays", str(overlays)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["synthetic_model"] is False
    for r, (w, h) in zip(out["images"], sizes.values(), strict=True):
        assert (r["width"], r["height"]) == (w, h)
        assert cv2.imread(r["overlay"]).shape == (h, w, 3)
        b = np.asarray(r["boxes"]).reshape(-1, 4)
        assert (b[:, [0, 2]] <= w).all() and (b[:, [1, 3]] <= h).all() and (b >= 0).all()
    assert main(["evaluate-detector", "--weights", str(run / "model.pt"), "--data", str(data), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["synthetic"] is False and m["n_images"] == 5 and m["n_ground_truth"] == 5
    (data / "data.yaml").write_text("train: images/train\nval: images/val\nnc: 2\nnames: [leaf, stalk]\n")
    assert main(["evaluate-detector", "--weights", str(run / "model.pt"), "--data", str(data), "--json"]) == 2
    err = capsys.readouterr().err
    assert "2 classes (leaf, stalk)" in err and len(err.strip().splitlines()) == 1


def test_training_on_labels_without_boxes_is_refused(tmp_path, capsys):
    data = make_shapes_dataset(tmp_path / "data", n_train=4, n_test=2, seed=3)
    for lab in (data / "labels" / "train").glob("*.txt"):
        lab.write_text("")
    assert main(["train", "--data", str(data), "--config", "smoke", "--out", str(tmp_path / "run")]) == 2
    assert "no labelled boxes" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_train_set_changes_any_other_setting_and_refuses_what_it_cannot_take(trained, tmp_path, capsys):
    """--set NAME=VALUE reaches every TrainConfig field without a flag of its own: the run trains with the
    values given (the checkpoint's network decodes with scale_x_y 2, its config records them)."""
    from leafkit.detect.infer import Detector

    data, _ = trained
    run = tmp_path / "nb"
    assert main(["train", "--data", str(data), "--config", "smoke", "--out", str(run), "--img-size", "64",
                 "--set", "neighbour_cells=true", "--set", "scale_xy=2", "--set", "ema_decay=0.9"]) == 0
    det = Detector.load(run / "model.pt")
    assert det.model.scales_xy == [2.0, 2.0]
    cfg = det.meta["config"]
    assert cfg["neighbour_cells"] is True and cfg["scale_xy"] == 2.0 and cfg["ema_decay"] == 0.9
    assert cfg["box_loss"] == "giou" and cfg["name"] == "smoke"  # the rest is smoke's
    capsys.readouterr()
    for bad, said in ((["--set", "nope=1"], "no TrainConfig setting 'nope'; the settings: arch"),
                      (["--set", "epochs=3"], "no TrainConfig setting 'epochs' for --set: it has an option of its own, --epochs"),
                      (["--set", "neighbour_cells=maybe"], "neighbour_cells takes true or false"),
                      (["--set", "lr"], "expected NAME=VALUE")):
        with pytest.raises(SystemExit) as e:
            main(["train", "--data", str(data), "--config", "smoke", "--out", str(tmp_path / "x"), *bad])
        assert e.value.code == 2 and said in capsys.readouterr().err
    # a value TrainConfig refuses is one error line, and nothing is written
    assert main(["train", "--data", str(data), "--config", "smoke", "--out", str(tmp_path / "y"),
                 "--set", "neighbour_cells=true"]) == 2
    assert "neighbour_cells needs box_loss giou and scale_xy >= 2" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()
