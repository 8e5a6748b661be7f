"""Batch engine on a LocalCluster: same rows as sequential, failures recorded, kill + resume exactly once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from leafkit import batch, cli
from leafkit.errors import DataNotFound, InvalidParameter

# A per-frame function that reads the dataset's depth (.npy) and truth boxes, and returns one row per box.
# It stands in for detection + fusion where only the engine is under test; the same source is written
# to a module for the subprocess tests, so both sides run identical code.
FRAME_FUNC_SRC = textwrap.dedent(
    """
    import json, os, time
    from pathlib import Path
    import numpy as np
    from leafkit import batch

    def depth_stats(ref):
        root = Path(ref.source)
        depth = np.load(root / "depth" / ref.split / f"{ref.name}.npy")
        truth = json.loads((root / "truth" / ref.split / f"{ref.name}.json").read_text())
        delay = float(os.environ.get("FRAME_DELAY_S", "0"))
        if delay:
            time.sleep(delay)
        rows = []
        for i, leaf in enumerate(truth["leaves"]):
            x1, y1, x2, y2 = (int(v) for v in leaf["box"])
            patch = depth[y1:y2, x1:x2]
            est = {"angles_deg": [float(np.median(patch)) * 10.0, float(patch.std())],
                   "weights": [0.5, 0.5], "variances": [1.0, 2.0],
                   "grasp_points": [[x1, y1, float(patch.mean())]], "best_grasp_point": [x1, y1, 0.0]}
            rows.append(batch.estimate_row(ref, i, leaf["box"], est, boxes_source="truth"))
        return rows
    """
)
_ns: dict = {}
exec(compile(FRAME_FUNC_SRC, "depth_stats_module", "exec"), _ns)
depth_stats = _ns["depth_stats"]
CONFIG = {"function": "depth_stats"}


def make_dataset(root: Path, n: int, split: str = "field", corrupt: tuple[int, ...] = ()) -> Path:
    rng = np.random.default_rng(5)
    for sub in ("depth", "truth", "images"):
        (root / sub / split).mkdir(parents=True, exist_ok=True)
    for i in range(n):
        name = f"frame_{i:04d}"
        depth = rng.uniform(0.3, 1.2, size=(48, 64)).astype(np.float32)
        if i in corrupt:
            (root / "depth" / split / f"{name}.npy").write_bytes(b"\x93NUMPY garbage, not an array")
        else:
            np.save(root / "depth" / split / f"{name}.npy", depth)
        k = 1 + i % 3
        leaves = [
            {"box": [4 + 10 * j, 4, 12 + 10 * j, 20], "target": True, "segments": [{"rolling_angle_deg": 10.0}]}
            for j in range(k)
        ]
        if i % 5 == 4:
            leaves = []  # a frame without leaves
        (root / "truth" / split / f"{name}.json").write_text(json.dumps({"synthetic": True, "leaves": leaves}))
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("ds") / "field_ds", 10, corrupt=(3,))


def test_discover_frames(dataset, tmp_path):
    refs = batch.discover_frames([dataset])
    assert len(refs) == 10 and refs[0].frame == "field_ds/field/frame_0000" and refs[0].split == "field"
    with pytest.raises(DataNotFound, match="nowhere"):
        batch.discover_frames([tmp_path / "nowhere"])
    with pytest.raises(DataNotFound, match="split 'train'"):
        batch.discover_frames([dataset], split="train")
    with pytest.raises(InvalidParameter, match="unique"):
        batch.discover_frames([dataset, dataset])


def test_batch_equals_sequential_and_records_failure(client, dataset, tmp_path):
    refs = batch.discover_frames([dataset])
    seq = batch.run_sequential(refs, depth_stats)
    out = tmp_path / "r.parquet"
    s = batch.run_batch(refs, depth_stats, out, client=client, config=CONFIG, progress=False)
    got = batch.read_results(out)
    # which rows differ, if any (one CI run under load once lost a row here; this names it next time)
    differ = set(zip(seq.frame, seq.box_index)) ^ set(zip(got.frame, got.box_index))
    assert not differ, (sorted(differ), s, sorted(p.name for p in out.iterdir()))
    pd.testing.assert_frame_equal(got, seq)
    # the corrupt depth file is one failed row with its error; the other frames went on
    failed = got[got.status == "failed"]
    assert failed.frame.tolist() == ["field_ds/field/frame_0003"]
    assert failed.error.iloc[0].startswith("ValueError:") and "format version" in failed.error.iloc[0]
    assert failed.box_index.iloc[0] == batch.FRAME_ROW
    assert s.frames_failed == 1 and s.failed == ["field_ds/field/frame_0003"]
    assert set(got.frame) == {r.frame for r in refs}  # every frame is in the output
    assert got[got.status == "no_boxes"].frame.tolist() == ["field_ds/field/frame_0004", "field_ds/field/frame_0009"]
    ok = got[got.status == "ok"]
    assert len(ok) == sum(1 + i % 3 for i in range(10) if i % 5 != 4 and i != 3)
    # rows are the function's values, with list columns intact
    row = ok.iloc[0]
    assert list(row.box) == [4.0, 4.0, 12.0, 20.0] and len(row.angles_deg) == 2 and len(row.grasp_points[0]) == 3
    # pandas reads the folder as one dataset too (the manifest and temporaries are skipped)
    assert len(pd.read_parquet(out)) == len(got)
    man = batch.read_manifest(out)
    assert man["complete"] and man["frames_total"] == 10 and man["config"] == CONFIG


def test_resume_skips_written_frames_and_retry_failed(client, dataset, tmp_path):
    refs = batch.discover_frames([dataset])
    out = tmp_path / "r.parquet"
    first = batch.run_batch(refs[:4], depth_stats, out, client=client, config=CONFIG, progress=False)
    assert first.frames_processed == 4
    part = out / batch.part_name(refs[0].frame)
    mtime = part.stat().st_mtime_ns
    again = batch.run_batch(refs, depth_stats, out, client=client, config=CONFIG, progress=False)
    assert again.frames_skipped == 4 and again.frames_processed == 6
    assert part.stat().st_mtime_ns == mtime  # not rewritten
    retry = batch.run_batch(refs, depth_stats, out, client=client, config=CONFIG, progress=False, retry_failed=True)
    assert retry.frames_processed == 1 and retry.failed == ["field_ds/field/frame_0003"]
    got = batch.read_results(out)
    assert got.groupby("frame").box_index.apply(lambda b: b.is_unique).all()
    pd.testing.assert_frame_equal(got, batch.run_sequential(refs, depth_stats))
    # another configuration into the same folder is refused, naming the folder
    with pytest.raises(InvalidParameter, match="r.parquet"):
        batch.run_batch(refs, depth_stats, out, client=client, config={"function": "other"}, progress=False)


def test_killed_batch_restarts_to_every_frame_exactly_once(client, tmp_path):
    """SIGKILL the console script (and its workers) mid-batch, then run the same command again."""
    ds = make_dataset(tmp_path / "kill_ds", 16)
    mod = tmp_path / "mod"
    mod.mkdir()
    (mod / "framefuncs.py").write_text(FRAME_FUNC_SRC)
    out = tmp_path / "k.parquet"
    env = {**os.environ, "PYTHONPATH": str(mod), "FRAME_DELAY_S": "0.25", "TQDM_DISABLE": "1"}
    cmd = [
        str(Path(sys.executable).with_name("leafkit")),
        "batch", str(ds), "--out", str(out), "--workers", "1", "--func", "framefuncs:depth_stats", "--json",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(list(out.glob("part-*.parquet"))) < 3:
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the whole session we started: the CLI and its worker
        proc.wait(timeout=30)
    written = len(list(out.glob("part-*.parquet")))
    assert 3 <= written < 16, written
    # a temporary left by a write the kill interrupted is ignored and cleaned up
    (out / ".part-0000.x.tmp.parquet").write_bytes(b"PAR1 half written")
    env["FRAME_DELAY_S"] = "0"
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["frames_skipped"] == written and summary["frames_processed"] == 16 - written
    got = batch.read_results(out)
    assert sorted(got.frame.unique()) == [f"kill_ds/field/frame_{i:04d}" for i in range(16)]
    assert not got.duplicated(["frame", "box_index"]).any()
    assert not list(out.glob(".part-*"))
    pd.testing.assert_frame_equal(got, batch.run_sequential(batch.discover_frames([ds]), depth_stats))


def test_cli_errors_name_the_input(tmp_path, capsys):
    assert cli.main(["batch", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "missing" in capsys.readouterr().err
    ds = make_dataset(tmp_path / "d", 1)
    assert cli.main(["batch", str(ds), "--out", str(tmp_path / "o"), "--func", "nomodule_xyz:f"]) == 2
    assert "nomodule_xyz" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:  # --workers is checked by its argparse type: a usage error
        cli.main(["batch", str(ds), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert usage.value.code == 2
    assert "--workers" in capsys.readouterr().err
    (tmp_path / "file.parquet").write_text("x")
    with pytest.raises(InvalidParameter, match="file.parquet"):
        batch.run_batch([], depth_stats, tmp_path / "file.parquet", config=CONFIG, progress=False)


def load_only(ref):
    """Per-frame function over the real frame reader: one row per truth box with the box's median depth."""
    fr = batch.load_frame(ref)
    rows = []
    for i, leaf in enumerate(fr["truth"]["leaves"]):
        x1, y1, x2, y2 = (int(v) for v in leaf["box"])
        est = {"angles_deg": [float(np.median(fr["depth_m"][y1:y2, x1:x2]))]}
        rows.append(batch.estimate_row(ref, i, leaf["box"], est, timestamp=fr["timestamp"], boxes_source="truth"))
    return rows


