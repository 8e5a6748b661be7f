"""RealSense and ROS recordings: stream information, colour/depth pairs, extraction to a dataset.

Formats (detected from the file, not its name):

* **RealSense SDK 2.5x ``.db3``** -- what ``rs.recorder`` and the RealSense
  Viewer write: one bare SQLite file (a ROS 2 bag's storage file without its
  ``metadata.yaml``) with CDR-serialized ROS 2 messages.  Topics are
  ``/device_0/sensor_<s>/<Stream>_<i>/image/data/compressedDepth`` (depth:
  image_transport "compressedDepth", a 12-byte header then a 16-bit PNG),
  ``.../image/data/compressed`` (colour, PNG), ``.../image/camera_info``
  (``sensor_msgs/CameraInfo``) and ``.../tf/ref_<k>`` (the stream's extrinsic
  as a string).  A full ROS 2 bag folder (with ``metadata.yaml``) is read too.
* **ROS 1 ``.bag``** -- older RealSense SDKs and ``realsense2_camera``:
  ``sensor_msgs/Image`` or ``CompressedImage`` topics with their ``camera_info``,
  extrinsics from ``/tf_static`` or the SDK's ``.../tf/<k>`` topics.

Both are read with the ``rosbags`` package (its typestore deserializes CDR and
ROS 1 messages; SQLite is read with Python's ``sqlite3`` since the SDK's file
has no bag metadata for ``rosbags.rosbag2.Reader``).  Depth and colour frames
are paired by header timestamp: each depth frame with the nearest colour frame
within ``max_dt`` seconds, each colour frame used once.

Extraction writes the :mod:`leafkit.io.dataset` layout (images/, depth/,
data.yaml with ``synthetic: false``), the cameras from camera_info
(``camera/color.yaml``, ``camera/depth.yaml``, ``camera/T_depth_to_color.yaml``
and ``rig.yaml``) and ``frames.csv`` with both timestamps of each pair.  The
colour PNG is written from BGR with ``cv2.imwrite`` so ``cv2.imread`` gives the
true colours; depth is written as recorded (uint16, converted to millimetres
if the recording's depth unit is not 1 mm), in the depth camera's own grid.
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter

_SQLITE_MAGIC = b"SQLite format 3\x00"
_BAG1_MAGIC = b"#ROSBAG V2.0"
_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_DEPTH_ENCODINGS = ("16uc1", "mono16", "z16", "32fc1")


@dataclass
class StreamInfo:
    """One image stream of a recording."""

    topic: str
    kind: str  # "depth", "color" or "other"
    msgtype: str
    count: int
    encoding: str = ""
    width: int | None = None
    height: int | None = None
    frame_id: str = ""
    camera_info_topic: str | None = None
    camera: object | None = None  # leafkit.camera.CameraModel
    first_ns: int | None = None
    last_ns: int | None = None

    def to_dict(self) -> dict:
        d = {
            "topic": self.topic,
            "kind": self.kind,
            "msgtype": self.msgtype,
            "count": self.count,
            "encoding": self.encoding,
            "width": self.width,
            "height": self.height,
            "frame_id": self.frame_id,
            "camera_info_topic": self.camera_info_topic,
            "fps": self.fps,
        }
        if self.camera is not None:
            d["camera"] = {
                "K": self.camera.K.tolist(),
                "dist": self.camera.dist.tolist(),
                "size": list(self.camera.size),
            }
        return d

    @property
    def fps(self) -> float | None:
        if self.count < 2 or self.first_ns is None or self.last_ns is None or self.last_ns <= self.first_ns:
            return None
        return round((self.count - 1) / ((self.last_ns - self.first_ns) * 1e-9), 3)


@dataclass
class RecordedFrame:
    """A depth/colour pair from a recording.

    rgb : (H, W, 3) uint8 RGB.  depth_mm : (Hd, Wd) uint16 millimetres (0 = missing).
    t_color_ns, t_depth_ns : header timestamps (ns).
    """

    index: int
    rgb: np.ndarray
    depth_mm: np.ndarray
    t_color_ns: int
    t_depth_ns: int

    @property
    def bgr(self) -> np.ndarray:
        return np.ascontiguousarray(self.rgb[..., ::-1])

    @property
    def depth_m(self) -> np.ndarray:
        return self.depth_mm.astype(np.float32) * 0.001


# ----------------------------------------------------------------------------- low-level readers


class _Source:
    """Uniform access to the messages of a .db3 file, a ROS 2 bag folder or a ROS 1 bag."""

    def __init__(self, path: Path):
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        if path.is_dir():
            self.format = "ros2-bag"
            self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        else:
            with open(path, "rb") as fh:
                head = fh.read(16)
            if head.startswith(_SQLITE_MAGIC):
                self.format = "realsense-db3"
                self.typestore = get_typestore(Stores.ROS2_HUMBLE)
            elif head.startswith(_BAG1_MAGIC[:8]):
                self.format = "ros1-bag"
                self.typestore = get_typestore(Stores.ROS1_NOETIC)
            else:
                raise FileFormatError(
                    f"recording {path}: expected a RealSense .db3 (SQLite) or a ROS 1 .bag, "
                    f"found a file starting with {head[:12]!r}"
                )
        self.topics = self._topics()  # topic -> msgtype

    # --- listing
    def _topics(self) -> dict[str, str]:
        if self.format == "realsense-db3":
            try:
                con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
                rows = con.execute("SELECT name, type FROM topics").fetchall()
                con.close()
            except sqlite3.DatabaseError as exc:
                raise FileFormatError(f"recording {self.path}: not a readable ROS 2 SQLite bag ({exc})") from None
            return {n: t for n, t in rows}
        if self.format == "ros1-bag":
            from rosbags.rosbag1 import Reader

            try:
                with Reader(self.path) as r:
                    return {c.topic: c.msgtype for c in r.connections}
            except Exception as exc:  # rosbags raises its own ReaderError types
                raise FileFormatError(f"recording {self.path}: not a readable ROS 1 bag ({exc})") from None
        from rosbags.rosbag2 import Reader

        try:
            with Reader(self.path) as r:
                return {c.topic: c.msgtype for c in r.connections}
        except Exception as exc:
            raise FileFormatError(f"recording {self.path}: not a readable ROS 2 bag folder ({exc})") from None

    def messages(self, topics) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, raw bytes) of the given topics, in log-time order."""
        topics = set(topics)
        if not topics:
            return
        if self.format == "realsense-db3":
            con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
            try:
                ids = {i: n for i, n in con.execute("SELECT id, name FROM topics") if n in topics}
                q = "SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({}) ORDER BY timestamp, id"
                for tid, ts, data in con.execute(q.format(",".join("?" * len(ids))), tuple(ids)):
                    yield ids[tid], int(ts), data
            finally:
                con.close()
            return
        if self.format == "ros1-bag":
            from rosbags.rosbag1 import Reader
        else:
            from rosbags.rosbag2 import Reader
        with Reader(self.path) as r:
            conns = [c for c in r.connections if c.topic in topics]
            if self.format == "ros1-bag":
                self._register(conns)
            for c, ts, raw in r.messages(connections=conns):
                yield c.topic, int(ts), raw

    def message_at(self, topic: str, log_ns: int, nth: int = 0) -> bytes:
        """Raw bytes of the ``nth`` message of ``topic`` logged at ``log_ns`` (random access)."""
        if self.format == "realsense-db3":
            con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
            try:
                rows = con.execute(
                    "SELECT m.data FROM messages m JOIN topics t ON m.topic_id = t.id "
                    "WHERE t.name = ? AND m.timestamp = ? ORDER BY m.id",
                    (topic, int(log_ns)),
                ).fetchall()
            finally:
                con.close()
        else:
            if self.format == "ros1-bag":
                from rosbags.rosbag1 import Reader
            else:
                from rosbags.rosbag2 import Reader
            with Reader(self.path) as r:
                conns = [c for c in r.connections if c.topic == topic]
                rows = [
                    (raw,) for _c, _t, raw in r.messages(connections=conns, start=int(log_ns), stop=int(log_ns) + 1)
                ]
        if len(rows) <= nth:
            raise FileFormatError(f"recording {self.path}: no message of {topic} at log time {log_ns} ns")
        return rows[nth][0]

    def _register(self, conns) -> None:
        """ROS 1 bags carry their message definitions: register types the store lacks."""
        from rosbags.typesys import get_types_from_msg

        for c in conns:
            if c.msgtype not in self.typestore.types and c.msgdef and c.msgdef.data:
                try:
                    self.typestore.register(get_types_from_msg(c.msgdef.data, c.msgtype))
                except Exception:  # a definition we cannot parse: that topic is skipped
                    pass

    def decode(self, raw: bytes, msgtype: str):
        try:
            if self.format == "ros1-bag":
                return self.typestore.deserialize_ros1(raw, msgtype)
            return self.typestore.deserialize_cdr(raw, msgtype)
        except Exception as exc:
            raise FileFormatError(f"recording {self.path}: cannot decode a {msgtype} message ({exc})") from None


