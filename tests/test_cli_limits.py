"""Option values at and beyond their sensible limits: usage errors (exit 2) before any work, never a traceback."""

from __future__ import annotations

import pytest
import test_batch

from leafkit.cli import main


def _run(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    return rc, capsys.readouterr().err.strip()


@pytest.mark.parametrize("argv, needle", [
    (["fuse", "x.png", "--boxes", "truth", "--score-threshold", "1"], "argument --score-threshold: must be a number in [0, 1)"),
    (["batch", "ds", "--out", "o", "--score", "1"], "argument --score: must be a number in [0, 1)"),
    (["evaluate", "synthetic", "--score-threshold", "1"], "argument --score-threshold"),
    (["evaluate", "table-5-1", "--resamples", "99"], "argument --resamples: must be an integer in [100, 1000000]"),
    (["evaluate", "table-5-1", "--resamples", "100000000000"], "argument --resamples"),
    (["train", "--data", "d", "--config", "smoke", "--out", "r", "--img-size", "32"], "multiple of 32 in [64, 2048]"),
    (["train", "--data", "d", "--config", "smoke", "--out", "r", "--img-size", "100000000"], "argument --img-size"),
    (["train", "--data", "d", "--config", "smoke", "--out", "r", "--threads", "100000"], "argument --threads"),
    (["synth", "--out", "{tmp}/big", "--n", "99999999999999999999"], "n (number of frames) must be an integer from 1"),
    (["size", "--holes", "100000000000000000000"], "less than one step of 1.8 deg; at most 200 holes"),
    (["size", "--step-angle-deg", "400", "--holes", "1"], "step angle must be at most 360 deg"),
])
def test_limits_are_one_line(argv, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, err = _run([a.format(tmp=tmp_path) for a in argv], capsys)
    assert rc == 2 and needle in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "big").exists() and not (tmp_path / "r").exists() and not (tmp_path / "o").exists()


def test_wrong_kinds_of_path_are_one_line(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, err = _run(["cad", "export", "--out", str(afile), "--parts", "punch", "--no-assembly"], capsys)
    assert rc == 2 and "it is a file, not a folder" in err and afile.read_text() == "x"
    rc, err = _run(["cad", "check", "--params", str(tmp_path)], capsys)
    assert rc == 2 and "is a folder; name the YAML file" in err


def test_cad_numbers_in_exponent_notation(tmp_path, capsys):
    # YAML 1.1 reads 1e2 (no dot) as text; it is still the number 100
    rc1, _ = _run(["cad", "params", "--set", "tray.radius=1e2", "--save", str(tmp_path / "a.yaml")], capsys)
    rc2, _ = _run(["cad", "params", "--set", "tray.radius=100.0", "--save", str(tmp_path / "b.yaml")], capsys)
    assert rc1 == rc2 == 0 and (tmp_path / "a.yaml").read_text() == (tmp_path / "b.yaml").read_text()
    rc, err = _run(["cad", "check", "--set", "tray.radius=abc"], capsys)
    assert rc == 2 and "tray.radius must be a number of mm or 'auto', got 'abc'" in err


def test_batch_refuses_a_folder_of_other_files_and_a_bad_rig_before_any_work(tmp_path, capsys):
    ds = test_batch.make_dataset(tmp_path / "ds", 2)
    parts = tmp_path / "cadout"
    parts.mkdir()
    (parts / "tray.stl").write_text("solid tray\nendsolid tray\n")
    rc, err = _run(["batch", str(ds), "--out", str(parts)], capsys)
    assert rc == 2 and "is a folder of other files (tray.stl" in err
    assert sorted(p.name for p in parts.iterdir()) == ["tray.stl"]
    bad = tmp_path / "rig.yaml"
    bad.write_text("not: a rig\n")
    rc, err = _run(["batch", str(ds), "--out", str(tmp_path / "res"), "--rig", str(bad)], capsys)
    assert rc == 2 and "rig.yaml" in err and not (tmp_path / "res").exists()


def test_calibrate_synth_into_an_earlier_set_leaves_only_the_new_views(tmp_path, capsys):
    out = tmp_path / "boards"
    assert main(["calibrate", "synth", "--out", str(out), "--n", "5"]) == 0
    (out / "mine.txt").write_text("a user's file stays")
    assert main(["calibrate", "synth", "--out", str(out), "--n", "2", "--seed", "5"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["board_000.png", "board_001.png", "mine.txt", "truth.json"]
    capsys.readouterr()


def test_a_truth_file_without_leaves_is_not_one():
    from leafkit.errors import FileFormatError
    from leafkit.io.dataset import target_boxes

    with pytest.raises(FileFormatError, match="expected 'leaves'"):
        target_boxes({}, "truth of x")
    assert target_boxes({"leaves": []}).shape == (0, 4)  # a frame without leaves is fine
    leaves = [{"box": [0, 0, 10, 10], "target": True}, {"box": [5, 5, 20, 20], "target": False}, {"box": [1, 1, 2, 2]}]
    assert target_boxes({"leaves": leaves}).tolist() == [[0, 0, 10, 10], [1, 1, 2, 2]]  # no 'target': a target
    for flag in ("yes", "false", 1, None):  # a string or a number is not a flag: "false" would read as true
        with pytest.raises(FileFormatError, match=r"'target' must be true or false, got"):
            target_boxes({"leaves": [{"box": [0, 0, 1, 1], "target": flag}]}, "truth of x")


def test_an_own_table_is_not_compared_with_the_thesis(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LEAFKIT_DATA", str(tmp_path / "no_data"))  # works without the bundled table too
    own = tmp_path / "own.csv"
    own.write_text("leaf,measured_deg,computed_deg\n1,10,11\n1,20,19\n2,30,33\n2,40,40\n")
    assert main(["evaluate", "table-5-1", "--csv", str(own), "--resamples", "200", "--json"]) == 0
    import json

    out = json.loads(capsys.readouterr().out)
    assert out["source"] == str(own) and "thesis" not in out and out["discrepancies"] == []
    assert out["rmse_deg"] == pytest.approx((1 + 1 + 9 + 0) ** 0.5 / 2, abs=1e-4)


def test_calibration_outputs_never_replace_their_inputs(tmp_path, capsys):
    boards = tmp_path / "b"
    assert main(["calibrate", "synth", "--out", str(boards), "--n", "3"]) == 0
    img = boards / "board_000.png"
    before = img.read_bytes()
    rc, err = _run(["calibrate", "intrinsics", str(boards), "--board", "9x6", "--square", "0.025",
                    "--out", str(img)], capsys)
    assert rc == 2 and "is also an input" in err and img.read_bytes() == before
    from leafkit import calib_io

    cam = tmp_path / "cam.yaml"
    calib_io.write_camera(cam, calib_io.thesis_p2_d2())
    text = cam.read_text()
    rc, err = _run(["calibrate", "extrinsic", "--camera", str(cam), "--images", str(img), "--clouds", str(img),
                    "--board", "7x5", "--square", "0.1", "--out", str(cam)], capsys)
    assert rc == 2 and "is also an input" in err and cam.read_text() == text