def test_corrupt_depth_png_is_a_failed_frame_naming_the_file(client, tmp_path):
    import cv2

    root = tmp_path / "png_ds"
    for sub in ("depth", "truth"):
        (root / sub / "test").mkdir(parents=True)
    for i in range(4):
        d = (np.full((48, 64), 500 + 100 * i)).astype(np.uint16)
        cv2.imwrite(str(root / "depth" / "test" / f"f{i}.png"), d)
        truth = {"synthetic": True, "timestamp": 10.0 + i, "leaves": [{"box": [0, 0, 8, 8], "segments": []}]}
        (root / "truth" / "test" / f"f{i}.json").write_text(json.dumps(truth))
    (root / "depth" / "test" / "f2.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    refs = batch.discover_frames([root])
    s = batch.run_batch(refs, load_only, tmp_path / "o", client=client, config={"f": "load_only"}, progress=False)
    got = batch.read_results(tmp_path / "o")
    assert s.frames_failed == 1 and len(got) == 4
    bad = got[got.status == "failed"].iloc[0]
    assert bad.frame == "png_ds/test/f2" and "FileFormatError" in bad.error and "f2.png" in bad.error
    ok = got[got.status == "ok"]
    assert ok.angles_deg.map(lambda a: a[0]).tolist() == pytest.approx([0.5, 0.6, 0.8])  # millimetres -> metres
    assert ok.timestamp.tolist() == [10.0, 11.0, 13.0]


def _record_db3(path, depths, colors):
    """A RealSense .db3 with known frames, written by pyrealsense2's software device and recorder."""
    rs = pytest.importorskip("pyrealsense2")
    h, w = depths[0].shape
    sd = rs.software_device()
    depth_s, color_s = sd.add_sensor("Depth"), sd.add_sensor("Color")

    def stream(kind, uid, bpp, fmt, k):
        i = rs.intrinsics()
        i.width, i.height = w, h
        i.fx, i.fy, i.ppx, i.ppy = k
        i.model, i.coeffs = rs.distortion.brown_conrady, [0.0] * 5
        v = rs.video_stream()
        v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, w, h, 30, bpp, fmt
        v.intrinsics = i
        return v

    k = (100.0, 100.0, w / 2, h / 2)
    dprof = depth_s.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16, k))
    cprof = color_s.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8, k))
    depth_s.add_read_only_option(rs.option.depth_units, 0.001)
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    dprof.register_extrinsics_to(cprof, ext)
    recorder = rs.recorder(str(path), sd)
    q = rs.frame_queue(16)
    depth_s.open(dprof)
    color_s.open(cprof)
    depth_s.start(q)
    color_s.start(q)
    for n, (d, c) in enumerate(zip(depths, colors, strict=True)):
        for sensor, prof, img, bpp in ((depth_s, dprof, d, 2), (color_s, cprof, c, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = img, bpp, bpp * w
            f.timestamp, f.domain, f.frame_number = n * 33.3, rs.timestamp_domain.hardware_clock, n
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
        time.sleep(0.04)
    for sensor in (depth_s, color_s):
        sensor.stop()
        sensor.close()
    del recorder  # flushes and closes the file


def centre_depth(ref):
    """Per-frame function over recordings: the median depth of a fixed box."""
    fr = batch.load_frame(ref)
    est = {"angles_deg": [float(np.median(fr["depth_m"][10:30, 10:30]))]}
    return [batch.estimate_row(ref, 0, [10, 10, 30, 30], est, timestamp=fr["timestamp"], boxes_source="fixed")]


def test_batch_reads_recordings_directly(client, tmp_path):
    depths = [np.full((48, 64), 400 + 100 * i, np.uint16) for i in range(3)]
    colors = [np.full((48, 64, 3), 50 * i, np.uint8) for i in range(3)]
    rec = tmp_path / "run1.db3"
    _record_db3(rec, depths, colors)
    refs = batch.discover_frames([rec])
    assert [r.frame for r in refs] == ["run1.db3/000000", "run1.db3/000001", "run1.db3/000002"]
    batch.run_batch(refs, centre_depth, tmp_path / "o", client=client, config={"f": "centre"}, progress=False)
    got = batch.read_results(tmp_path / "o")
    assert got.angles_deg.map(lambda a: a[0]).tolist() == pytest.approx([0.4, 0.5, 0.6])
    assert got.timestamp.is_monotonic_increasing and got.timestamp.notna().all()
    # truth boxes on a recording: each frame is recorded as failed, with the reason
    s = batch.run_batch(refs, batch.FusionStep(boxes="truth"), tmp_path / "f", client=client, progress=False)
    bad = batch.read_results(tmp_path / "f")
    assert s.frames_failed == 3 and bad.error.str.contains("no truth").all()
    with pytest.raises(DataNotFound, match=r"no frame with index 9 \(it has 3 depth/colour pair\(s\), --index 0 to 2\)"):
        from leafkit.commands.fuse import _recording_frame

        _recording_frame(rec, 9)


def test_a_broken_recording_file_is_named(tmp_path):
    from leafkit.errors import LeafkitError

    rec = tmp_path / "run1.bag"
    rec.write_bytes(b"not a bag")
    with pytest.raises(LeafkitError, match=r"run1\.bag"):
        batch.discover_frames([rec])


def test_png_depth_reads_back_as_fusion_converts_the_uint16_image(tmp_path):
    """A frame on disk must give fusion the same metres as the frame in memory (uint16 mm -> float64 m);
    float32 metres differ in the last bits, which moves DBSCAN borders."""
    import cv2

    from leafkit.fusion.points import depth_in_metres

    rng = np.random.default_rng(11)
    mm = rng.integers(250, 4000, size=(48, 64)).astype(np.uint16)
    mm[rng.random(mm.shape) < 0.1] = 0  # missing measurements
    (tmp_path / "depth" / "test").mkdir(parents=True)
    assert cv2.imwrite(str(tmp_path / "depth" / "test" / "f.png"), mm)
    (ref,) = batch.dataset_frames(tmp_path, "test")
    got = batch.load_frame(ref, rgb=False)["depth_m"]
    assert got.dtype == np.float64 and np.array_equal(got == 0, mm == 0)
    # millimetres times 0.001 in float64, 0 read as missing: by hand, and as fusion converts the image
    by_hand = np.where(mm == 0, np.nan, mm.astype(np.float64) * 0.001)
    assert np.array_equal(np.where(mm == 0, np.nan, got), by_hand, equal_nan=True)
    assert np.array_equal(by_hand, depth_in_metres(mm), equal_nan=True)


class _StandInDetector:
    """Three boxes scored 0.9, 0.3 and 0.1; trained (meta) to be used at 0.25."""

    input = "rgb"  # colour only: no depth cue

    def __init__(self, meta):
        self.meta = meta

    def predict(self, rgb, conf_threshold=None, cue=None):
        return np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10]], float), np.array([0.9, 0.3, 0.1])


