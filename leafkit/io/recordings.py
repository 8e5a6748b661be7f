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
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter, number

_SQLITE_MAGIC = b"SQLite format 3\x00"
_SQLITE_FORMATS = ("realsense-db3", "ros2-db3")  # read by SQL directly
_BAG1_MAGIC = b"#ROSBAG V2.0"
_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_DEPTH_ENCODINGS = ("16uc1", "mono16", "z16", "32fc1")

#: What ``extract`` and ``info`` say when a recording holds no depth-to-colour extrinsic.
NO_EXTRINSIC = ("the recording holds no depth-to-colour extrinsic (no /tf_static or RealSense extrinsic): "
                "its rig takes the identity, but a D435's depth and colour imagers are about 15 mm apart; "
                "give your calibration (leafkit calibrate) with --rig to fuse and batch, or write it into an "
                "extracted folder's camera/T_depth_to_color.yaml and rig.yaml")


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
    camera_note: str | None = None  # why ``camera`` is None (no camera_info, an unusable K...)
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
        elif self.camera_note:
            d["camera_note"] = self.camera_note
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
        self._reader = None  # a rosbags Reader kept open for random access (its index is parsed once)
        self._lock = threading.Lock()  # one reader, threads of one batch worker take turns
        if path.is_dir():
            # rosbags' own message ("Expected metadata file 'x' does not exist") reads as if a file were
            # missing; a folder without metadata.yaml is simply not a bag
            if not (path / "metadata.yaml").is_file():
                raise FileFormatError(
                    f"recording {path}: a folder that is not a ROS 2 bag (it has no metadata.yaml); "
                    "expected a ROS 2 bag folder, a RealSense .db3 or a ROS 1 .bag file"
                )
            self.format = "ros2-bag"
            self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        else:
            try:
                with open(path, "rb") as fh:
                    head = fh.read(16)
            except OSError as exc:
                raise FileFormatError(f"recording {path}: cannot be read ({exc.strerror or exc})") from None
            if not head:
                raise FileFormatError(
                    f"recording {path}: the file is empty; expected a RealSense .db3 (SQLite) or a ROS 1 .bag"
                )
            if head.startswith(_SQLITE_MAGIC):
                # a ROS 2 bag's own .db3, given without its folder, has the same SQLite layout and is read
                # alike; it is labelled as what it is
                self.format = "ros2-db3" if (path.parent / "metadata.yaml").is_file() else "realsense-db3"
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
    def _sqlite_uri(self) -> str:
        # read-only URI; as_uri() percent-encodes '#', '?' and '%' (a bare f"file:{path}" cut the
        # name at '#'/'?', lost mode=ro and made SQLite create an empty file, or read row7%41 as row7A)
        return Path(self.path).resolve().as_uri() + "?mode=ro"

    def _topics(self) -> dict[str, str]:
        if self.format in _SQLITE_FORMATS:
            try:
                con = sqlite3.connect(self._sqlite_uri(), uri=True)
                rows = con.execute("SELECT name, type FROM topics").fetchall()
                con.close()
            except sqlite3.DatabaseError as exc:
                raise FileFormatError(
                    f"recording {self.path}: not a readable ROS 2 SQLite bag ({_one_line(exc)})"
                ) from None
            return {n: t for n, t in rows}
        if self.format == "ros1-bag":
            from rosbags.rosbag1 import Reader

            try:
                with Reader(self.path) as r:
                    return {c.topic: c.msgtype for c in r.connections}
            except Exception as exc:  # rosbags raises its own ReaderError types
                raise FileFormatError(f"recording {self.path}: not a readable ROS 1 bag ({_one_line(exc)}); a bag cut "
                                      "short (power loss while recording) loses its index: `rosbag reindex` "
                                      "rebuilds it") from None
        from rosbags.rosbag2 import Reader

        try:
            with Reader(self.path) as r:
                return {c.topic: c.msgtype for c in r.connections}
        except Exception as exc:
            raise FileFormatError(
                f"recording {self.path}: not a readable ROS 2 bag folder ({_one_line(exc)})"
            ) from None

    def messages(self, topics) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, raw bytes) of the given topics, in log-time order.

        A file that is damaged after its index (a truncated copy, a bad chunk) fails here, part-way
        through: that is a :class:`FileFormatError` naming the file, not the reader's own exception.
        """
        try:
            yield from self._messages(topics)
        except FileFormatError:
            raise
        except Exception as exc:  # sqlite3.DatabaseError, rosbags' ReaderError, struct/zlib/lz4 errors
            raise FileFormatError(
                f"recording {self.path}: the file is damaged, reading its messages failed ({type(exc).__name__}: {_one_line(exc)})"
            ) from None

    def _messages(self, topics) -> Iterator[tuple[str, int, bytes]]:
        topics = set(topics)
        if not topics:
            return
        if self.format in _SQLITE_FORMATS:
            con = sqlite3.connect(self._sqlite_uri(), uri=True)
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
        try:
            rows = self._rows_at(topic, log_ns)
        except Exception as exc:  # the file changed or is damaged since it was indexed
            raise FileFormatError(
                f"recording {self.path}: the file is damaged, reading {topic} failed ({type(exc).__name__}: {_one_line(exc)})"
            ) from None
        if len(rows) <= nth:
            raise FileFormatError(f"recording {self.path}: no message of {topic} at log time {log_ns} ns")
        return rows[nth][0]

    def _rows_at(self, topic: str, log_ns: int) -> list[tuple[bytes]]:
        if self.format in _SQLITE_FORMATS:
            con = sqlite3.connect(self._sqlite_uri(), uri=True)
            try:
                rows = con.execute(
                    "SELECT m.data FROM messages m JOIN topics t ON m.topic_id = t.id "
                    "WHERE t.name = ? AND m.timestamp = ? ORDER BY m.id",
                    (topic, int(log_ns)),
                ).fetchall()
            finally:
                con.close()
        else:
            with self._lock:
                if self._reader is None:
                    if self.format == "ros1-bag":
                        from rosbags.rosbag1 import Reader
                    else:
                        from rosbags.rosbag2 import Reader
                    r = Reader(self.path)
                    r.open()  # opening a reader per message re-read the whole index: O(frames) per frame
                    self._reader = r
                r = self._reader
                conns = [c for c in r.connections if c.topic == topic]
                rows = [
                    (raw,) for _c, _t, raw in r.messages(connections=conns, start=int(log_ns), stop=int(log_ns) + 1)
                ]
        return rows

    def close(self) -> None:
        """Close the reader kept for random access (it is reopened when needed)."""
        with self._lock:
            if self._reader is not None:
                try:
                    self._reader.close()
                finally:
                    self._reader = None

    def _register(self, conns) -> None:
        """ROS 1 bags carry their message definitions: register types the store lacks."""
        from rosbags.typesys import get_types_from_msg

        for c in conns:
            if c.msgtype not in self.typestore.types and c.msgdef and c.msgdef.data:
                try:
                    self.typestore.register(get_types_from_msg(c.msgdef.data, c.msgtype))
                except Exception:  # a definition we cannot parse: that topic is skipped
                    pass

    def decode(self, raw: bytes, msgtype: str, where: str | None = None):
        """Deserialize one message; ``where`` ("<topic> message <k>") names it in the error."""
        try:
            if self.format == "ros1-bag":
                return self.typestore.deserialize_ros1(raw, msgtype)
            return self.typestore.deserialize_cdr(raw, msgtype)
        except Exception as exc:
            what = f"{where} ({msgtype})" if where else f"a {msgtype} message"
            raise FileFormatError(f"recording {self.path}: cannot decode {what} ({_one_line(exc)})") from None


def _one_line(exc: BaseException, limit: int = 300) -> str:
    """A reader's exception text on one line (YAML and rosbags messages span several), cut to ``limit``."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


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


