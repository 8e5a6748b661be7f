"""Bad input to `leafkit batch` and `leafkit evaluate`: one clear line (or a failed frame with its reason),
the right exit status, and nothing lost or half written."""

from __future__ import annotations

import json
import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from leafkit import batch, cli, evaluate
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter, LeafkitError

# per-frame functions for --func, written to a module the CLI (and its worker processes) import
FUNCS_SRC = textwrap.dedent(
    """
    from leafkit import batch

    def no_status(ref):
        return [{"frame": ref.frame, "box_index": 0}]

    def good(ref):
        return [batch.estimate_row(ref, 0, [0, 0, 4, 4], {"angles_deg": [10.0]}, boxes_source="test")]
    """
)


def _no_status(ref):
    return [{"frame": ref.frame, "box_index": 0}]


def _good(ref):
    return [batch.estimate_row(ref, 0, [0, 0, 4, 4], {"angles_deg": [10.0]}, boxes_source="test")]


def make_npy_dataset(root: Path, n: int = 3, split: str = "field") -> Path:
    """n frames of .npy depth, each with one truth leaf (what the batch engine needs, no fusion)."""
    for sub in ("depth", "truth"):
        (root / sub / split).mkdir(parents=True, exist_ok=True)
    for i in range(n):
        np.save(root / "depth" / split / f"f{i}.npy", np.full((48, 64), 0.5, np.float32))
        leaf = {"box": [4, 4, 20, 20], "target": True, "segments": [{"rolling_angle_deg": 10.0}]}
        (root / "truth" / split / f"f{i}.json").write_text(json.dumps({"synthetic": True, "leaves": [leaf]}))
    return root


def make_truth_dataset(root: Path, n: int = 2, bad_depth: tuple[int, ...] = ()) -> Path:
    """A dataset in the synthetic layout with valid truth; frames in ``bad_depth`` have a truncated depth PNG,
    the others a valid one and no leaf (so nothing needs fusion)."""
    import cv2

    for sub in ("depth", "truth"):
        (root / sub / "test").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        depth = root / "depth" / "test" / f"f{i}.png"
        leaves = []
        if i in bad_depth:
            depth.write_bytes(b"\x89PNG\r\n\x1a\n truncated")
            leaves = [{"box": [0, 0, 8, 8], "target": True, "distance_m": 0.5, "visible_fraction": 1.0,
                       "segments": [{"index": 0, "rolling_angle_deg": 20.0, "n_pixels": 500}]}]  # fmt: skip
        else:
            assert cv2.imwrite(str(depth), np.full((48, 64), 500, np.uint16))
        (root / "truth" / "test" / f"f{i}.json").write_text(json.dumps({"synthetic": True, "leaves": leaves}))
    return root


@pytest.fixture
def funcs(tmp_path, monkeypatch):
    mod = tmp_path / "funcmods"
    mod.mkdir()
    (mod / "badfuncs.py").write_text(FUNCS_SRC)
    monkeypatch.syspath_prepend(str(mod))
    monkeypatch.setenv("PYTHONPATH", str(mod))  # for the LocalCluster's worker processes
    yield "badfuncs"
    sys.modules.pop("badfuncs", None)


# ------------------------------------------------------------------ 1. rows a --func returns


def test_rows_without_status_are_a_failed_frame_not_a_written_part(client, tmp_path):
    ds = make_npy_dataset(tmp_path / "ds")
    refs = batch.discover_frames([ds])
    out = tmp_path / "o"
    s = batch.run_batch(refs, _no_status, out, client=client, config={"f": "no_status"}, progress=False)
    got = batch.read_results(out)
    assert s.frames_failed == 3 and (got.status == "failed").all() and (got.box_index == batch.FRAME_ROW).all()
    assert got.error.str.contains("no 'status' key").all()
    assert batch.read_manifest(out)["state"] == "finished"
    # a rerun does not silently skip them as done: they are reported as still failed
    again = batch.run_batch(refs, _no_status, out, client=client, config={"f": "no_status"}, progress=False)
    assert again.frames_processed == 0 and again.failed_earlier == [r.frame for r in refs]
    assert all("no 'status' key" in again.errors[r.frame] for r in refs)