def test_detector_boxes_use_the_detectors_operating_point(tmp_path, monkeypatch):
    import torch

    from leafkit.detect.infer import CHECKPOINT_FORMAT

    weights = tmp_path / "model.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "state_dict": {}, "sections": [], "config": {"score_threshold": 0.25}},
               weights)  # fmt: skip
    assert batch.detector_operating_point(weights) == 0.25  # read from the checkpoint itself
    monkeypatch.setitem(batch._DETECTORS, str(weights), _StandInDetector({"config": {"score_threshold": 0.25}}))
    frame = {"rgb": np.zeros((20, 60, 3), np.uint8)}
    own = batch.FusionStep(boxes=str(weights))
    assert own.threshold() == 0.25 and own.describe()["score_threshold"] == 0.25
    boxes, scores = own.frame_boxes(frame)
    assert scores.tolist() == [0.9, 0.3] and boxes.shape == (2, 4)
    given = batch.FusionStep(boxes=str(weights), score_threshold=0.5)
    assert given.frame_boxes(frame)[1].tolist() == [0.9] and given.describe()["score_threshold"] == 0.5
    monkeypatch.setitem(batch._DETECTORS, str(weights), _StandInDetector({}))  # a checkpoint without one
    assert batch.FusionStep(boxes=str(weights)).threshold() == 0.5