def _raw_pixels(msg, bytes_per_pixel: int, what: str) -> np.ndarray:
    """The (H, W * bytes_per_pixel) pixel bytes of a raw ``sensor_msgs/Image``.

    The size fields are checked against the data first: a message cut short (a dropped USB
    packet, a truncated bag) must be an error naming the sizes, not a numpy reshape failure
    or, when only ``step`` is wrong, an image of garbage that is written as if it were good.
    """
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.frombuffer(bytes(msg.data), np.uint8)
    desc = f"{what} image ({msg.encoding}, {W}x{H}, step {step})"
    if H < 1 or W < 1:
        raise FileFormatError(f"{desc}: expected a width and a height of at least 1 pixel")
    if step < W * bytes_per_pixel:
        raise FileFormatError(
            f"{desc}: the row step is shorter than width x {bytes_per_pixel} bytes per pixel = {W * bytes_per_pixel}"
        )
    if raw.size != H * step:
        raise FileFormatError(f"{desc}: has {raw.size} bytes of data, expected height x step = {H * step}")
    return raw.reshape(H, step)[:, : W * bytes_per_pixel]


def decode_depth(msg, msgtype: str, depth_unit_m: float = 0.001) -> np.ndarray:
    """A depth Image / CompressedImage message -> (H, W) uint16 millimetres (FileFormatError if malformed)."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        fmt = msg.format.lower()
        data = bytes(msg.data)
        if "compresseddepth" in fmt:
            # image_transport compressed_depth: ConfigHeader {int32 format; float depthParam[2]} then PNG
            header, png = data[:12], data[12:]
            img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED) if len(data) > 12 else None
            if img is None:
                raise FileFormatError(
                    f"compressedDepth message of {len(data)} bytes: the PNG after the 12-byte header does not decode"
                )
            if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
                raise FileFormatError(
                    f"compressedDepth message: expected a one-channel 16-bit PNG, found {img.dtype} {img.shape}"
                )
            if "32fc1" in fmt:
                qa, qb = np.frombuffer(header[4:12], "<f4")
                with np.errstate(divide="ignore", invalid="ignore"):
                    z = np.where(img > 0, qa / (img.astype(np.float64) - qb), 0.0)
                return _m_to_mm(z)
            return _unit_to_mm(img.astype(np.uint16), depth_unit_m)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise FileFormatError(
                f"compressed depth message with format {msg.format!r}: expected a one-channel 16-bit PNG"
            )
        return _unit_to_mm(img, depth_unit_m)
    enc = msg.encoding.lower()
    if enc in ("16uc1", "mono16", "z16"):
        dt = ">u2" if msg.is_bigendian else "<u2"
        img = _raw_pixels(msg, 2, "depth").copy().view(dt).astype(np.uint16)
        return _unit_to_mm(img, depth_unit_m)
    if enc == "32fc1":
        dt = ">f4" if msg.is_bigendian else "<f4"
        z = _raw_pixels(msg, 4, "depth").copy().view(dt).astype(np.float64)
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
    """A colour Image / CompressedImage message -> (H, W, 3) uint8 BGR (FileFormatError if malformed)."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        data = bytes(msg.data)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        if img is None:
            raise FileFormatError(f"compressed colour message with format {msg.format!r} does not decode")
        return img  # PNG/JPEG decode to BGR
    enc = msg.encoding.lower()
    H, W = int(msg.height), int(msg.width)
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
    raw = _raw_pixels(msg, ch, "colour")
    img = raw.reshape(H, W, ch) if ch > 1 else raw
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
        """The :class:`~leafkit.camera.CameraRig` from camera_info (identity extrinsic if none recorded:
        :data:`NO_EXTRINSIC`; ``extract`` and ``info`` say so)."""
        from leafkit.camera import CameraRig

        d, c = self.depth_stream, self.color_stream
        if d is None or c is None or d.camera is None or c.camera is None:
            why = []
            for kind, st in (("depth", d), ("colour", c)):
                if st is None:
                    why.append(f"no {kind} image stream")
                elif st.camera is None:
                    why.append(f"{kind} stream {st.topic}: {st.camera_note or 'no camera_info'}")
            raise FileFormatError(
                f"recording {self.path}: no camera rig (needs camera_info for both the depth and the colour "
                f"stream): {'; '.join(why)}"
            )
        T = self.T_depth_to_color if self.T_depth_to_color is not None else np.eye(4)
        try:
            return CameraRig(color=c.camera, depth=d.camera, T_depth_to_color=T)
        except InvalidParameter as exc:  # a damaged extrinsic (NaN quaternion...) is the file's fault
            raise FileFormatError(f"recording {self.path}: no camera rig: {exc} ({self.extrinsic_source})") from None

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

        Pairs are taken closest first, each frame at most once, never further apart than
        ``max_dt`` s: a depth frame takes the nearest colour frame that a closer pair has not
        taken (so two depth and two colour frames with one stamp make two pairs).
        """
        max_dt = _check_max_dt(max_dt)
        memo = self.__dict__.setdefault("_pairs_memo", {})  # frame() asks for them once per frame
        if max_dt not in memo:
            memo[max_dt] = self._pairs(max_dt)
        return list(memo[max_dt])

    def _pairs(self, max_dt: float) -> list[tuple[int, int, int, int]]:
        d, c = self.depth_stream, self.color_stream
        if d is None or c is None:
            return []
        td = np.asarray(self._stamps[d.topic], dtype=np.int64)
        tc = np.asarray(self._stamps[c.topic], dtype=np.int64)
        if len(td) == 0 or len(tc) == 0:
            return []
        order = np.argsort(tc, kind="stable")
        tcs = tc[order]
        lim = int(max_dt * 1e9)
        # every colour frame within max_dt of a depth frame is a candidate; the closest pairs are taken
        # first, each frame once. A depth frame whose nearest colour frame went to a nearer depth frame
        # takes its next one within max_dt (duplicated stamps: two depth and two colour frames at one
        # time are two pairs, not one), and a colour frame still goes to the depth frame nearest to it.
        lo = np.searchsorted(tcs, td - lim, side="left")
        hi = np.searchsorted(tcs, td + lim, side="right")
        at = np.searchsorted(tcs, td)
        cand = []
        for i, t in enumerate(td):
            # the (at most 8) colour frames nearest in time, within max_dt: 4 on each side of its time
            for k in range(max(int(lo[i]), int(at[i]) - 4), min(int(hi[i]), int(at[i]) + 4)):
                cand.append((abs(int(tcs[k]) - int(t)), i, int(order[k])))
        taken_c: set[int] = set()
        taken_d: set[int] = set()
        out = []
        for _dt, i, j in sorted(cand):
            if j not in taken_c and i not in taken_d:
                taken_c.add(j)
                taken_d.add(i)
                out.append((i, j, int(td[i]), int(tc[j])))
        return sorted(out, key=lambda p: p[2])

    def frame(self, index: int, max_dt: float = 0.02) -> RecordedFrame:
        """The ``index``-th depth/colour pair (random access; see :meth:`pairs`)."""
        pairs = self.pairs(max_dt)
        try:  # 1.7 is not a frame (int() made it frame 1), nor is "x"
            index = number("frame index", index, 0, len(pairs) - 1, integer=True)
        except InvalidParameter:
            raise InvalidParameter(f"frame index must be an integer in [0, {len(pairs)}) for recording {self.path}, "
                                   f"got {index!r}") from None
        i, j, td, tc = pairs[index]
        d, c = self.depth_stream, self.color_stream
        src = self._src
        depth = self._decode_image(d, src.message_at(d.topic, *self._logs[d.topic][i]), i)
        bgr = self._decode_image(c, src.message_at(c.topic, *self._logs[c.topic][j]), j)
        return RecordedFrame(int(index), np.ascontiguousarray(bgr[..., ::-1]), depth, tc, td)

    def _decode_image(self, s: StreamInfo, raw: bytes, k: int) -> np.ndarray:
        """Message ``k`` of image stream ``s`` -> uint16 mm (depth) or BGR (colour); errors name both.

        A frame whose size differs from the stream's first one is refused too: it does not fit the
        stream's camera_info and would be written as a frame of another camera.
        """
        where = f"{s.topic} message {k}"
        msg = self._src.decode(raw, s.msgtype, where)
        try:
            if s.kind == "depth":
                img = decode_depth(msg, s.msgtype, self.depth_unit_m)
            else:
                img = decode_color(msg, s.msgtype)
        except FileFormatError as exc:
            raise FileFormatError(f"recording {self.path}: {where}: {exc}") from None
        if s.width and s.height and img.shape[:2] != (s.height, s.width):
            raise FileFormatError(
                f"recording {self.path}: {where}: the image is {img.shape[1]}x{img.shape[0]} pixels, "
                f"the stream's first is {s.width}x{s.height}"
            )
        return img

    def frames(self, max_dt: float = 0.02, every: int = 1, limit: int | None = None,
               ordered: bool = True) -> Iterator[RecordedFrame]:
        """Decode the paired frames (every ``every``-th pair, at most ``limit``), in time order; each
        frame's ``index`` is its pair's number in :meth:`pairs` (0, every, 2 every, ...).

        ``ordered=False`` yields each pair as soon as both its images are read (log order): a
        recording whose header clock jumped back then holds no run of decoded frames in memory
        waiting for an earlier one (``extract`` reads so).
        """
        every = number("every", every, 1, integer=True)
        limit = number("limit", limit, 0, integer=True, none=True)  # -1 would have meant all but the last
        d, c = self.depth_stream, self.color_stream
        if d is None or c is None:
            raise FileFormatError(
                f"recording {self.path}: expected a depth and a colour image stream, found "
                f"{[(s.topic, s.kind) for s in self.streams] or 'no image streams'}"
            )
        pairs = self.pairs(max_dt)[::every]
        if limit is not None:
            pairs = pairs[:limit]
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
                    got_d[want_d[n_d]] = self._decode_image(d, raw, n_d)
                n_d += 1
            else:
                if n_c in want_c:
                    got_c[want_c[n_c]] = self._decode_image(c, raw, n_c)
                n_c += 1
            if ordered:
                ready = []
                while nxt + len(ready) in got_d and nxt + len(ready) in got_c:
                    ready.append(nxt + len(ready))
            else:
                ready = [k for k in got_d if k in got_c]
            for k in ready:
                p = pairs[k]
                # the pair's own number (as fuse --index and batch ids count), also with every > 1
                yield RecordedFrame(k * every, np.ascontiguousarray(got_c.pop(k)[..., ::-1]), got_d.pop(k), p[3], p[2])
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
            msg = src.decode(raw, ty, f"{topic} message {s.count}")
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
            infos[topic] = src.decode(raw, ty, f"{topic} message 0")
        elif topic in string_topics and topic not in strings:
            if "/tf/" in topic or topic.endswith("Depth_Units/value") or topic.endswith("/info"):
                strings[topic] = src.decode(raw, ty, f"{topic} message 0").data
        elif topic in tf_topics:
            tfs.append((topic, src.decode(raw, ty, f"{topic} message")))

    # camera_info: the one sharing the longest topic prefix with the image topic (or its frame_id).
    # A stream left without a camera keeps the reason in camera_note: `info` shows it and `extract`
    # warns with it, instead of silently writing no rig.
    for s in streams.values():
        best, score = None, -1
        for it, ci in infos.items():
            sc = _common_prefix(s.topic, it)
            if ci.header.frame_id == s.frame_id and s.frame_id:
                sc += 1000
            if sc > score:
                best, score = it, sc
        if best is None or score <= 1:
            s.camera_note = "no camera_info message found for it" + (
                f" (camera_info topics: {sorted(infos)})" if infos else ""
            )
            continue
        s.camera, s.camera_note = _camera_from_info(infos[best], best, s.topic, CameraModel)
        if s.camera is not None and s.width and s.height and tuple(s.camera.size) != (s.width, s.height):
            # intrinsics of another resolution would put every point in the wrong pixel (fuse refuses them)
            s.camera, s.camera_note = None, (f"camera_info {best} is for {s.camera.size[0]}x{s.camera.size[1]} "
                                             f"images, the stream's are {s.width}x{s.height}")
        if s.camera is not None:
            s.camera_info_topic = best

    from leafkit.io.dataset import DEPTH_UNITS_RANGE_M

    unit = 0.001
    for t, v in strings.items():
        if t.endswith("Depth_Units/value"):
            # a wrong unit scales every depth pixel: an unreadable one is an error, not a silent 1 mm
            try:
                unit = float(v)
            except ValueError:
                unit = float("nan")
            lo, hi = DEPTH_UNITS_RANGE_M  # the range a data set's own depth_units_m may take
            if not (np.isfinite(unit) and lo <= unit <= hi):
                raise FileFormatError(
                    f"recording {path}: {t} holds {v!r}, expected the depth unit in metres, {lo:g} to {hi:g} "
                    "(RealSense cameras record 0.0001 or 0.001)"
                )
    rec = Recording(
        path, src.format, sorted(streams.values(), key=lambda s: s.topic), unit, _src=src, _stamps=stamps, _logs=logs
    )
    rec.T_depth_to_color, rec.extrinsic_source = _extrinsic(rec, strings, tfs)
    return rec


def _camera_from_info(ci, info_topic: str, image_topic: str, CameraModel) -> tuple[object | None, str | None]:
    """(CameraModel, None) from a camera_info message, or (None, why it is unusable)."""
    K = np.asarray(ci.k if hasattr(ci, "k") else ci.K, dtype=float).ravel()
    D = np.asarray(ci.d if hasattr(ci, "d") else ci.D, dtype=float).ravel()
    if K.size != 9:
        return None, f"camera_info {info_topic} has a K of {K.size} values, expected 9"
    K = K.reshape(3, 3)
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
        return None, (
            f"camera_info {info_topic} has an unusable K (fx={K[0, 0]:g}, fy={K[1, 1]:g}, cx={K[0, 2]:g}, "
            f"cy={K[1, 2]:g}; expected finite values and fx, fy > 0)"
        )
    if D.size not in (0, 4, 5, 8):
        D = np.r_[D, np.zeros(8)][: 8 if D.size > 5 else 5]
    try:
        return CameraModel(K=K, dist=D, size=(int(ci.width), int(ci.height)), name=image_topic), None
    except InvalidParameter as exc:
        return None, f"camera_info {info_topic} is unusable: {exc}"


def _classify(topic: str, encoding: str) -> str:
    """"depth", "color" or "other": an unambiguous encoding decides, the topic's words only otherwise.

    A depth encoding (16UC1, compressedDepth, ...) is depth unless the topic names an infrared
    imager; rgb8/bgr8/yuyv/JPEG... are colour whatever the topic says (a namespace such as
    /depth_camera/ must not turn the colour stream into depth). mono8, PNG and unknown formats go by
    the topic: infrared, depth, colour, in that order.
    """
    e = encoding.lower()
    tl = topic.lower()
    infrared = "infrared" in tl or re.search(r"(^|/)(infra|ir)(\d*|_[^/]*)(/|$)", tl) is not None
    if "compresseddepth" in e or any(e.startswith(x) for x in _DEPTH_ENCODINGS):
        return "other" if infrared else "depth"
    if any(x in e for x in ("rgb8", "bgr8", "rgba", "bgra", "yuyv", "uyvy", "yuv422", "jpeg", "jpg")):
        return "color"
    if infrared:
        return "other"
    if "depth" in tl:
        return "depth"
    if "color" in tl or "colour" in tl or "rgb" in tl or "png" in e:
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
            try:
                R = np.array([float(x) for x in m.group(1).split(",")]).reshape(3, 3).T
                tr = np.array([float(x) for x in m.group(2).split(",")]).reshape(3)
            except ValueError:  # a malformed extrinsic string: as if it were not there
                continue
            if not (np.all(np.isfinite(R)) and np.all(np.isfinite(tr))):
                continue
            U, _, Vt = np.linalg.svd(R)  # the text keeps 6 decimals: make it exactly orthonormal
            R = U @ Vt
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


_OPEN_LOCK = threading.Lock()


def _cached(path: str | PathLike) -> Recording:
    """open_recording, cached per (path, size, mtime) for per-frame access (thread-safe)."""
    p = Path(path)
    if not p.exists():
        raise DataNotFound(f"recording {p} does not exist")
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    with _OPEN_LOCK:
        if key not in _OPEN:
            if len(_OPEN) >= 4:
                for rec in _OPEN.values():
                    rec._src.close()  # a reader still using one reopens it (close() takes its lock)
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
    rig.yaml, frames.csv and data.yaml (``synthetic: false``, with the
    extraction's options under ``extraction``).

    ``out_dir`` must not exist or be empty, or hold a complete extraction of the
    same recording (same size and modification time) with the same options: that
    one is returned as it is (``"reused": True`` in the summary).  Any other
    non-empty folder is refused with :class:`~leafkit.errors.OutputError`; nothing
    in it is changed.  The frames are written into a hidden folder inside
    ``out_dir`` and moved up only when everything is written, so a recording that
    fails half-way (a truncated message) leaves no partial dataset; while it runs
    the folder is locked against a second extraction.
    A recording without usable camera_info still gives the frames, without
    rig.yaml and camera/; the summary's ``"note"`` says why.
    """
    import csv
    import io

    from leafkit import calib_io
    from leafkit.errors import OutputError
    from leafkit.fsutil import atomic_write, replace_entries, staging_dir, user_entries
    from leafkit.io import dataset as layout
    from leafkit.progress import tqdm

    # every parameter and the output folder are checked before the (possibly long) indexing of the recording
    path = Path(path)
    layout._check_split(split)
    max_dt = _check_max_dt(max_dt)
    every = number("every", every, 1, integer=True)
    limit = number("limit", limit, 1, integer=True, none=True)
    if prefix is None:
        prefix = re.sub(r"[^A-Za-z0-9_-]+", "_", path.stem)
    elif not isinstance(prefix, str) or not re.fullmatch(r"[A-Za-z0-9_.-]*", prefix) or prefix.startswith("."):
        raise InvalidParameter(f"prefix must be letters, digits, '_', '-' or '.' (not first), got {prefix!r}")
    if not path.exists():
        raise DataNotFound(f"recording {path} does not exist")
    out = Path(out_dir)
    options = _extraction_options(path, split, max_dt, every, limit, prefix)
    previous = _check_extract_out(out, options)
    if previous is not None:
        return previous

    rec = open_recording(path)
    pairs = rec.pairs(max_dt)[::every]
    n = len(pairs) if limit is None else min(len(pairs), limit)
    if n == 0:
        raise FileFormatError(
            f"recording {rec.path}: no depth/colour pairs within {max_dt * 1000:g} ms "
            f"(depth: {rec.depth_stream.topic if rec.depth_stream else None}, "
            f"colour: {rec.color_stream.topic if rec.color_stream else None})"
        )
    # the temporary folder goes inside the output folder (same file system, also for a mount point);
    # its entries are moved up into the folder at the end (staging_dir also locks the folder against
    # a second run and removes what interrupted runs left)
    target = out.resolve()
    with staging_dir(target, "output folder") as tmp:
        rows = []
        with tqdm(total=n, desc="extracting", unit="frame", disable=not progress) as bar:
            for fr in rec.frames(max_dt=max_dt, every=every, limit=limit, ordered=False):
                name = f"{prefix}_{fr.index:05d}"
                p = layout.frame_paths(tmp, split, name)
                layout._imwrite(p["image"], fr.bgr, [])
                layout._imwrite(p["depth"], fr.depth_mm, [])
                rows.append([name, fr.t_color_ns, fr.t_depth_ns, round((fr.t_color_ns - fr.t_depth_ns) * 1e-6, 3)])
                bar.update(1)
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["name", "t_color_ns", "t_depth_ns", "dt_ms"])
        w.writerows(sorted(rows, key=lambda r: r[2]))  # read in log order: listed in pair (depth time) order
        with atomic_write(tmp / "frames.csv") as fh:
            fh.write(buf.getvalue())
        try:
            rig = rec.rig()
            (tmp / "camera").mkdir()
            calib_io.write_camera(tmp / "camera" / "color.yaml", rig.color)
            calib_io.write_camera(tmp / "camera" / "depth.yaml", rig.depth)
            calib_io.write_transform(
                tmp / "camera" / "T_depth_to_color.yaml", rig.T_depth_to_color, name="T_depth_to_color"
            )
            calib_io.write_rig(tmp / "rig.yaml", rig)
            cams = {"rig": "rig.yaml", "extrinsic_source": rec.extrinsic_source}
            if rec.T_depth_to_color is None:
                cams["warning"] = NO_EXTRINSIC
        except FileFormatError as exc:
            cams = {"rig": None, "note": str(exc)}
        layout.write_data_yaml(
            tmp,
            synthetic=False,
            extra={
                "path": str(target),  # where the folder will be, not the temporary name
                "recording": str(Path(rec.path).resolve()),
                "format": rec.format,
                "extraction": {"options": options, "frames": len(rows), **cams},
            },
        )
        others = user_entries(target)
        if others:  # the folder filled up since the check above: never overwrite
            raise OutputError(f"cannot extract into {out}: it is no longer empty ({others[0].name})")
        replace_entries(tmp, target, sorted(p.name for p in tmp.iterdir()))
    return {"out": str(out), "frames": len(rows), "split": split, "synthetic": False, **cams}