@pytest.mark.parametrize(
    "result, why",
    [
        ({"status": "ok", "box_index": 0}, "expected a list of row dicts, got dict"),
        (None, "got NoneType"),
        (["ok"], "row 0: expected a dict"),
        ([{"status": "ok"}], "no 'box_index' key"),
        ([{"status": "", "box_index": 0}], "'status' must be a non-empty string"),
        ([{"status": "ok", "box_index": 1.0}], "'box_index' must be an integer"),
        ([{"status": "ok", "box_index": 0}, {"status": "ok", "box_index": 0}], "appears twice"),
        ([{"status": "ok", "box_index": 0, "angle": 3.0}], "not batch columns: ['angle']"),
        ([{"status": "ok", "box_index": 0, "score": "high"}], "do not fit the batch columns"),
    ],
)
def test_bad_rows_become_one_failed_row_with_the_reason(result, why):
    ref = batch.FrameRef(frame="d/s/f0", source="d", split="s", name="f0")
    (row,) = batch.process_one(lambda r: result, ref)
    assert row["status"] == "failed" and row["box_index"] == batch.FRAME_ROW and row["frame"] == "d/s/f0"
    assert why in row["error"] and row["error"].startswith("InvalidParameter:")
    batch.rows_frame([row])  # the failed row itself fits the schema


def test_cli_func_without_status_exits_1_naming_the_reason(funcs, tmp_path, capsys):
    ds = make_npy_dataset(tmp_path / "ds", n=2)
    cmd = ["batch", str(ds), "--out", str(tmp_path / "o"), "--workers", "1", "--func", f"{funcs}:no_status"]
    assert cli.main(cmd) == cli.EXIT_FAILURE
    out = capsys.readouterr().out
    assert "2 failed" in out and out.count("no 'status' key") == 2
    assert batch.read_manifest(tmp_path / "o")["state"] == "finished"


# ------------------------------------------------------------------ 2. --scheduler


@pytest.mark.parametrize("address", ["bogus", "tcp://host", "foo://host:8786", "host:notaport", "tcp://host:0"])
def test_malformed_scheduler_address_is_refused_before_anything_is_written(tmp_path, capsys, address):
    ds = make_npy_dataset(tmp_path / "ds", n=1)
    refs = batch.discover_frames([ds])
    with pytest.raises(InvalidParameter, match="scheduler"):
        batch.run_batch(refs, _good, tmp_path / "o", scheduler=address, config={"f": "good"}, progress=False)
    assert not (tmp_path / "o").exists()
    assert cli.main(["batch", str(ds), "--out", str(tmp_path / "o2"), "--scheduler", address]) == 2
    err = capsys.readouterr().err
    assert "--scheduler" in err and "tcp://HOST:8786" in err and not (tmp_path / "o2").exists()


def test_scheduler_that_does_not_answer_is_one_error_and_leaves_the_output_as_it_was(client, tmp_path):
    import dask

    ds = make_npy_dataset(tmp_path / "ds", n=2)
    refs = batch.discover_frames([ds])
    out = tmp_path / "o"
    batch.run_batch(refs[:1], _good, out, client=client, config={"f": "good"}, progress=False)
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        for resume in (True, False):  # --no-resume must not delete the frame written before the cluster is there
            with pytest.raises(LeafkitError, match=r"tcp://127\.0\.0\.1:1.*no dask scheduler answered"):
                batch.run_batch(
                    refs, _good, out, scheduler="tcp://127.0.0.1:1", config={"f": "good"}, progress=False, resume=resume
                )  # fmt: skip
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    assert batch.read_manifest(out)["state"] == "finished"


