"""Recordings as field teams name and make them: odd file names, namespaces, no extrinsic, no pairs."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest
from test_bad_input_synth_recording import N, _bag, _cli
from test_recordings import N_FRAMES, _realsense_db3

from leafkit import batch
from leafkit.errors import DataNotFound, OutputError
from leafkit.io import recordings
from leafkit.io.recordings import NO_EXTRINSIC, extract, open_recording, recording_info


@pytest.fixture(scope="module")
def db3(tmp_path_factory):
    path = tmp_path_factory.mktemp("rs") / "field.db3"
    _realsense_db3(path)
    return path


@pytest.mark.parametrize("name", ["row7 #2.db3", "what?.db3", "row7%41.db3", "a&b=c.db3"])
def test_db3_names_with_uri_characters(db3, tmp_path, name):
    # the SQLite URI used to be f"file:{path}?mode=ro": '#' and '?' cut the name (mode=ro lost, SQLite
    # created an empty file "row7 "), and %41 opened row7A.db3
    rec_path = tmp_path / name
    shutil.copy(db3, rec_path)
    if name == "row7%41.db3":
        (tmp_path / "row7A.db3").write_bytes(b"")  # what the old URI opened instead
    before = sorted(p.name for p in tmp_path.iterdir())
    info = recording_info(rec_path)
    assert info["pairs"] == N_FRAMES
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing created beside it
    fr = recordings.read_frame(rec_path, 1)
    assert fr["depth_mm"].shape == (fr["rig"].depth.height, fr["rig"].depth.width)


@pytest.mark.parametrize("ns", ["/depth_camera", "/irrigation_rig", "/camera"])
def test_stream_kinds_follow_the_encoding_not_the_namespace(tmp_path, ns):
    path = _bag(tmp_path / "ns.bag", ns=ns)
    rec = open_recording(path)
    assert rec.depth_stream.topic == f"{ns}/depth/image_rect_raw"
    assert rec.color_stream.topic == f"{ns}/color/image_raw"
    assert len(rec.pairs()) == N


def test_classification_rules():
    c = recordings._classify
    assert c("/depth_camera/color/image_raw", "rgb8") == "color"  # an explicit colour encoding wins
    assert c("/irrigation_rig/depth/image_raw", "16UC1") == "depth"  # '/ir' inside a word is no infrared
    assert c("/camera/infra1/image_rect_raw", "mono8") == "other"
    assert c("/camera/ir/image", "mono16") == "other"
    assert c("/device_0/sensor_0/Infrared_1/image/data", "mono8") == "other"
    assert c("/camera/depth/compressed", "png") == "depth"  # an ambiguous format goes by the topic
    assert c("/camera/color/image_raw", "mono8") == "color"
    assert c("/camera/aligned_depth_to_color/image_raw", "16UC1") == "depth"


def test_a_recording_without_extrinsic_says_so(tmp_path, capsys):
    path = _bag(tmp_path / "noext.bag")
    summary = extract(path, tmp_path / "ex", progress=False)
    assert summary["rig"] == "rig.yaml" and summary["warning"] == NO_EXTRINSIC
    assert _cli(["recording", "extract", str(path), "--out", str(tmp_path / "ex2")]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "identity" in err and "15 mm" in err
    assert _cli(["recording", "info", str(path)]) == 0
    assert "T_depth_to_color: none recorded" in capsys.readouterr().out
    # fuse on the recording warns too, and --rig replaces the recording's cameras
    assert _cli(["fuse", str(path), "--boxes", "truth"]) == 2  # no truth beside a recording
    assert "warning:" in capsys.readouterr().err


def test_a_recording_with_extrinsic_does_not_warn(db3, tmp_path):
    summary = extract(db3, tmp_path / "ex", progress=False)
    assert summary["extrinsic_source"] and "warning" not in summary


def test_batch_refuses_a_recording_that_gives_no_frame(tmp_path, capsys):
    late = _bag(tmp_path / "late.bag", color_offset_ns=25_000_000, period_ns=100_000_000)  # 10 fps, colour 25 ms late
    with pytest.raises(DataNotFound, match="no depth/colour pairs within 20 ms.*--max-dt-ms"):
        batch.discover_frames([late])
    out = tmp_path / "res.parquet"
    assert _cli(["batch", str(late), "--out", str(out)]) == 2
    assert "late.bag" in capsys.readouterr().err and not out.exists()
    assert len(open_recording(late).pairs(0.03)) == N  # extract --max-dt-ms 30 would pair them


def test_dataset_frame_names_keep_their_dots(tmp_path):
    root = tmp_path / "ds"
    (root / "depth" / "test").mkdir(parents=True)
    names = ["row7.run2_00000", "row7.run2_00001", "2021-07-14.12.30"]
    for n in names:
        np.save(root / "depth" / "test" / f"{n}.npy", np.ones((4, 4), np.float32))
    (root / "depth" / "test" / "Thumbs.db").write_bytes(b"x")  # not a frame
    refs = batch.discover_frames([root])
    assert sorted(r.name for r in refs) == sorted(names)


def test_reading_frames_opens_the_bag_once(tmp_path, monkeypatch):
    from rosbags.rosbag1 import Reader

    path = _bag(tmp_path / "once.bag")
    opened = []
    real_open = Reader.open
    monkeypatch.setattr(Reader, "open", lambda self: (opened.append(1), real_open(self))[1])
    recordings._OPEN.clear()
    n = len(recordings.frame_timestamps(path))
    first = len(opened)  # indexing the recording
    for i in range(n):
        recordings.read_frame(path, i)
    assert len(opened) - first <= 1  # one reader kept for random access, not one per message


def test_batch_into_a_new_folder_is_locked_once_created(tmp_path, monkeypatch):
    # two batches into one new folder: the one that finds it created and locked by the other is refused
    import test_batch

    ds = test_batch.make_dataset(tmp_path / "ds", 2)
    out = tmp_path / "res.parquet"
    real = batch._check_out
    holder = []

    def check_then_race(o, cfg, resume):
        old = real(o, cfg, resume)
        o.mkdir()
        holder.append(subprocess.Popen(
            [sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDONLY); "
             "fcntl.flock(fd, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(60)", str(o)],
            stdout=subprocess.PIPE, text=True))
        assert holder[0].stdout.readline().strip() == "locked"
        return old

    monkeypatch.setattr(batch, "_check_out", check_then_race)
    try:
        with pytest.raises(OutputError, match="another leafkit run is writing"):
            batch.run_batch(batch.discover_frames([ds]), test_batch.depth_stats, out, client=None, n_workers=1,
                            processes=False, config=test_batch.CONFIG, progress=False)
    finally:
        for p in holder:
            p.kill()
            p.wait()
    assert list(out.iterdir()) == []  # nothing written into the other run's folder


def test_resuming_after_an_input_changed_is_refused(tmp_path):
    import os

    import test_batch

    from leafkit.errors import InvalidParameter

    ds = test_batch.make_dataset(tmp_path / "ds", 2)
    out = tmp_path / "res.parquet"

    def run(**kw):
        return batch.run_batch(batch.discover_frames([ds]), test_batch.depth_stats, out, n_workers=1, processes=False,
                               config=test_batch.CONFIG, progress=False, **kw)

    assert run().frames_processed == 2
    assert run().frames_processed == 0  # unchanged: resumed, nothing to do
    depth = next((ds / "depth" / "field").glob("*.npy"))
    np.save(depth, np.full((48, 64), 0.5, np.float32))  # the same frame ids, other data
    os.utime(depth, ns=(depth.stat().st_atime_ns, depth.stat().st_mtime_ns + 10**9))
    with pytest.raises(InvalidParameter, match="input\\(s\\) changed since its rows were written"):
        run()
    assert run(resume=False).frames_processed == 2  # --no-resume starts over
    (ds / "rig.yaml").write_text("edited")
    with pytest.raises(InvalidParameter, match="changed"):
        run()


def test_a_season_folder_of_recordings_and_datasets(db3, tmp_path, capsys):
    import test_batch

    season = tmp_path / "season"
    season.mkdir()
    shutil.copy(db3, season / "row1.db3")
    shutil.copy(db3, season / "row2.db3")
    test_batch.make_dataset(season / "plot3", 2)
    (season / "notes.txt").write_text("not an input")
    refs = batch.discover_frames([season])
    # by name; notes.txt is no input
    assert [r.frame.split("/")[0] for r in refs] == ["plot3"] * 2 + ["row1.db3"] * N_FRAMES + ["row2.db3"] * N_FRAMES
    trunc = tmp_path / "cut.bag"
    data = _bag(tmp_path / "whole.bag").read_bytes()
    trunc.write_bytes(data[: int(len(data) * 0.9)])
    assert _cli(["recording", "info", str(trunc)]) == 2
    assert "rosbag reindex" in capsys.readouterr().err


def test_camera_info_of_another_resolution_is_unusable(tmp_path, capsys):
    from test_bad_input_synth_recording import H, W

    path = _bag(tmp_path / "res.bag", color_info_size=(2 * W, 2 * H))
    rec = open_recording(path)
    assert rec.color_stream.camera is None
    assert f"is for {2 * W}x{2 * H} images, the stream's are {W}x{H}" in rec.color_stream.camera_note
    assert rec.depth_stream.camera is not None
    assert _cli(["recording", "extract", str(path), "--out", str(tmp_path / "ex")]) == 0
    assert "no rig.yaml or camera/ written" in capsys.readouterr().err


def test_duplicated_stamps_make_as_many_pairs(tmp_path):
    t0, t1 = 10**9, 10**9 + 33_333_333
    rec = open_recording(_bag(tmp_path / "dup.bag", stamps=[t0, t0, t1, t1]))
    pairs = rec.pairs()
    assert len(pairs) == N  # each depth frame gets a colour frame of its own time, none is dropped
    assert sorted(p[0] for p in pairs) == list(range(N)) and sorted(p[1] for p in pairs) == list(range(N))
    assert all(p[2] == p[3] for p in pairs)
    late = open_recording(_bag(tmp_path / "far.bag", color_offset_ns=25_000_000, period_ns=100_000_000))
    assert late.pairs() == []  # nothing within 20 ms: no pair is made up


def test_extracted_names_number_the_pairs_also_with_every(tmp_path):
    path = _bag(tmp_path / "ev.bag")
    extract(path, tmp_path / "ex", every=2, progress=False)
    names = sorted(p.stem for p in (tmp_path / "ex" / "images" / "test").glob("*.png"))
    assert names == ["ev_00000", "ev_00002"]  # pair numbers, as fuse --index and batch ids count them
    fr = recordings.read_frame(path, 2)
    import cv2

    img = cv2.imread(str(tmp_path / "ex" / "images" / "test" / "ev_00002.png"))[..., ::-1]
    np.testing.assert_array_equal(img, fr["rgb"])


def test_a_wide_max_dt_still_pairs_the_nearest_frames(tmp_path):
    rec = open_recording(_bag(tmp_path / "p.bag"))
    d, c = rec.depth_stream.topic, rec.color_stream.topic
    rec._stamps[d] = [10**9 * k for k in range(1, 6)]  # depth at 1 Hz
    rec._stamps[c] = [10**9 + 33_333_333 * k for k in range(150)]  # colour at 30 Hz, one frame on each second
    rec.__dict__.pop("_pairs_memo", None)
    for max_dt in (0.1, 0.3, 0.5):
        pairs = rec.pairs(max_dt)
        assert len(pairs) == 5 and max(abs(p[2] - p[3]) for p in pairs) < 10**6, max_dt  # the exact matches


def test_resume_checks_weights_and_keeps_fingerprints_of_inputs_left_out(tmp_path):
    import test_batch

    a = test_batch.make_dataset(tmp_path / "a", 2)
    b = test_batch.make_dataset(tmp_path / "b", 2)
    out = tmp_path / "res.parquet"

    def run(inputs):
        return batch.run_batch(batch.discover_frames(inputs), test_batch.depth_stats, out, n_workers=1,
                               processes=False, config=test_batch.CONFIG, progress=False)

    run([a, b])
    run([a])  # b left out this time: its fingerprint stays in the manifest
    assert str(b.resolve()) in batch.read_manifest(out)["inputs"]
    (b / "rig.yaml").write_text("edited")
    from leafkit.errors import InvalidParameter

    with pytest.raises(InvalidParameter, match="changed"):
        run([a, b])
    weights = tmp_path / "model.pt"
    weights.write_bytes(b"w1")
    step = batch.FusionStep(boxes=str(weights))
    fp = batch.input_fingerprints([], step)
    weights.write_bytes(b"w2-retrained")
    assert batch.input_fingerprints([], step) != fp  # retrained weights are another input


def test_upper_case_depth_files_are_frames(tmp_path):
    root = tmp_path / "ds"
    (root / "depth" / "test").mkdir(parents=True)
    np.save(root / "depth" / "test" / "f0.npy", np.ones((4, 4), np.float32))
    (root / "depth" / "test" / "f0.npy").rename(root / "depth" / "test" / "F1.NPY")
    refs = batch.discover_frames([root])
    assert [r.name for r in refs] == ["F1"]
    assert batch.load_frame(refs[0], rgb=False)["depth_m"].shape == (4, 4)


def test_a_clock_that_runs_backwards_extracts_every_pair_by_time(tmp_path):
    import csv

    import cv2

    t = [10**9 + 33_333_333 * k for k in range(N)][::-1]  # header stamps against log order
    path = _bag(tmp_path / "back.bag", stamps=t)
    extract(path, tmp_path / "ex", progress=False)
    rows = list(csv.DictReader(open(tmp_path / "ex" / "frames.csv")))
    assert [r["name"] for r in rows] == [f"back_{k:05d}" for k in range(N)]
    assert [int(r["t_depth_ns"]) for r in rows] == sorted(t)
    for k in range(N):
        img = cv2.imread(str(tmp_path / "ex" / "images" / "test" / f"back_{k:05d}.png"))[..., ::-1]
        np.testing.assert_array_equal(img, recordings.read_frame(path, k)["rgb"])
