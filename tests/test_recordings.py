"""Recordings: a real RealSense .db3 written by pyrealsense2's software device, and a ROS 1 .bag."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from leafkit.camera import CameraRig
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter
from leafkit.io import dataset as layout
from leafkit.io.recordings import extract, open_recording, recording_info

W, H = 128, 96
N_FRAMES = 4
# a non-trivial depth -> colour extrinsic: 10 deg about z and the D435i's ~15 mm baseline
_TH = np.radians(10.0)
R_DC = np.array([[np.cos(_TH), -np.sin(_TH), 0.0], [np.sin(_TH), np.cos(_TH), 0.0], [0.0, 0.0, 1.0]])
T_DC = np.array([0.0148, 0.001, 0.002])
COLOR_K = (122.5, 122.3, 63.9, 47.2)  # fx, fy, cx, cy
COLOR_D = [-0.43, 0.156, -0.0067, 0.0079, 0.0]
DEPTH_K = (77.0, 77.0, 64.0, 48.0)


def _realsense_db3(path):
    """Record N_FRAMES known depth/colour frames with pyrealsense2 (software device + recorder)."""
    rs = pytest.importorskip("pyrealsense2")
    sd = rs.software_device()
    depth_s, color_s = sd.add_sensor("Depth"), sd.add_sensor("Color")

    def intr(k, coeffs):
        i = rs.intrinsics()
        i.width, i.height = W, H
        i.fx, i.fy, i.ppx, i.ppy = k
        i.model, i.coeffs = rs.distortion.brown_conrady, coeffs
        return i

    def stream(kind, uid, bpp, fmt, intrinsics):
        v = rs.video_stream()
        v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, W, H, 30, bpp, fmt
        v.intrinsics = intrinsics
        return v

    dprof = depth_s.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16, intr(DEPTH_K, [0.0] * 5)))
    cprof = color_s.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8, intr(COLOR_K, COLOR_D)))
    depth_s.add_read_only_option(rs.option.depth_units, 0.001)
    ext = rs.extrinsics()
    ext.rotation = list(R_DC.T.ravel())  # librealsense stores rotations column-major
    ext.translation = list(T_DC)
    dprof.register_extrinsics_to(cprof, ext)
    recorder = rs.recorder(str(path), sd)
    q = rs.frame_queue(16)
    depth_s.open(dprof)
    color_s.open(cprof)
    depth_s.start(q)
    color_s.start(q)
    rng = np.random.default_rng(0)
    depths, colors = [], []
    for i in range(N_FRAMES):
        d = rng.integers(0, 65535, (H, W), dtype=np.uint16)
        c = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        depths.append(d)
        colors.append(c)
        for sensor, prof, img, bpp in ((depth_s, dprof, d, 2), (color_s, cprof, c, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = img, bpp, bpp * W
            f.timestamp, f.domain, f.frame_number = i * 33.3, rs.timestamp_domain.hardware_clock, i
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
        time.sleep(0.04)
    for s in (depth_s, color_s):
        s.stop()
        s.close()
    del recorder  # flushes and closes the file
    return depths, colors


@pytest.fixture(scope="module")
def db3(tmp_path_factory):
    path = tmp_path_factory.mktemp("rs") / "field.db3"
    depths, colors = _realsense_db3(path)
    return path, depths, colors


def test_realsense_db3_info(db3):
    path, _, _ = db3
    info = recording_info(path)
    assert info["format"] == "realsense-db3" and info["synthetic"] is False
    kinds = {s["kind"]: s for s in info["streams"]}
    assert kinds["depth"]["count"] == N_FRAMES and kinds["color"]["count"] == N_FRAMES
    assert (kinds["depth"]["width"], kinds["depth"]["height"]) == (W, H)
    Kc = np.array(kinds["color"]["camera"]["K"])
    np.testing.assert_allclose([Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2]], COLOR_K, rtol=1e-6)
    np.testing.assert_allclose(kinds["color"]["camera"]["dist"], COLOR_D, rtol=1e-6, atol=1e-7)
    Kd = np.array(kinds["depth"]["camera"]["K"])
    np.testing.assert_allclose([Kd[0, 0], Kd[1, 1], Kd[0, 2], Kd[1, 2]], DEPTH_K, rtol=1e-6)
    T = np.array(info["T_depth_to_color"])
    np.testing.assert_allclose(T[:3, :3], R_DC, atol=2e-6)
    np.testing.assert_allclose(T[:3, 3], T_DC, atol=2e-6)
    assert info["pairs"] == N_FRAMES
    assert info["depth_unit_m"] == pytest.approx(0.001)


def test_realsense_db3_extracts_bit_exact(db3, tmp_path):
    path, depths, colors = db3
    out = tmp_path / "ext"
    summary = extract(path, out, progress=False)
    assert summary["frames"] == N_FRAMES and summary["synthetic"] is False
    names = layout.list_frames(out, "test")
    assert len(names) == N_FRAMES
    for name, d, c in zip(names, depths, colors, strict=True):
        dep = cv2.imread(str(out / "depth" / "test" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert dep.dtype == np.uint16
        np.testing.assert_array_equal(dep, d)
        bgr = cv2.imread(str(out / "images" / "test" / f"{name}.png"))
        np.testing.assert_array_equal(bgr[..., ::-1], c)  # cv2.imread gives the true colours
    rig = CameraRig.from_file(out / "rig.yaml")
    np.testing.assert_allclose(rig.T_depth_to_color[:3, 3], T_DC, atol=2e-6)
    assert rig.color.size == (W, H)
    np.testing.assert_allclose(rig.color.dist, COLOR_D, rtol=1e-6, atol=1e-7)
    rec = next(layout.iter_frames(out, "test"))
    np.testing.assert_array_equal(rec.rgb, colors[0])
    np.testing.assert_allclose(rec.depth_m, depths[0] * 0.001, rtol=1e-6)
    assert layout.read_data_yaml(out)["synthetic"] is False
    lines = (out / "frames.csv").read_text().splitlines()
    assert lines[0] == "name,t_color_ns,t_depth_ns,dt_ms" and len(lines) == N_FRAMES + 1


def _ros1_bag(path, jitter_ms=(0.0, 3.0, -4.0, 1.0), ros=1):
    """A realsense2_camera-style ROS 1 bag (``ros=2``: a ROS 2 bag folder): raw rgb8 and 16UC1 images,
    camera_info, /tf_static."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if ros == 1:
        from rosbags.rosbag1 import Writer

        ts = get_typestore(Stores.ROS1_NOETIC)
        # tf2_msgs is not in rosbags' noetic store; a bag carries its definition (the reader registers it from there)
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        serialize, writer = ts.serialize_ros1, Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        ts = get_typestore(Stores.ROS2_HUMBLE)
        serialize, writer = ts.serialize_cdr, Writer(path, version=8)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]

    def header(ns, frame):
        stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros == 1 else Header(stamp=stamp, frame_id=frame)

    def info(ns, frame, k, d):
        fx, fy, cx, cy = k
        Kf = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float)
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(ns, frame),
            height=H,
            width=W,
            distortion_model="plumb_bob",
            # ROS 2 spells the matrices in lower case
            **{(k if ros == 1 else k.lower()): v for k, v in
               {"D": np.array(d, float), "K": Kf, "R": np.eye(3).ravel(), "P": np.zeros(12)}.items()},
            binning_x=0,
            binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    def tf(parent, child, R, t):
        w = np.sqrt(max(0.0, 1 + np.trace(R))) / 2
        q = [(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w]
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(1, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    rng = np.random.default_rng(1)
    depths, colors = [], []
    # camera_link -> optical frames (child pose in parent): depth at the origin, colour 15 mm away, rotated
    R_link_color = R_DC.T  # pose of colour in the depth frame is the inverse of depth->colour
    t_link_color = -R_DC.T @ T_DC
    with writer as w:
        c_img = w.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_dep = w.add_connection("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_ci = w.add_connection("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        c_di = w.add_connection("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        c_tf = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        msg = T["tf2_msgs/msg/TFMessage"](
            transforms=[
                tf("camera_link", "camera_depth_optical_frame", np.eye(3), [0.0, 0.0, 0.0]),
                tf("camera_link", "camera_color_optical_frame", R_link_color, t_link_color),
            ]
        )
        w.write(c_tf, 1, serialize(msg, "tf2_msgs/msg/TFMessage"))
        t0 = 10**9
        for i, jit in enumerate(jitter_ms):
            ns = t0 + i * 33_333_333
            d = rng.integers(0, 65535, (H, W), dtype=np.uint16)
            c = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            depths.append(d)
            colors.append(c)
            cns = ns + int(jit * 1e6)
            dm = T["sensor_msgs/msg/Image"](
                header=header(ns, "camera_depth_optical_frame"),
                height=H,
                width=W,
                encoding="16UC1",
                is_bigendian=0,
                step=2 * W,
                data=np.frombuffer(d.astype("<u2").tobytes(), np.uint8),
            )
            cm = T["sensor_msgs/msg/Image"](
                header=header(cns, "camera_color_optical_frame"),
                height=H,
                width=W,
                encoding="rgb8",
                is_bigendian=0,
                step=3 * W,
                data=np.frombuffer(c.tobytes(), np.uint8),
            )
            w.write(c_dep, ns, serialize(dm, "sensor_msgs/msg/Image"))
            w.write(c_img, cns, serialize(cm, "sensor_msgs/msg/Image"))
            w.write(
                c_ci,
                cns,
                serialize(
                    info(cns, "camera_color_optical_frame", COLOR_K, COLOR_D), "sensor_msgs/msg/CameraInfo"
                ),
            )
            w.write(
                c_di,
                ns,
                serialize(
                    info(ns, "camera_depth_optical_frame", DEPTH_K, [0.0] * 5), "sensor_msgs/msg/CameraInfo"
                ),
            )
        # a colour frame with no depth partner (dropped depth): must not be paired
        extra = t0 + len(jitter_ms) * 33_333_333 + 200_000_000
        cm = T["sensor_msgs/msg/Image"](
            header=header(extra, "camera_color_optical_frame"),
            height=H,
            width=W,
            encoding="rgb8",
            is_bigendian=0,
            step=3 * W,
            data=np.zeros(3 * W * H, np.uint8),
        )
        w.write(c_img, extra, serialize(cm, "sensor_msgs/msg/Image"))
    return depths, colors


def test_ros1_bag_pairs_by_timestamp_and_extracts_bit_exact(tmp_path):
    path = tmp_path / "row.bag"
    depths, colors = _ros1_bag(path)
    rec = open_recording(path)
    assert rec.format == "ros1-bag"
    assert rec.depth_stream.topic == "/camera/depth/image_rect_raw" and rec.color_stream.count == N_FRAMES + 1
    pairs = rec.pairs(max_dt=0.02)
    assert [(p[0], p[1]) for p in pairs] == [(i, i) for i in range(N_FRAMES)]  # the extra colour frame is left out
    assert [p[0] for p in rec.pairs(max_dt=0.0035)] == [0, 1, 3]  # the -4 ms pair is left out
    np.testing.assert_allclose(rec.T_depth_to_color[:3, :3], R_DC, atol=1e-9)
    np.testing.assert_allclose(rec.T_depth_to_color[:3, 3], T_DC, atol=1e-9)
    out = tmp_path / "ext"
    extract(path, out, split="train", progress=False)
    for rec_frame, d, c in zip(layout.iter_frames(out, "train"), depths, colors, strict=True):
        np.testing.assert_array_equal(rec_frame.depth_mm, d)
        np.testing.assert_array_equal(rec_frame.rgb, c)


def test_ros2_bag_folder_pairs_and_extracts_bit_exact(tmp_path):
    """A ROS 2 bag folder (metadata.yaml and its .db3) reads as the ROS 1 bag does; its .db3 alone
    is the same SQLite layout as RealSense's and is read as one, labelled as what it is."""
    path = tmp_path / "row_bag"
    depths, colors = _ros1_bag(path, ros=2)
    rec = open_recording(path)
    assert rec.format == "ros2-bag"
    assert rec.depth_stream.topic == "/camera/depth/image_rect_raw" and rec.color_stream.count == N_FRAMES + 1
    assert [(p[0], p[1]) for p in rec.pairs(max_dt=0.02)] == [(i, i) for i in range(N_FRAMES)]
    assert [p[0] for p in rec.pairs(max_dt=0.0035)] == [0, 1, 3]
    np.testing.assert_allclose(rec.T_depth_to_color[:3, :3], R_DC, atol=1e-9)
    np.testing.assert_allclose(rec.T_depth_to_color[:3, 3], T_DC, atol=1e-9)
    np.testing.assert_allclose(rec.color_stream.camera.dist, COLOR_D, rtol=1e-12)
    out = tmp_path / "ext"
    extract(path, out, split="train", progress=False)
    for rec_frame, d, c in zip(layout.iter_frames(out, "train"), depths, colors, strict=True):
        np.testing.assert_array_equal(rec_frame.depth_mm, d)
        np.testing.assert_array_equal(rec_frame.rgb, c)
    (inner,) = path.glob("*.db3")
    info = recording_info(inner)
    assert info["format"] == "ros2-db3" and info["pairs"] == N_FRAMES


def test_bad_recordings_name_the_file(tmp_path):
    bad = tmp_path / "notes.db3"
    bad.write_text("not a recording")
    with pytest.raises(FileFormatError, match="notes.db3"):
        open_recording(bad)
    with pytest.raises(DataNotFound, match="missing.bag"):
        open_recording(tmp_path / "missing.bag")


def test_cli_recording(db3, tmp_path, capsys):
    from leafkit.cli import main

    path, _, _ = db3
    assert main(["recording", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["pairs"] == N_FRAMES
    assert main(["recording", "extract", str(path), "--out", str(tmp_path / "o"), "--every", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == N_FRAMES // 2
    assert main(["recording", "info", str(tmp_path / "nothing.db3")]) == 2
    err = capsys.readouterr().err
    assert "nothing.db3" in err and "Traceback" not in err


def test_console_script_recording_info(db3):
    path, _, _ = db3
    r = subprocess.run(
        [sys.executable, "-m", "leafkit", "recording", "info", str(path)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert "depth" in r.stdout and f"{N_FRAMES} frames" in r.stdout and "T_depth_to_color" in r.stdout


@pytest.mark.parametrize("kind", ["db3", "bag"])
def test_per_frame_access(kind, db3, tmp_path):
    from leafkit.io import recording  # the singular alias batch processing uses

    if kind == "db3":
        path, depths, colors = db3
    else:
        path = tmp_path / "row.bag"
        depths, colors = _ros1_bag(path)
    stamps = recording.frame_timestamps(path)
    assert len(stamps) == N_FRAMES and all(a < b for a, b in zip(stamps, stamps[1:], strict=False))
    for i in (2, 0):  # random access, out of order
        fr = recording.read_frame(path, i)
        np.testing.assert_array_equal(fr["depth_mm"], depths[i])
        np.testing.assert_array_equal(fr["rgb"], colors[i])
        assert fr["timestamp"] == pytest.approx(stamps[i])
        assert fr["rig"].depth.size == (W, H)
    with pytest.raises(InvalidParameter, match="frame index"):
        recording.read_frame(path, N_FRAMES)
    for bad in (1.5, -1, "x"):  # 1.5 read frame 1 and -1 the last one before
        with pytest.raises(InvalidParameter, match=r"frame index must be an integer in \[0, "):
            recording.read_frame(path, bad)
    rec = open_recording(path)
    assert [f.index for f in rec.frames(limit=2)] == [0, 1]
    for kw in ({"limit": -1}, {"limit": "2"}, {"every": 1.5}):  # limit -1 gave every frame but the last
        with pytest.raises(InvalidParameter, match="limit|every"):
            list(rec.frames(**kw))
