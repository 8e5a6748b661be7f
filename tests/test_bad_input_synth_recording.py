"""Bad input to ``leafkit synth`` and ``leafkit recording``: one clear error, nothing lost, nothing half-written."""

from __future__ import annotations

import json
import shutil
import sqlite3
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from leafkit.cli import main
from leafkit.errors import FileFormatError, InvalidParameter, OutputError
from leafkit.io import dataset as layout
from leafkit.io.recordings import decode_color, decode_depth, extract, open_recording, read_frame

W, H = 32, 24
N = 4


def _cli(argv) -> int:
    """``leafkit ARGV``'s exit status (argparse usage errors exit through SystemExit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def _files(root):
    """Every file under ``root`` with its bytes (the state a failed command must leave as it was)."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _no_leftovers(folder):
    """No hidden temporary folder of a run under ``folder`` (leafkit's go inside the output folder)."""
    return [str(p) for p in folder.rglob(".*")
            if p.name.startswith((".leafkit-tmp.", ".leafkit-backup.")) or p.name.endswith(".tmp")]


# ----------------------------------------------------------------------------- synth


@pytest.fixture(scope="module")
def synth_once(tmp_path_factory):
    """One tiny synthetic dataset (1 frame), copied by each test that changes it."""
    from leafkit.synth import ensure_dataset

    return ensure_dataset(tmp_path_factory.mktemp("synth") / "s", n=1, seed=0, split=(1, 0), progress=False)


@pytest.fixture
def synth_copy(synth_once, tmp_path):
    out = tmp_path / "s1"
    shutil.copytree(synth_once, out)
    return out


def test_synth_negative_seed_leaves_an_existing_dataset_alone(synth_copy, capsys):
    before = _files(synth_copy)
    assert _cli(["synth", "--n", "2", "--out", str(synth_copy), "--seed", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--seed" in err and "Traceback" not in err
    assert _files(synth_copy) == before


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"n": "2"}, "n "),
        ({"n": 0}, "n "),
        ({"workers": -1}, "workers"),
        ({"noise": "loud"}, "noise"),
        ({"rig": "rig.yaml"}, "rig"),
        ({"split": "5/5"}, "split"),
    ],
)
def test_ensure_dataset_checks_every_parameter_before_touching_the_folder(synth_copy, kwargs, match):
    from leafkit.synth import ensure_dataset

    before = _files(synth_copy)
    with pytest.raises(InvalidParameter, match=match):
        ensure_dataset(synth_copy, **{"n": 2, "progress": False, **kwargs})
    assert _files(synth_copy) == before