def _check_max_dt(max_dt) -> float:
    return number("max_dt (largest depth/colour time difference, s)", max_dt, 0.0, low_open=True)


def _extraction_options(path: Path, split: str, max_dt: float, every: int, limit: int | None, prefix: str) -> dict:
    """What makes two extractions the same: the recording (path, size, modification time) and the options."""
    files = [path] if path.is_file() else [p for p in path.iterdir() if p.is_file()]
    stats = [p.stat() for p in files]
    return {
        "recording": str(path.resolve()),
        "bytes": sum(st.st_size for st in stats),
        "mtime_ns": max((st.st_mtime_ns for st in stats), default=0),
        "split": split,
        "max_dt_s": max_dt,
        "every": every,
        "limit": limit,
        "prefix": prefix,
    }


def _check_extract_out(out: Path, options: dict) -> dict | None:
    """Refuse an output folder that is in the way; return the summary of an identical earlier extraction."""
    import json

    import yaml

    from leafkit.errors import OutputError
    from leafkit.fsutil import check_dir_path, user_entries

    check_dir_path(out, "extraction folder")
    if not user_entries(out):
        return None  # new, empty, or holding only what an interrupted extraction left (removed then)
    found = "files that are not an extraction"
    try:
        d = yaml.safe_load((out / "data.yaml").read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        d = None
    if isinstance(d, dict):
        ex = d.get("extraction")
        if d.get("synthetic") is True:
            found = "a synthetic dataset"
        elif isinstance(ex, dict) and isinstance(ex.get("options"), dict):
            if json.dumps(ex["options"], sort_keys=True) == json.dumps(options, sort_keys=True):
                names = _csv_names(out / "frames.csv")
                split = options["split"]
                complete = (
                    names is not None
                    and len(names) == ex.get("frames")
                    and all((out / sub / split / f"{nm}.png").is_file() for nm in names for sub in ("images", "depth"))
                )
                if complete:
                    keep = {k: v for k, v in ex.items() if k in ("rig", "extrinsic_source", "note")}
                    return {
                        "out": str(out),
                        "frames": len(names),
                        "split": split,
                        "synthetic": False,
                        "reused": True,
                        **keep,
                    }
                found = "an incomplete extraction of this recording"
            elif ex["options"].get("recording") != options["recording"]:
                found = f"an extraction of another recording ({ex['options'].get('recording')})"
            else:
                found = "an extraction of this recording with other options (or made before the file changed)"
        else:
            found = "a dataset (data.yaml) that is not an extraction"
    raise OutputError(
        f"output folder {out} is not empty: it holds {found}; expected a new or empty folder "
        "(or an earlier extraction of the same recording with the same options). Nothing in it was changed"
    )


def _csv_names(path: Path) -> list[str] | None:
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error):
        return None
    if not rows or rows[0][:1] != ["name"]:
        return None
    return [r[0] for r in rows[1:] if r]