def test_a_batch_that_stops_says_so_in_the_manifest_and_the_next_run_reports_it(client, tmp_path, monkeypatch):
    from leafkit.errors import OutputError

    ds = make_npy_dataset(tmp_path / "ds", n=2)
    refs = batch.discover_frames([ds])
    out = tmp_path / "o"

    def full_disk(*a, **k):
        raise OutputError("cannot write part: No space left on device")

    with monkeypatch.context() as m:
        m.setattr(batch, "write_part", full_disk)
        with pytest.raises(OutputError):
            batch.run_batch(refs, _good, out, client=client, config={"f": "good"}, progress=False)
    man = batch.read_manifest(out)
    assert man["state"] == "interrupted" and "No space left" in man["error"]
    s = batch.run_batch(refs, _good, out, client=client, config={"f": "good"}, progress=False)
    assert s.previous_run_unfinished and "did not finish" in s.previous_run_unfinished
    assert s.frames_processed == 2 and batch.read_manifest(out)["state"] == "finished"
    # a manifest left 'running' (the batch was killed) is reported the same way
    man = batch.read_manifest(out)
    (out / batch.MANIFEST).write_text(json.dumps({**man, "state": "running"}))
    s = batch.run_batch(refs, _good, out, client=client, config={"f": "good"}, progress=False)
    assert "'running'" in s.previous_run_unfinished and s.frames_skipped == 2
    assert (
        batch.run_batch(refs, _good, out, client=client, config={"f": "good"}, progress=False).previous_run_unfinished
        is None
    )


# ------------------------------------------------------------------ 3. failures are not exit 0


def test_corrupt_rig_yaml_fails_every_frame_with_its_reason_and_exit_1(tmp_path, capsys):
    ds = make_npy_dataset(tmp_path / "d_rig_junk", n=3)
    (ds / "rig.yaml").write_text("color: [1, 2\n")
    out = tmp_path / "b5"
    assert cli.main(["batch", str(ds), "--out", str(out), "--workers", "1"]) == cli.EXIT_FAILURE
    text = capsys.readouterr().out
    assert "3 failed" in text and text.count("rig.yaml") == 3 and "FileFormatError" in text
    # the rerun processes nothing but still says the frames are failed, and why
    assert cli.main(["batch", str(ds), "--out", str(out), "--workers", "1"]) == cli.EXIT_FAILURE
    text = capsys.readouterr().out
    assert "0 processed" in text and "failed earlier" in text and text.count("rig.yaml") == 3
    assert "--retry-failed" in text
    assert cli.main(["batch", str(ds), "--out", str(out), "--json"]) == cli.EXIT_FAILURE
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames_failed_in_output"] == 3 and len(summary["failed_earlier"]) == 3
    assert all("rig.yaml" in e for e in summary["errors"].values())


def test_evaluate_synthetic_reports_failed_frames_and_exits_1_when_all_failed(tmp_path, capsys):
    ds = make_truth_dataset(tmp_path / "d_trunc_depth", n=2, bad_depth=(0, 1))
    code = cli.main(["evaluate", "synthetic", "--dataset", str(ds), "--no-detector", "--frames", "2"])
    text = capsys.readouterr().out
    assert code == cli.EXIT_FAILURE
    assert "2 of 2 frames failed" in text and "f0.png" in text and "f1.png" in text and "every frame failed" in text
    code = cli.main(["evaluate", "synthetic", "--dataset", str(ds), "--no-detector", "--frames", "2", "--json"])
    m = json.loads(capsys.readouterr().out)
    assert code == cli.EXIT_FAILURE and m["frames_failed_truth_boxes"] == 2
    assert all("FileFormatError" in line for line in m["failed_frames"]["truth_boxes"])
    # one failed frame of two: reported, but the run measured something
    ds = make_truth_dataset(tmp_path / "half", n=2, bad_depth=(0,))
    assert cli.main(["evaluate", "synthetic", "--dataset", str(ds), "--no-detector", "--frames", "2"]) == 0
    text = capsys.readouterr().out
    assert "1 of 2 frames failed" in text and "f0.png" in text


# ------------------------------------------------------------------ 4. thresholds and seeds


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_distance_m": math.nan},
        {"max_distance_m": -1},
        {"min_visible_fraction": 2},
        {"min_visible_fraction": math.nan},
        {"min_segment_pixels": -5},
        {"min_segment_pixels": 2.5},
        {"min_weight": -1},
        {"min_weight": 2},
        {"max_view_deg": math.nan},
        {"max_view_deg": 200},
        {"merge_within_deg": math.nan},
        {"iou_threshold": math.nan},
        {"score_threshold": 1.5},
        {"seed": -1},
        {"n_frames": 0},
        {"pairing": "best"},
    ],
)
def test_synthetic_evaluation_refuses_nonsense_thresholds(tmp_path, kwargs):
    name = next(iter(kwargs))
    with pytest.raises(InvalidParameter, match=name):
        evaluate.synthetic_field_evaluation(tmp_path, detector=False, progress=False, **kwargs)