def _stamp_ns(msg, fallback: int) -> int:
    h = getattr(msg, "header", None)
    if h is None:
        return fallback
    st = h.stamp
    sec = getattr(st, "sec", getattr(st, "secs", 0))
    nsec = getattr(st, "nanosec", getattr(st, "nsecs", 0))
    ns = int(sec) * 1_000_000_000 + int(nsec)
    return ns if ns > 0 else fallback


# ----------------------------------------------------------------------------- image decoding


def decode_depth(msg, msgtype: str, depth_unit_m: float = 0.001) -> np.ndarray:
    """A depth Image / CompressedImage message -> (H, W) uint16 millimetres."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        fmt = msg.format.lower()
        data = bytes(msg.data)
        if "compresseddepth" in fmt:
            # image_transport compressed_depth: ConfigHeader {int32 format; float depthParam[2]} then PNG
            header, png = data[:12], data[12:]
            img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise FileFormatError("compressedDepth message: the PNG after the 12-byte header does not decode")
            if "32fc1" in fmt:
                qa, qb = np.frombuffer(header[4:12], "<f4")
                with np.errstate(divide="ignore", invalid="ignore"):
                    z = np.where(img > 0, qa / (img.astype(np.float64) - qb), 0.0)
                return _m_to_mm(z)
            return _unit_to_mm(img.astype(np.uint16), depth_unit_m)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16:
            raise FileFormatError(f"compressed depth message with format {msg.format!r}: expected a 16-bit PNG")
        return _unit_to_mm(img, depth_unit_m)
    enc = msg.encoding.lower()
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.frombuffer(bytes(msg.data), np.uint8)
    if enc in ("16uc1", "mono16", "z16"):
        dt = ">u2" if msg.is_bigendian else "<u2"
        img = raw.reshape(H, step)[:, : 2 * W].copy().view(dt).astype(np.uint16)
        return _unit_to_mm(img, depth_unit_m)
    if enc == "32fc1":
        dt = ">f4" if msg.is_bigendian else "<f4"
        z = raw.reshape(H, step)[:, : 4 * W].copy().view(dt).astype(np.float64)
        return _m_to_mm(z)
    raise FileFormatError(f"depth image encoding {msg.encoding!r} is not supported (expected 16UC1, mono16 or 32FC1)")


def _unit_to_mm(img: np.ndarray, unit_m: float) -> np.ndarray:
    if abs(unit_m - 0.001) < 1e-9:
        return img
    return np.clip(np.round(img.astype(np.float64) * (unit_m / 0.001)), 0, 65535).astype(np.uint16)


def _m_to_mm(z: np.ndarray) -> np.ndarray:
    z = np.where(np.isfinite(z) & (z > 0), z, 0.0)
    return np.clip(np.round(z * 1000.0), 0, 65535).astype(np.uint16)


def decode_color(msg, msgtype: str) -> np.ndarray:
    """A colour Image / CompressedImage message -> (H, W, 3) uint8 BGR (as OpenCV holds images)."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise FileFormatError(f"compressed colour message with format {msg.format!r} does not decode")
        return img  # PNG/JPEG decode to BGR
    enc = msg.encoding.lower()
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.frombuffer(bytes(msg.data), np.uint8).reshape(H, step)
    conv = {
        "rgb8": (3, cv2.COLOR_RGB2BGR),
        "bgr8": (3, None),
        "rgba8": (4, cv2.COLOR_RGBA2BGR),
        "bgra8": (4, cv2.COLOR_BGRA2BGR),
        "mono8": (1, cv2.COLOR_GRAY2BGR),
        "yuv422": (2, cv2.COLOR_YUV2BGR_UYVY),
        "uyvy": (2, cv2.COLOR_YUV2BGR_UYVY),
        "yuyv": (2, cv2.COLOR_YUV2BGR_YUYV),
        "yuv422_yuy2": (2, cv2.COLOR_YUV2BGR_YUYV),
    }
    if enc not in conv:
        raise FileFormatError(f"colour image encoding {msg.encoding!r} is not supported (expected rgb8, bgr8, ...)")
    ch, code = conv[enc]
    img = raw[:, : W * ch].reshape(H, W, ch) if ch > 1 else raw[:, :W]
    img = np.ascontiguousarray(img)
    return img if code is None else cv2.cvtColor(img, code)