def test_every_frame_of_a_dataset_is_listed_and_an_empty_layout_is_refused(tmp_path):
    root = make_dataset(tmp_path / "ds", 3)
    import cv2

    for i in range(3):
        cv2.imwrite(str(root / "images" / "field" / f"frame_{i:04d}.png"), np.zeros((48, 64, 3), np.uint8))
    cv2.imwrite(str(root / "images" / "field" / "frame_0009.png"), np.zeros((48, 64, 3), np.uint8))  # no depth
    refs = batch.dataset_frames(root)
    assert [r.name for r in refs] == ["frame_0000", "frame_0001", "frame_0002", "frame_0009"]
    with pytest.raises(DataNotFound, match=r"frame ds/field/frame_0009: no depth file frame_0009\.png"):
        batch.load_frame(refs[-1])  # a failed frame, counted, not a frame left out

    flat = tmp_path / "flat"
    (flat / "depth").mkdir(parents=True)
    np.save(flat / "depth" / "a.npy", np.ones((4, 4)))
    with pytest.raises(DataNotFound, match=r"depth/ has no split folder \(it holds 1 file\(s\) directly, e.g. a\.npy\)"):
        batch.discover_frames([flat])
    empty = tmp_path / "empty"
    (empty / "depth" / "test").mkdir(parents=True)
    with pytest.raises(DataNotFound, match=r"no frames in depth/test/"):
        batch.discover_frames([empty])