def test_a_rig_too_large_to_render_is_refused_at_once(synth_copy, tmp_path, capsys):
    import dataclasses

    from leafkit.camera import CameraModel
    from leafkit.synth import ensure_dataset
    from leafkit.synth.render import default_rig

    rig = default_rig()
    bad = dataclasses.replace(rig, color=CameraModel(rig.color.K, rig.color.dist, (1_000_000_000, 480)))
    before = _files(synth_copy)

    with pytest.raises(InvalidParameter, match=r"colour camera's 1000000000x480 px is too large to render"):
        ensure_dataset(synth_copy, n=2, rig=bad, progress=False)
    assert _files(synth_copy) == before
    path = tmp_path / "rig.yaml"
    # in a file the focal length must suit the image size (a camera's, not a typo's): scaled with it
    K = rig.color.K.copy()
    K[0, 0] = K[1, 1] = 1e8
    dataclasses.replace(rig, color=CameraModel(K, rig.color.dist, (1_000_000_000, 480))).to_file(path)
    assert _cli(["synth", "--n", "1", "--workers", "1", "--rig", str(path), "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "too large to render" in err[0] and not (tmp_path / "s").exists()


def test_frame_seed_refuses_a_negative_seed():
    from leafkit.synth.dataset import frame_seed

    with pytest.raises(InvalidParameter, match="seed"):
        frame_seed(-1, 0)


def test_synth_out_that_is_a_file(tmp_path, capsys):
    from leafkit.synth import ensure_dataset

    f = tmp_path / "text.txt"
    f.write_text("mine")
    for out in (f, f / "sub"):
        assert _cli(["synth", "--n", "1", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "is a file" in err and "Traceback" not in err
        with pytest.raises(OutputError, match="is a file"):
            ensure_dataset(out, n=1, progress=False)
    assert f.read_text() == "mine"


def test_failed_regeneration_keeps_the_old_dataset(synth_copy, monkeypatch):
    """Replacing a dataset with other parameters removes the old one only once the new one is rendered."""
    import leafkit.synth.dataset as sd

    before = _files(synth_copy)

    def broken(*a, **k):
        raise RuntimeError("renderer failed")

    monkeypatch.setattr(sd, "_write_one", broken)
    with pytest.raises(RuntimeError, match="renderer failed"):
        sd.ensure_dataset(synth_copy, n=1, seed=5, split=(1, 0), progress=False, workers=1)
    assert _files(synth_copy) == before
    assert not _no_leftovers(synth_copy.parent)


def test_synth_force_regenerates_in_place(synth_copy, capsys):
    """--force used to delete the manifest first, after which the folder was refused as foreign."""
    (synth_copy / "notes.txt").write_text("keep me")
    img = synth_copy / "images" / "train" / "synth_00000.png"
    old = img.stat().st_ino
    args = ["synth", "--n", "1", "--split", "1/0", "--out", str(synth_copy), "--force", "--workers", "1"]
    assert main(args) == 0, capsys.readouterr().err
    assert img.stat().st_ino != old  # a new file
    assert (synth_copy / "notes.txt").read_text() == "keep me"
    assert layout.read_data_yaml(synth_copy)["path"] == str(synth_copy.resolve())  # not the temporary folder
    assert json.loads((synth_copy / "manifest.json").read_text())["seed"] == 0
    assert not _no_leftovers(synth_copy.parent)


# ----------------------------------------------------------------------------- recordings


def _bag(path, depth_encoding="16UC1", short=None, step=None, color_k=(40.0, 40.0, 16.0, 12.0), ns="/camera",
         color_offset_ns=0, period_ns=33_333_333, color_info_size=None, stamps=None):
    """A small realsense2_camera-style ROS 1 bag (raw rgb8 + 16UC1/32FC1, camera_info; no /tf_static).

    ``short``: index of a depth message cut to 100 bytes; ``step``: a wrong row step for every depth message;
    ``ns``: the topics' namespace; ``color_offset_ns``: colour stamps later than depth by this;
    ``period_ns``: time between frames; ``color_info_size``: (w, h) the colour camera_info claims;
    ``stamps``: the N frames' times in ns instead (duplicates allowed).
    """
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types

    def header(ns, frame):
        return T["std_msgs/msg/Header"](
            seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame
        )

    def info(ns, frame, k):
        fx, fy, cx, cy = k
        w, h = color_info_size if (frame == "color" and color_info_size) else (W, H)
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(ns, frame),
            height=h,
            width=w,
            distortion_model="plumb_bob",
            D=np.zeros(5),
            K=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float),
            R=np.eye(3).ravel(),
            P=np.zeros(12),
            binning_x=0,
            binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    rng = np.random.default_rng(0)
    bpp = 4 if depth_encoding == "32FC1" else 2
    with Writer(path) as w:
        c_img = w.add_connection(f"{ns}/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_dep = w.add_connection(f"{ns}/depth/image_rect_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_ci = w.add_connection(f"{ns}/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        c_di = w.add_connection(f"{ns}/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        for i in range(N):
            ns = stamps[i] if stamps is not None else 10**9 + i * period_ns
            if bpp == 4:
                d = rng.uniform(0.3, 2.0, (H, W)).astype("<f4").tobytes()
            else:
                d = rng.integers(1, 5000, (H, W), dtype=np.uint16).astype("<u2").tobytes()
            if i == short:
                d = d[:100]
            dm = T["sensor_msgs/msg/Image"](
                header=header(ns, "depth"),
                height=H,
                width=W,
                encoding=depth_encoding,
                is_bigendian=0,
                step=step or bpp * W,
                data=np.frombuffer(d, np.uint8),
            )
            cm = T["sensor_msgs/msg/Image"](
                header=header(ns + color_offset_ns, "color"),
                height=H,
                width=W,
                encoding="rgb8",
                is_bigendian=0,
                step=3 * W,
                data=rng.integers(0, 256, 3 * W * H, dtype=np.uint8),
            )
            w.write(c_dep, ns, ts.serialize_ros1(dm, "sensor_msgs/msg/Image"))
            w.write(c_img, ns, ts.serialize_ros1(cm, "sensor_msgs/msg/Image"))
            w.write(c_ci, ns, ts.serialize_ros1(info(ns, "color", color_k), "sensor_msgs/msg/CameraInfo"))
            w.write(
                c_di, ns, ts.serialize_ros1(info(ns, "depth", (30.0, 30.0, 16.0, 12.0)), "sensor_msgs/msg/CameraInfo")
            )
    return path


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    return _bag(tmp_path_factory.mktemp("bags") / "good.bag")


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_truncated_depth_message_fails_cleanly_and_writes_nothing(tmp_path, capsys, encoding):
    bag = _bag(tmp_path / "short.bag", depth_encoding=encoding, short=2)
    out = tmp_path / "ex"
    with pytest.raises(FileFormatError, match=r"/camera/depth/image_rect_raw message 2: .*100 bytes"):
        extract(bag, out, progress=False)
    assert not out.exists()  # frames 0-1 are not left behind as a dataset
    assert not _no_leftovers(tmp_path)
    assert _cli(["recording", "extract", str(bag), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "message 2" in err and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(FileFormatError, match="message 2"):
        read_frame(bag, 2)  # random access (batch processing)


def test_fuse_on_a_truncated_recording(tmp_path, capsys):
    bag = _bag(tmp_path / "short.bag", short=2)
    assert _cli(["fuse", str(bag), "--index", "3", "--boxes", "truth"]) == 2
    err = capsys.readouterr().err
    assert "message 2" in err and "Traceback" not in err


def test_depth_with_a_wrong_row_step_is_an_error_not_a_garbage_image(tmp_path):
    # 32FC1 data of the right length but a 16-bit step: used to give a half-width image of garbage
    bag = _bag(tmp_path / "step.bag", depth_encoding="32FC1", step=2 * W)
    with pytest.raises(FileFormatError, match="step"):
        extract(bag, tmp_path / "ex", progress=False)
    assert not (tmp_path / "ex").exists()


def test_decoders_check_sizes():
    def raw(enc, h, w, step, n):
        return SimpleNamespace(encoding=enc, height=h, width=w, step=step, is_bigendian=0, data=np.zeros(n, np.uint8))

    assert decode_depth(raw("16UC1", 2, 3, 6, 12), "sensor_msgs/msg/Image").shape == (2, 3)
    assert decode_depth(raw("16UC1", 2, 3, 8, 16), "sensor_msgs/msg/Image").shape == (2, 3)  # padded rows
    for msg in (raw("16UC1", 2, 3, 6, 11), raw("32FC1", 2, 3, 6, 12), raw("16UC1", 0, 3, 6, 0)):
        with pytest.raises(FileFormatError, match=msg.encoding):
            decode_depth(msg, "sensor_msgs/msg/Image")
    with pytest.raises(FileFormatError, match="bytes of data"):
        decode_color(raw("rgb8", 2, 3, 9, 17), "sensor_msgs/msg/Image")
    short = SimpleNamespace(format="16UC1; compressedDepth", data=b"\x00" * 8)
    with pytest.raises(FileFormatError, match="compressedDepth"):
        decode_depth(short, "sensor_msgs/msg/CompressedImage")


def _fake_synthetic_dataset(root):
    """What `leafkit synth` leaves (without rendering): data.yaml synthetic: true, a manifest, a frame."""
    layout.write_frame(root, "train", "synth_00000", np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.uint16))
    layout.write_data_yaml(root, synthetic=True, extra={"generator": "leafkit.synth"})
    (root / "rig.yaml").write_text("mine\n")
    (root / "manifest.json").write_text(json.dumps({"synthetic": True}))
    return root


def test_extract_refuses_a_folder_that_holds_another_dataset(good_bag, tmp_path, capsys):
    dsx = _fake_synthetic_dataset(tmp_path / "dsx")
    before = _files(dsx)
    assert _cli(["recording", "extract", str(good_bag), "--out", str(dsx)]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "synthetic" in err and "Traceback" not in err
    assert _files(dsx) == before
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not empty"):
        extract(good_bag, user, progress=False)
    assert _files(user) == {"notes.txt": b"mine"}


def test_extract_reuses_the_same_extraction_and_refuses_other_options(good_bag, tmp_path, capsys):
    out = tmp_path / "ex"
    out.mkdir()  # an empty folder is fine
    first = extract(good_bag, out, progress=False)
    assert first["frames"] == N and first["rig"] == "rig.yaml"
    assert layout.read_data_yaml(out)["path"] == str(out.resolve())  # not the temporary folder's
    assert oct(out.stat().st_mode & 0o777) != oct(0o700)  # not mkdtemp's private mode
    before = {k: (out / k).stat().st_mtime_ns for k in _files(out)}
    assert _cli(["recording", "extract", str(good_bag), "--out", str(out)]) == 0
    assert "already holds" in capsys.readouterr().out
    assert {k: (out / k).stat().st_mtime_ns for k in _files(out)} == before  # nothing rewritten
    with pytest.raises(OutputError, match="other options"):
        extract(good_bag, out, every=2, progress=False)
    other = _bag(tmp_path / "other.bag")
    with pytest.raises(OutputError, match="another recording"):
        extract(other, out, progress=False)
    assert {k: (out / k).stat().st_mtime_ns for k in _files(out)} == before


def test_extract_out_under_a_file(good_bag, tmp_path, capsys):
    f = tmp_path / "text.txt"
    f.write_text("mine")
    for out in (f, f / "sub"):
        assert _cli(["recording", "extract", str(good_bag), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "is a file" in err and "Traceback" not in err
    assert f.read_text() == "mine"


@pytest.mark.parametrize("fx", [float("nan"), 0.0])
def test_unusable_camera_info_is_reported(tmp_path, capsys, fx):
    bag = _bag(tmp_path / "nanK.bag", color_k=(fx, 40.0, 16.0, 12.0))
    out = tmp_path / "ex"
    assert _cli(["recording", "extract", str(bag), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "extracted 4 frames" in cap.out
    assert "warning" in cap.err and "rig.yaml" in cap.err and "/camera/color/camera_info" in cap.err
    assert "unusable K" in cap.err
    assert not (out / "rig.yaml").exists()
    assert _cli(["recording", "info", str(bag)]) == 0
    color_line = next(line for line in capsys.readouterr().out.splitlines() if "/camera/color/image_raw" in line)
    assert "no intrinsics" in color_line and "unusable K" in color_line
    info = open_recording(bag).info()
    assert "unusable K" in next(s for s in info["streams"] if s["kind"] == "color")["camera_note"]


@pytest.mark.parametrize(
    "option, value",
    [("--max-dt-ms", "nan"), ("--max-dt-ms", "0"), ("--max-dt-ms", "-5"), ("--every", "0"), ("--limit", "0")],
)
def test_extract_number_options_are_usage_errors(good_bag, tmp_path, capsys, option, value):
    assert _cli(["recording", "extract", str(good_bag), "--out", str(tmp_path / "ex"), option, value]) == 2
    assert option in capsys.readouterr().err
    assert not (tmp_path / "ex").exists()
    with pytest.raises(InvalidParameter):
        extract(good_bag, tmp_path / "ex", max_dt=float("nan"), progress=False)


def test_info_on_a_folder_that_is_not_a_bag(tmp_path, capsys):
    (tmp_path / "adir").mkdir()
    assert _cli(["recording", "info", str(tmp_path / "adir")]) == 2
    err = capsys.readouterr().err
    assert "not a ROS 2 bag" in err and "metadata.yaml" in err and "ROS 1 .bag" in err
    bad = tmp_path / "badbag"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("garbage: [\n")
    assert _cli(["recording", "info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "badbag" in err and len(err.strip().splitlines()) == 1  # the YAML parser's message, on one line


def test_empty_and_truncated_files(good_bag, tmp_path, capsys):
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good_bag.read_bytes()[:3000])
    for path, match in ((empty, "empty"), (cut, "cut.bag")):
        with pytest.raises(FileFormatError, match=match):
            open_recording(path)
        assert _cli(["recording", "extract", str(path), "--out", str(tmp_path / "ex")]) == 2
        assert "Traceback" not in capsys.readouterr().err
    assert not (tmp_path / "ex").exists()


def _db3(path, messages=True, depth_units=None):
    """A bare ROS 2 SQLite file (the RealSense SDK's .db3 layout), optionally without its messages table."""
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE topics (id INTEGER PRIMARY KEY, name TEXT, type TEXT)")
    con.execute("INSERT INTO topics VALUES (1, '/device_0/sensor_0/Depth_0/image/data', 'sensor_msgs/msg/Image')")
    if messages:
        con.execute("CREATE TABLE messages (id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB)")
    if depth_units is not None:
        from rosbags.typesys import Stores, get_typestore

        ts = get_typestore(Stores.ROS2_HUMBLE)
        raw = ts.serialize_cdr(ts.types["std_msgs/msg/String"](data=depth_units), "std_msgs/msg/String")
        con.execute(
            "INSERT INTO topics VALUES (2, '/device_0/sensor_0/option/Depth_Units/value', 'std_msgs/msg/String')"
        )
        con.execute("INSERT INTO messages VALUES (1, 2, 1, ?)", (bytes(raw),))
    con.commit()
    con.close()
    return path


def test_damaged_db3_and_bad_depth_unit(tmp_path, capsys):
    broken = _db3(tmp_path / "broken.db3", messages=False)
    with pytest.raises(FileFormatError, match="broken.db3.*damaged"):
        open_recording(broken)
    assert _cli(["recording", "info", str(broken)]) == 2
    assert "Traceback" not in capsys.readouterr().err
    # 1e300 / 1e-300 m would write every depth pixel as 65535 / 0 mm: outside a data set's own range
    for bad in ("abc", "0", "nan", "1e300", "1e-300", "0.02"):
        with pytest.raises(FileFormatError, match="Depth_Units"):
            open_recording(_db3(tmp_path / f"unit-{bad}.db3", depth_units=bad))
    for ok in ("0.0001", "0.001", "1e-6", "0.01"):  # the ends of the range are allowed
        assert open_recording(_db3(tmp_path / f"unit-ok{ok}.db3", depth_units=ok)).depth_unit_m == pytest.approx(float(ok))


# ----------------------------------------------------------------------------- swapping outputs in


def test_a_failed_swap_restores_the_old_dataset(synth_copy, monkeypatch):
    """The new dataset moves in by renames; when one fails (a full or foreign file system), the old one
    is put back whole, manifest included, and a rerun with its parameters reuses it."""
    import os

    import leafkit.fsutil as fs
    from leafkit.synth import ensure_dataset

    before = _files(synth_copy)
    real = os.replace

    def failing(src, dst):
        if ".leafkit-tmp." in str(src) and ".old" not in str(src) and str(dst).endswith("depth"):
            raise OSError(18, "Invalid cross-device link")
        return real(src, dst)

    monkeypatch.setattr(fs.os, "replace", failing)
    with pytest.raises(OutputError, match="the folder is as it was"):
        ensure_dataset(synth_copy, n=1, seed=5, split=(1, 0), progress=False, workers=1)
    monkeypatch.setattr(fs.os, "replace", real)
    assert _files(synth_copy) == before
    assert not _no_leftovers(synth_copy)
    stamp = (synth_copy / "manifest.json").stat().st_mtime_ns
    ensure_dataset(synth_copy, n=1, seed=0, split=(1, 0), progress=False)  # the original: reused as it is
    assert (synth_copy / "manifest.json").stat().st_mtime_ns == stamp


def test_stale_temporary_folder_of_an_interrupted_run_is_removed(tmp_path):
    from leafkit.synth import ensure_dataset

    out = tmp_path / "s"
    (out / ".leafkit-tmp.abc.tmp" / "images").mkdir(parents=True)  # what a SIGKILL mid-render leaves
    ensure_dataset(out, n=1, seed=0, split=(1, 0), progress=False)
    assert (out / "manifest.json").is_file() and not _no_leftovers(out)


def test_extract_into_an_existing_empty_folder_keeps_that_folder(good_bag, tmp_path):
    """Extracting into an empty folder (a mount point, the current folder) fills it; it is not replaced."""
    out = tmp_path / "mnt"
    out.mkdir()
    inode = out.stat().st_ino
    res = extract(good_bag, out, progress=False)
    assert res["frames"] == N and out.stat().st_ino == inode
    assert (out / "data.yaml").is_file() and (out / "frames.csv").is_file() and not _no_leftovers(out)


def test_a_failed_manifest_write_keeps_the_old_dataset(synth_copy, monkeypatch):
    """The manifest is written with the new dataset, before the swap: when it cannot be, the old
    dataset and its manifest stay, and a rerun with the old parameters reuses them."""
    import leafkit.synth.dataset as sd

    before = _files(synth_copy)

    def full_disk(path, obj, **k):
        raise OutputError(f"cannot write {path}: No space left on device")

    monkeypatch.setattr(sd, "write_json", full_disk)
    with pytest.raises(OutputError, match="No space left"):
        sd.ensure_dataset(synth_copy, n=1, seed=5, split=(1, 0), progress=False, workers=1)
    monkeypatch.undo()
    assert _files(synth_copy) == before and not _no_leftovers(synth_copy)
    stamp = (synth_copy / "manifest.json").stat().st_mtime_ns
    sd.ensure_dataset(synth_copy, n=1, seed=0, split=(1, 0), progress=False)  # reused, not refused
    assert (synth_copy / "manifest.json").stat().st_mtime_ns == stamp


def test_a_second_run_into_a_folder_being_written_waits_for_the_first(tmp_path, monkeypatch):
    """Two runs into one folder: the second waits until the first is done, leaves the first one's
    temporary files alone meanwhile, and then uses the dataset it finds when it is the one it wants."""
    import threading

    import leafkit.synth.dataset as sd
    from leafkit.fsutil import TMP_PREFIX, folder_lock

    out = tmp_path / "s"
    sd.ensure_dataset(out, n=1, seed=0, split=(1, 0), progress=False, workers=1)
    running = out / f"{TMP_PREFIX}first.tmp"
    events = []
    locked, release = threading.Event(), threading.Event()

    def first_run():  # holds the folder, as a run rendering a dataset with seed 7 does
        with folder_lock(out):
            running.mkdir()
            locked.set()
            release.wait(30)
            events.append(("first done", running.exists()))
            running.rmdir()

    real_render = sd._render

    def render(*a, **k):
        events.append(("second renders", None))
        return real_render(*a, **k)

    monkeypatch.setattr(sd, "_render", render)
    t = threading.Thread(target=first_run)
    t.start()
    assert locked.wait(30)
    threading.Timer(0.5, release.set).start()
    sd.ensure_dataset(out, n=1, seed=7, split=(1, 0), progress=False, workers=1)
    t.join(30)
    # the second run rendered only after the first let go, and had not removed its temporary folder
    assert events == [("first done", True), ("second renders", None)]
    assert sd.read_manifest(out)["seed"] == 7 and not _no_leftovers(out)


def test_a_run_that_waited_uses_the_dataset_the_first_run_wrote(tmp_path, monkeypatch):
    import threading

    import leafkit.synth.dataset as sd
    from leafkit.fsutil import folder_lock

    out = tmp_path / "s"
    sd.ensure_dataset(out, n=1, seed=0, split=(1, 0), progress=False, workers=1)
    renders = []
    real_render = sd._render
    monkeypatch.setattr(sd, "_render", lambda *a, **k: (renders.append(1), real_render(*a, **k)))
    locked, go = threading.Event(), threading.Event()

    def first_run():  # the same request, started first
        with folder_lock(out):
            locked.set()
            go.wait(30)
            sd.ensure_dataset(out, n=1, seed=7, split=(1, 0), progress=False, workers=1)

    t = threading.Thread(target=first_run)
    t.start()
    assert locked.wait(30)
    threading.Timer(0.5, go.set).start()
    sd.ensure_dataset(out, n=1, seed=7, split=(1, 0), progress=False, workers=1)  # waits, then reuses
    t.join(30)
    assert renders == [1] and sd.read_manifest(out)["seed"] == 7


def test_a_failed_render_worker_is_one_error(tmp_path, monkeypatch):
    """A worker process that fails (a full disk) is an OutputError with its last line, not a traceback."""
    import subprocess

    import leafkit.synth.dataset as sd

    real = subprocess.Popen

    def failing_worker(cmd, **kw):
        return real([sys.executable, "-c", "raise SystemExit('OSError: [Errno 28] No space left on device')"], **kw)

    monkeypatch.setattr(subprocess, "Popen", failing_worker)  # dataset.py imports subprocess when it starts workers
    out = tmp_path / "s"
    with pytest.raises(OutputError, match=r"failed in a worker process: OSError: \[Errno 28\] No space"):
        sd.ensure_dataset(out, n=2, seed=0, split=(2, 0), progress=False, workers=2)
    assert not out.exists()  # made by the failed run: gone