# ----------------------------------------------------------------------------- the recording


@dataclass
class Recording:
    """An opened recording: its streams, cameras and extrinsic (see :func:`open_recording`)."""

    path: Path
    format: str
    streams: list[StreamInfo]
    depth_unit_m: float = 0.001
    T_depth_to_color: np.ndarray | None = None
    extrinsic_source: str | None = None
    _src: _Source | None = field(default=None, repr=False)
    _stamps: dict = field(default_factory=dict, repr=False)
    _logs: dict = field(default_factory=dict, repr=False)  # topic -> [(log ns, nth at that log time)]

    @property
    def depth_stream(self) -> StreamInfo | None:
        s = [x for x in self.streams if x.kind == "depth"]
        return max(s, key=lambda x: x.count) if s else None

    @property
    def color_stream(self) -> StreamInfo | None:
        s = [x for x in self.streams if x.kind == "color"]
        return max(s, key=lambda x: x.count) if s else None

    def rig(self):
        """The :class:`~leafkit.camera.CameraRig` from camera_info (identity extrinsic if none recorded)."""
        from leafkit.camera import CameraRig

        d, c = self.depth_stream, self.color_stream
        if d is None or c is None or d.camera is None or c.camera is None:
            raise FileFormatError(
                f"recording {self.path}: needs a depth and a colour stream with camera_info to build a rig, "
                f"found streams {[(s.topic, s.kind, s.camera is not None) for s in self.streams]}"
            )
        T = self.T_depth_to_color if self.T_depth_to_color is not None else np.eye(4)
        return CameraRig(color=c.camera, depth=d.camera, T_depth_to_color=T)

    def info(self) -> dict:
        """Streams, frame counts, intrinsics, extrinsic, duration and pairable frames (plain data)."""
        d, c = self.depth_stream, self.color_stream
        firsts = [s.first_ns for s in self.streams if s.first_ns is not None]
        lasts = [s.last_ns for s in self.streams if s.last_ns is not None]
        return {
            "path": str(self.path),
            "format": self.format,
            "synthetic": False,
            "duration_s": round((max(lasts) - min(firsts)) * 1e-9, 6) if firsts else 0.0,
            "depth_unit_m": self.depth_unit_m,
            "depth_topic": d.topic if d else None,
            "color_topic": c.topic if c else None,
            "pairs": len(self.pairs()) if d and c else 0,
            "T_depth_to_color": None if self.T_depth_to_color is None else self.T_depth_to_color.tolist(),
            "extrinsic_source": self.extrinsic_source,
            "streams": [s.to_dict() for s in self.streams],
        }

    def pairs(self, max_dt: float = 0.02) -> list[tuple[int, int, int, int]]:
        """(depth index, colour index, depth stamp ns, colour stamp ns) pairs, in depth-time order.

        Each depth frame takes the nearest colour frame within ``max_dt`` s;
        a colour frame goes to the depth frame nearest to it only.
        """
        d, c = self.depth_stream, self.color_stream
        if d is None or c is None:
            return []
        td = np.asarray(self._stamps[d.topic], dtype=np.int64)
        tc = np.asarray(self._stamps[c.topic], dtype=np.int64)
        if len(td) == 0 or len(tc) == 0:
            return []
        order = np.argsort(tc, kind="stable")
        tcs = tc[order]
        pos = np.clip(np.searchsorted(tcs, td), 1, len(tcs) - 1) if len(tcs) > 1 else np.zeros(len(td), int)
        cand = []
        for i, t in enumerate(td):
            best = None
            for j in {int(pos[i]), int(pos[i]) - 1} if len(tcs) > 1 else {0}:
                if 0 <= j < len(tcs) and (best is None or abs(tcs[j] - t) < abs(tcs[best] - t)):
                    best = j
            dt = abs(int(tcs[best]) - int(t))
            if dt <= max_dt * 1e9:
                cand.append((dt, i, int(order[best])))
        taken: set[int] = set()
        out = []
        for _dt, i, j in sorted(cand):
            if j not in taken:
                taken.add(j)
                out.append((i, j, int(td[i]), int(tc[j])))
        return sorted(out, key=lambda p: p[2])

    def frame(self, index: int, max_dt: float = 0.02) -> RecordedFrame:
        """The ``index``-th depth/colour pair (random access; see :meth:`pairs`)."""
        pairs = self.pairs(max_dt)
        if not 0 <= int(index) < len(pairs):
            raise InvalidParameter(f"frame index must be in [0, {len(pairs)}) for recording {self.path}, got {index}")
        i, j, td, tc = pairs[int(index)]
        d, c = self.depth_stream, self.color_stream
        src = self._src
        raw_d = src.message_at(d.topic, *self._logs[d.topic][i])
        raw_c = src.message_at(c.topic, *self._logs[c.topic][j])
        depth = decode_depth(src.decode(raw_d, d.msgtype), d.msgtype, self.depth_unit_m)
        bgr = decode_color(src.decode(raw_c, c.msgtype), c.msgtype)
        return RecordedFrame(int(index), np.ascontiguousarray(bgr[..., ::-1]), depth, tc, td)

    def frames(self, max_dt: float = 0.02, every: int = 1, limit: int | None = None) -> Iterator[RecordedFrame]:
        """Decode the paired frames (every ``every``-th pair, at most ``limit``), in time order."""
        if every < 1:
            raise InvalidParameter(f"every must be >= 1, got {every}")
        d, c = self.depth_stream, self.color_stream
        if d is None or c is None:
            raise FileFormatError(
                f"recording {self.path}: expected a depth and a colour image stream, found "
                f"{[(s.topic, s.kind) for s in self.streams] or 'no image streams'}"
            )
        pairs = self.pairs(max_dt)[::every]
        if limit is not None:
            pairs = pairs[: int(limit)]
        want_d = {p[0]: k for k, p in enumerate(pairs)}
        want_c = {p[1]: k for k, p in enumerate(pairs)}
        got_d: dict[int, np.ndarray] = {}
        got_c: dict[int, np.ndarray] = {}
        n_d = n_c = 0
        src = self._src
        nxt = 0
        for topic, _ts, raw in src.messages([d.topic, c.topic]):
            if topic == d.topic:
                if n_d in want_d:
                    got_d[want_d[n_d]] = decode_depth(src.decode(raw, d.msgtype), d.msgtype, self.depth_unit_m)
                n_d += 1
            else:
                if n_c in want_c:
                    got_c[want_c[n_c]] = decode_color(src.decode(raw, c.msgtype), c.msgtype)
                n_c += 1
            while nxt in got_d and nxt in got_c:
                p = pairs[nxt]
                yield RecordedFrame(nxt, np.ascontiguousarray(got_c.pop(nxt)[..., ::-1]), got_d.pop(nxt), p[3], p[2])
                nxt += 1
        if nxt < len(pairs):
            raise FileFormatError(f"recording {self.path}: only {nxt} of {len(pairs)} paired frames could be read")