def test_match_frame_refuses_nan_thresholds():
    truth = {"leaves": [{"box": [0, 0, 10, 10], "segments": [{"rolling_angle_deg": 10.0}], "distance_m": 5.0}]}
    est = [{"angles_deg": [12.0], "weights": [1.0]}]
    assert evaluate.match_frame(est, [[0, 0, 10, 10]], truth, max_distance_m=0.8).n_truth_leaves == 0
    with pytest.raises(InvalidParameter, match="max_distance_m"):
        evaluate.match_frame(est, [[0, 0, 10, 10]], truth, max_distance_m=math.nan)
    with pytest.raises(InvalidParameter, match="min_weight"):
        evaluate.match_frame(est, [[0, 0, 10, 10]], truth, min_weight=-1)


@pytest.mark.parametrize(
    "argv, option",
    [
        (["synthetic", "--max-distance", "nan"], "--max-distance"),
        (["synthetic", "--max-distance", "-1"], "--max-distance"),
        (["synthetic", "--min-visible", "2"], "--min-visible"),
        (["synthetic", "--min-segment-pixels", "-5"], "--min-segment-pixels"),
        (["synthetic", "--min-weight", "-1"], "--min-weight"),
        (["synthetic", "--min-weight", "2"], "--min-weight"),
        (["synthetic", "--max-view", "nan"], "--max-view"),
        (["synthetic", "--seed", "-1"], "--seed"),
        (["synthetic", "--frames", "0"], "--frames"),
        (["table-5-1", "--seed", "-1"], "--seed"),
    ],
)
def test_cli_evaluate_refuses_nonsense_options_as_usage_errors(tmp_path, capsys, argv, option):
    with pytest.raises(SystemExit) as exc:
        cli.main(["evaluate", *argv, *(["--dataset", str(tmp_path)] if argv[0] == "synthetic" else [])])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and "Traceback" not in err


def test_table_summary_refuses_a_negative_seed():
    with pytest.raises(InvalidParameter, match="seed"):
        evaluate.table_5_1_summary(seed=-1, n_resamples=200)


# ------------------------------------------------------------------ 5. malformed files


@pytest.mark.parametrize(
    "body, why",
    [
        ("1,2.0,abc\n", "expected a number, found 'abc'"),
        ("1,nan,3\n", "'nan' (not a number)"),
        ("1,inf,3\n", "'inf' (not finite)"),
        ("1.5,2,3\n2,3,4\n", "expected an integer leaf id, found '1.5'"),
        ("1,2.0,\n", "empty"),
    ],
)
def test_table_csv_cells_are_checked_one_by_one(tmp_path, capsys, body, why):
    bad = tmp_path / "t.csv"
    bad.write_text("leaf,measured_deg,computed_deg\n" + body)
    with pytest.raises(FileFormatError, match="t.csv") as exc:
        evaluate.load_table_5_1(bad)
    assert why in str(exc.value) and "row 1" in str(exc.value)
    if "nan" in body:
        assert "empty" not in str(exc.value)
    assert cli.main(["evaluate", "table-5-1", "--csv", str(bad), "--resamples", "200"]) == 2
    assert why in capsys.readouterr().err


def test_table_csv_good_rows_still_read():
    df = evaluate.load_table_5_1()
    assert len(df) == 46 and df["leaf"].dtype.kind == "i" and df["measured_deg"].dtype.kind == "f"


