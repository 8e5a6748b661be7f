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


def test_detect_json_and_overlays(trained, tmp_path, capsys):
    data, run = trained
    images = sorted((data / "images" / "test").glob("*.png"))[:2]
    capsys.readouterr()
    rc = main(["detect", "--weights", str(run / "model.pt"), *map(str, images), "--json", "--conf", "0.01",
               "--save-overlays", str(tmp_path / "ov")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["path"] for r in out["images"]] == [str(p) for p in images]
    for r in out["images"]:
        assert len(r["boxes"]) == len(r["scores"]) and (r["width"], r["height"]) == (128, 96)
        assert all(len(b) == 4 for b in r["boxes"]) and all(s >= 0.01 for s in r["scores"])
        assert (tmp_path / "ov" / (r["path"].rsplit("/", 1)[-1][:-4] + "_detections.png")).is_file()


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