def open_recording(path: str | PathLike) -> Recording:
    """Open a RealSense .db3, a ROS 2 bag folder or a ROS 1 .bag and index its streams."""
    from leafkit.camera import CameraModel

    path = Path(path)
    if not path.exists():
        raise DataNotFound(f"recording {path} does not exist")
    src = _Source(path)
    image_topics = [t for t, ty in src.topics.items() if ty in _IMAGE_TYPES]
    info_topics = [t for t, ty in src.topics.items() if ty == "sensor_msgs/msg/CameraInfo"]
    string_topics = [t for t, ty in src.topics.items() if ty == "std_msgs/msg/String"]
    tf_topics = [t for t, ty in src.topics.items() if ty in ("tf2_msgs/msg/TFMessage", "geometry_msgs/msg/Transform")]

    streams = {t: StreamInfo(t, "other", src.topics[t], 0) for t in image_topics}
    stamps: dict[str, list[int]] = {t: [] for t in image_topics}
    logs: dict[str, list[tuple[int, int]]] = {t: [] for t in image_topics}
    infos: dict[str, object] = {}
    strings: dict[str, str] = {}
    tfs: list[tuple[str, object]] = []
    want = set(image_topics) | set(info_topics) | set(string_topics) | set(tf_topics)
    for topic, ts, raw in src.messages(want):
        ty = src.topics[topic]
        if topic in streams:
            s = streams[topic]
            msg = src.decode(raw, ty)
            t = _stamp_ns(msg, ts)
            stamps[topic].append(t)
            prev = logs[topic][-1] if logs[topic] else None
            logs[topic].append((ts, prev[1] + 1 if prev and prev[0] == ts else 0))
            s.count += 1
            s.first_ns = t if s.first_ns is None else min(s.first_ns, t)
            s.last_ns = t if s.last_ns is None else max(s.last_ns, t)
            if s.count == 1:
                s.frame_id = msg.header.frame_id
                if ty.endswith("CompressedImage"):
                    s.encoding = msg.format
                else:
                    s.encoding, s.width, s.height = msg.encoding, int(msg.width), int(msg.height)
                s.kind = _classify(topic, s.encoding)
                if s.width is None:
                    try:
                        img = decode_depth(msg, ty) if s.kind == "depth" else decode_color(msg, ty)
                        s.height, s.width = img.shape[:2]
                    except FileFormatError:
                        pass
        elif topic in info_topics and topic not in infos:
            infos[topic] = src.decode(raw, ty)
        elif topic in string_topics and topic not in strings:
            if "/tf/" in topic or topic.endswith("Depth_Units/value") or topic.endswith("/info"):
                strings[topic] = src.decode(raw, ty).data
        elif topic in tf_topics:
            tfs.append((topic, src.decode(raw, ty)))

    # camera_info: the one sharing the longest topic prefix with the image topic (or its frame_id)
    for s in streams.values():
        best, score = None, -1
        for it in info_topics:
            sc = _common_prefix(s.topic, it)
            if infos.get(it) is not None and infos[it].header.frame_id == s.frame_id and s.frame_id:
                sc += 1000
            if sc > score:
                best, score = it, sc
        if best is not None and score > 1:
            ci = infos[best]
            K = np.asarray(ci.k if hasattr(ci, "k") else ci.K, dtype=float).reshape(3, 3)
            D = np.asarray(ci.d if hasattr(ci, "d") else ci.D, dtype=float).ravel()
            if D.size not in (0, 4, 5, 8):
                D = np.r_[D, np.zeros(8)][: 8 if D.size > 5 else 5]
            if K[0, 0] > 0 and K[1, 1] > 0:
                try:
                    s.camera = CameraModel(K=K, dist=D, size=(int(ci.width), int(ci.height)), name=s.topic)
                    s.camera_info_topic = best
                except InvalidParameter:
                    s.camera = None

    unit = 0.001
    for t, v in strings.items():
        if t.endswith("Depth_Units/value"):
            try:
                unit = float(v)
            except ValueError:
                pass
    rec = Recording(
        path, src.format, sorted(streams.values(), key=lambda s: s.topic), unit, _src=src, _stamps=stamps, _logs=logs
    )
    rec.T_depth_to_color, rec.extrinsic_source = _extrinsic(rec, strings, tfs)
    return rec