@pytest.mark.parametrize(
    "text, why",
    [
        ('{"leaves": [', "is not valid JSON"),
        ("[1, 2]", "expected a JSON object with 'leaves', got list"),
        ('{"leaves": [{"box": [0, 0, 1]}]}', "leaf 0: expected keys 'box' and 'segments'"),
        ('{"leaves": [{"box": [0, 0, 1], "segments": []}]}', "'box' must be 4 finite numbers"),
        ('{"leaves": [{"box": [0, 0, 1, 1], "segments": [{"n_pixels": 3}]}]}', "segment 0: expected a finite"),
    ],
)
def test_malformed_truth_file_is_named(tmp_path, capsys, text, why):
    ds = make_truth_dataset(tmp_path / "ds", n=2)
    tp = ds / "truth" / "test" / "f1.json"
    tp.write_text(text)
    with pytest.raises(FileFormatError, match=why.replace("[", r"\[")) as exc:
        evaluate.synthetic_field_evaluation(ds, detector=False, progress=False)
    assert str(tp) in str(exc.value)
    assert cli.main(["evaluate", "synthetic", "--dataset", str(ds), "--no-detector"]) == 2
    assert str(tp) in capsys.readouterr().err


def test_missing_detector_is_blamed_on_detector_not_boxes(tmp_path, capsys):
    ds = make_truth_dataset(tmp_path / "ds", n=1)
    with pytest.raises(DataNotFound, match="nothere.pt") as exc:
        evaluate.synthetic_field_evaluation(ds, detector=tmp_path / "nothere.pt", progress=False)
    assert "--boxes" not in str(exc.value)
    assert cli.main(["evaluate", "synthetic", "--dataset", str(ds), "--detector", str(tmp_path / "nothere.pt")]) == 2
    err = capsys.readouterr().err
    assert "--detector" in err and "nothere.pt" in err and "--boxes" not in err


# ------------------------------------------------------------------ 6. recordings without intrinsics


def test_recording_without_intrinsics_fails_instead_of_using_the_thesis_rig(tmp_path, monkeypatch):
    from leafkit.camera import CameraRig
    from leafkit.io import recordings

    def read_frame(path, index, max_dt=0.02):  # a recording whose camera_info was missing or unusable
        return {"rgb": np.zeros((48, 64, 3), np.uint8), "depth_m": np.full((48, 64), 0.5), "rig": None}

    monkeypatch.setattr(recordings, "read_frame", read_frame)
    ref = batch.FrameRef(frame="run1.db3/000000", source=str(tmp_path / "run1.db3"), kind="recording", index=0)
    (row,) = batch.process_one(batch.FusionStep(boxes="truth"), ref)
    assert row["status"] == "failed" and "camera intrinsics" in row["error"] and "--rig" in row["error"]
    # a rig given explicitly is used: the frame gets past the rig (and fails on the missing truth instead)
    rig = tmp_path / "rig.yaml"
    CameraRig.thesis_d435i().to_file(rig)
    (row,) = batch.process_one(batch.FusionStep(boxes="truth", rig=str(rig)), ref)
    assert row["status"] == "failed" and "no truth" in row["error"] and "intrinsics" not in row["error"]


def test_db3_with_unusable_camera_info_names_the_problem(tmp_path):
    pytest.importorskip("pyrealsense2")
    import inspect

    import test_batch

    src = inspect.getsource(test_batch._record_db3)
    src = src.replace("def _record_db3(path, depths, colors):", "def record(path, depths, colors, k):")
    src = src.replace("    k = (100.0, 100.0, w / 2, h / 2)\n", "")
    ns = dict(vars(test_batch))
    exec(compile(src, "record_db3", "exec"), ns)
    rec = tmp_path / "noK.db3"
    ns["record"](
        rec, [np.full((48, 64), 500, np.uint16)] * 2, [np.zeros((48, 64, 3), np.uint8)] * 2, (0.0, 0.0, 32, 24)
    )
    refs = batch.discover_frames([rec])
    rows = batch.run_sequential(refs, batch.FusionStep(boxes="truth"))
    assert len(rows) == 2 and (rows.status == "failed").all()
    assert rows.error.str.contains("--rig").all() and rows.error.str.contains("noK.db3").all()