def test_truth_boxes_still_check_the_colour_images_size(tmp_path):
    synth = pytest.importorskip("leafkit.synth")
    import cv2

    from leafkit.io.dataset import write_frame

    f = synth.render_frame(9301)
    write_frame(tmp_path / "ds", "test", "f0", f.rgb, f.depth_mm, f.boxes(), truth=f.truth)
    [ref] = batch.dataset_frames(tmp_path / "ds")
    assert len(batch.FusionStep(boxes="truth")(ref)) == len(f.boxes())
    big = cv2.resize(f.rgb, (1280, 720))
    cv2.imwrite(str(tmp_path / "ds" / "images" / "test" / "f0.png"), big[..., ::-1])
    with pytest.raises(InvalidParameter, match=r"its colour image is 1280x720 but the colour camera of .* is 640x480"):
        batch.FusionStep(boxes="truth")(ref)


def test_local_workers_are_bounded_by_the_cpus_and_the_frames(tmp_path):
    root = make_dataset(tmp_path / "few", 2)
    refs = batch.discover_frames([root])
    with pytest.raises(InvalidParameter, match=r"--workers 100000: a LocalCluster takes at most \d+ worker processes"):
        batch.run_batch(refs, depth_stats, tmp_path / "o1", n_workers=100_000, config=CONFIG, progress=False)
    assert not (tmp_path / "o1").exists()  # refused before anything was written
    s = batch.run_batch(refs[:1], depth_stats, tmp_path / "o2", config=CONFIG, progress=False, processes=False)
    assert s.workers == 1 and s.frames_processed == 1  # one frame: one worker, whatever the CPU count


def test_nested_season_folders_and_millimetre_npy_are_named(tmp_path):
    root = make_dataset(tmp_path / "season" / "day1" / "run1", 1)
    with pytest.raises(DataNotFound, match=r"sub-folder\(s\) day1 hold recordings or datasets: give those as inputs"):
        batch.discover_frames([tmp_path / "season"])
    assert len(batch.discover_frames([tmp_path / "season" / "day1"])) == 1  # one level deep: a season folder
    np.save(root / "depth" / "field" / "frame_0000.npy", np.full((48, 64), 640, np.uint16))
    [ref] = batch.discover_frames([root])
    with pytest.raises(Exception, match=r"integer values up to 640: a \.npy depth holds float metres"):
        batch.load_frame(ref)