def _classify(topic: str, encoding: str) -> str:
    e = encoding.lower()
    tl = topic.lower()
    if "compresseddepth" in e or any(e.startswith(x) for x in _DEPTH_ENCODINGS) or "depth" in tl:
        if "infrared" in tl or "/ir" in tl:
            return "other"
        return "depth"
    if (
        "color" in tl
        or "colour" in tl
        or "rgb" in tl
        or any(x in e for x in ("rgb8", "bgr8", "rgba", "bgra", "jpeg", "png"))
    ):
        return "color"
    return "other"


def _common_prefix(a: str, b: str) -> int:
    pa, pb = a.strip("/").split("/"), b.strip("/").split("/")
    n = 0
    for x, y in zip(pa, pb, strict=False):
        if x != y:
            break
        n += 1
    return n


_RS_TF = re.compile(r"rotation=([^;]+);translation=([^;]+)")


def _stream_ns(topic: str) -> str:
    """'/device_0/sensor_1/Color_0/image/data/compressed' -> '/device_0/sensor_1/Color_0'."""
    parts = topic.strip("/").split("/")
    return "/" + "/".join(parts[:3])


def _extrinsic(rec: Recording, strings: dict[str, str], tfs) -> tuple[np.ndarray | None, str | None]:
    """T_depth_to_color from the SDK's per-stream extrinsic strings, else from /tf_static."""
    d, c = rec.depth_stream, rec.color_stream
    if d is None or c is None:
        return None, None
    # librealsense: '<stream ns>/tf/ref_<k>' = "rotation=<column-major 3x3>;translation=<3>", the
    # transform from the reference frame to that stream: p_stream = R p_ref + t
    sdk = {}
    for t, v in strings.items():
        m = _RS_TF.search(v) if "/tf/" in t else None
        if m:
            R = np.array([float(x) for x in m.group(1).split(",")]).reshape(3, 3).T
            U, _, Vt = np.linalg.svd(R)  # the text keeps 6 decimals: make it exactly orthonormal
            R = U @ Vt
            tr = np.array([float(x) for x in m.group(2).split(",")])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, tr
            sdk[(_stream_ns(t), t.rsplit("/", 1)[-1])] = T
    for ref in {k[1] for k in sdk}:
        Td, Tc = sdk.get((_stream_ns(d.topic), ref)), sdk.get((_stream_ns(c.topic), ref))
        if Td is not None and Tc is not None:
            return Tc @ np.linalg.inv(Td), f"librealsense extrinsics ({ref})"
    # ROS tf: child pose in parent (p_parent = R p_child + t); resolve both optical frames to a common root
    edges = {}
    for _topic, msg in tfs:
        for tr in getattr(msg, "transforms", []):
            q = tr.transform.rotation
            R = _quat_to_R(q.x, q.y, q.z, q.w)
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = [tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z]
            edges[tr.child_frame_id.strip("/")] = (tr.header.frame_id.strip("/"), T)
    fd, fc = d.frame_id.strip("/"), c.frame_id.strip("/")
    if fd and fc and (fd in edges or fc in edges):
        Pd, rd = _pose_in_root(fd, edges)
        Pc, rc = _pose_in_root(fc, edges)
        if rd == rc:
            return np.linalg.inv(Pc) @ Pd, "tf"
    return None, None