def test_cli_batch_rig_option(tmp_path, capsys):
    ds = make_npy_dataset(tmp_path / "ds", n=1)
    assert cli.main(["batch", str(ds), "--out", str(tmp_path / "o"), "--rig", str(tmp_path / "none.yaml")]) == 2
    assert "--rig" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_resuming_a_batch_made_with_other_fusion_settings_is_refused(tmp_path):
    """The fusion settings are part of a FusionStep batch's identity: rows made before a change of
    them (e.g. mixture means instead of median component angles) are never mixed with new ones."""
    from dataclasses import asdict

    from leafkit.fusion import FusionParams

    step = batch.FusionStep()
    now = json.loads(json.dumps(step.describe(), default=str))
    assert now["fusion"] == json.loads(json.dumps(asdict(FusionParams())))
    assert now["fusion"]["component_angle"] == "median"
    out = tmp_path / "b"
    out.mkdir()
    before = {k: v for k, v in now.items() if k != "fusion"}  # what an earlier version wrote
    batch._write_manifest(out, before, [], {"state": "finished"})
    with pytest.raises(InvalidParameter, match=r"was written with another configuration \(fusion: None -> "):
        batch._check_out(out, step.describe(), resume=True)  # the message names what differs, not both configs
    batch._write_manifest(out, now, [], {"state": "finished"})
    assert batch._check_out(out, step.describe(), resume=True)["config"] == now


def test_a_second_batch_into_a_folder_being_written_is_refused(client, tmp_path, lock_held_elsewhere):
    from leafkit.errors import OutputError

    ds = make_npy_dataset(tmp_path / "ds", n=2)
    refs = batch.discover_frames([ds])
    out = tmp_path / "o"
    batch.run_batch(refs[:1], _good, out, client=client, config={"f": "good"}, progress=False)
    half = out / ".part-f1.abc.tmp.parquet"
    half.write_bytes(b"the running batch's part, half written")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with lock_held_elsewhere(out):  # the running batch
        for resume in (True, False):
            with pytest.raises(OutputError, match="another leafkit run is writing into"):
                batch.run_batch(refs, _good, out, client=client, config={"f": "good"}, progress=False, resume=resume)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # its part too
    # once it is gone, a new batch removes such leftovers, with --no-resume as well
    s = batch.run_batch(refs, _good, out, client=client, config={"f": "good"}, progress=False, resume=False)
    assert s.frames_processed == 2 and not half.exists()


def test_batch_frame_whose_colour_image_is_not_the_rigs_size_fails_naming_both(tmp_path, monkeypatch):
    """As `leafkit fuse`: a 1280x720 colour image with the 640x480 rig would put every detector box in the
    wrong place; the frame fails with the sizes and the rig named, instead of giving rows."""
    from leafkit.io import recordings

    def read_frame(path, index, max_dt=0.02):
        from leafkit.camera import CameraRig

        return {"rgb": np.zeros((720, 1280, 3), np.uint8), "depth_m": np.full((480, 640), 0.5),
                "rig": CameraRig.thesis_d435i()}

    monkeypatch.setattr(recordings, "read_frame", read_frame)
    # one box, as a detector would give (a recording has no truth)
    monkeypatch.setattr(batch.FusionStep, "frame_boxes", lambda self, frame, rig=None: (np.array([[10.0, 10, 60, 60]]), None))
    ref = batch.FrameRef(frame="run1.db3/000000", source=str(tmp_path / "run1.db3"), kind="recording", index=0)
    (row,) = batch.process_one(batch.FusionStep(boxes="truth"), ref)
    assert row["status"] == "failed"
    assert "colour image is 1280x720" in row["error"] and "640x480" in row["error"] and "camera_info" in row["error"]


@pytest.mark.parametrize("text", ["[1, 2]", '"str"', "null", "\xff\xfe"])
def test_a_manifest_that_is_not_an_object_is_one_error(tmp_path, text):
    out = tmp_path / "o"
    out.mkdir()
    (out / batch.MANIFEST).write_bytes(text.encode("latin-1"))
    with pytest.raises(FileFormatError, match=r"batch manifest .*expected (a JSON object|JSON)"):
        batch.read_manifest(out)
    with pytest.raises(FileFormatError):
        batch._check_out(out, {"f": "good"}, resume=True)
    assert (out / batch.MANIFEST).read_bytes() == text.encode("latin-1")  # left as it was