def _pose_in_root(frame: str, edges: dict) -> tuple[np.ndarray, str]:
    T = np.eye(4)
    seen = set()
    while frame in edges and frame not in seen:
        seen.add(frame)
        parent, E = edges[frame]
        T = E @ T
        frame = parent
    return T, frame


def _quat_to_R(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = np.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# ----------------------------------------------------------------------------- convenience


_OPEN: dict = {}


def _cached(path: str | PathLike) -> Recording:
    """open_recording, cached per (path, size, mtime) for per-frame access."""
    p = Path(path)
    if not p.exists():
        raise DataNotFound(f"recording {p} does not exist")
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _OPEN:
        if len(_OPEN) >= 4:
            _OPEN.clear()
        _OPEN[key] = open_recording(p)
    return _OPEN[key]


def frame_timestamps(path: str | PathLike, max_dt: float = 0.02) -> list[float]:
    """Depth timestamps (s) of the recording's depth/colour pairs; frame ``i`` is :func:`read_frame` ``(path, i)``."""
    return [p[2] * 1e-9 for p in _cached(path).pairs(max_dt)]


def read_frame(path: str | PathLike, index: int, max_dt: float = 0.02) -> dict:
    """One pair as plain data: {"rgb" (H, W, 3) RGB, "depth_m", "depth_mm", "timestamp" (s), "rig"}.

    ``rig`` is the recording's :class:`~leafkit.camera.CameraRig` (None without camera_info).
    """
    rec = _cached(path)
    fr = rec.frame(index, max_dt)
    try:
        rig = rec.rig()
    except FileFormatError:
        rig = None
    return {
        "rgb": fr.rgb,
        "depth_m": fr.depth_m,
        "depth_mm": fr.depth_mm,
        "timestamp": fr.t_depth_ns * 1e-9,
        "t_color_ns": fr.t_color_ns,
        "t_depth_ns": fr.t_depth_ns,
        "rig": rig,
    }


def recording_info(path: str | PathLike) -> dict:
    """:meth:`Recording.info` of the recording at ``path``."""
    return open_recording(path).info()


def extract(
    path: str | PathLike,
    out_dir: str | PathLike,
    split: str = "test",
    max_dt: float = 0.02,
    every: int = 1,
    limit: int | None = None,
    progress: bool = True,
    prefix: str | None = None,
) -> dict:
    """Extract paired frames into the dataset layout; returns a summary dict.

    Writes images/<split>/, depth/<split>/ (no labels: recordings are not
    annotated), camera/color.yaml, camera/depth.yaml, camera/T_depth_to_color.yaml,
    rig.yaml, frames.csv and data.yaml (``synthetic: false``).
    """
    import csv
    import io

    from tqdm.auto import tqdm

    from leafkit import calib_io
    from leafkit.fsutil import atomic_write
    from leafkit.io import dataset as layout

    rec = open_recording(path)
    out = Path(out_dir)
    layout._check_split(split)
    pairs = rec.pairs(max_dt)[::every]
    n = len(pairs) if limit is None else min(len(pairs), int(limit))
    if n == 0:
        raise FileFormatError(
            f"recording {rec.path}: no depth/colour pairs within {max_dt * 1000:.0f} ms "
            f"(depth: {rec.depth_stream.topic if rec.depth_stream else None}, "
            f"colour: {rec.color_stream.topic if rec.color_stream else None})"
        )
    prefix = prefix if prefix is not None else re.sub(r"[^A-Za-z0-9_-]+", "_", rec.path.stem)
    rows = []
    bar = tqdm(total=n, desc="extracting", unit="frame", disable=not progress)
    for fr in rec.frames(max_dt=max_dt, every=every, limit=limit):
        name = f"{prefix}_{fr.index:05d}"
        p = layout.frame_paths(out, split, name)
        layout._imwrite(p["image"], fr.bgr, [])
        layout._imwrite(p["depth"], fr.depth_mm, [])
        rows.append([name, fr.t_color_ns, fr.t_depth_ns, round((fr.t_color_ns - fr.t_depth_ns) * 1e-6, 3)])
        bar.update(1)
    bar.close()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "t_color_ns", "t_depth_ns", "dt_ms"])
    w.writerows(rows)
    with atomic_write(out / "frames.csv") as fh:
        fh.write(buf.getvalue())
    cams = {}
    try:
        rig = rec.rig()
        (out / "camera").mkdir(parents=True, exist_ok=True)
        calib_io.write_camera(out / "camera" / "color.yaml", rig.color)
        calib_io.write_camera(out / "camera" / "depth.yaml", rig.depth)
        calib_io.write_transform(
            out / "camera" / "T_depth_to_color.yaml", rig.T_depth_to_color, name="T_depth_to_color"
        )
        calib_io.write_rig(out / "rig.yaml", rig)
        cams = {"rig": "rig.yaml", "extrinsic_source": rec.extrinsic_source}
    except FileFormatError as exc:
        cams = {"rig": None, "note": str(exc)}
    layout.write_data_yaml(out, synthetic=False, extra={"recording": str(rec.path), "format": rec.format})
    return {"out": str(out), "frames": len(rows), "split": split, "synthetic": False, **cams}
