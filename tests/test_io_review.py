"""Review of leafkit.io.pointclouds / leafkit.fsutil against files other tools write.

The expected values come from numpy (the raw bytes written here) and, where open3d reads a file
right, from open3d.io.read_point_cloud.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from leafkit.errors import FileFormatError, InvalidParameter
from leafkit.io.pointclouds import read_point_cloud, read_reference_leaf, write_point_cloud

PCD_TYPE = {"f": "F", "i": "I", "u": "U"}


def _pcd(path, table: np.ndarray, mode: str, width=None, height=1, ascii_rows=None) -> None:
    """A PCD file as PCL's pcd_writer lays it out (binary_compressed: LZF of literal runs only)."""
    names = table.dtype.names
    sub = [table.dtype[n] for n in names]
    size = [(d.base if d.shape else d).itemsize for d in sub]
    typ = [PCD_TYPE[(d.base if d.shape else d).kind] for d in sub]
    count = [int(np.prod(d.shape)) if d.shape else 1 for d in sub]
    n = len(table)
    head = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {' '.join(names)}\n"
            f"SIZE {' '.join(map(str, size))}\nTYPE {' '.join(typ)}\nCOUNT {' '.join(map(str, count))}\n"
            f"WIDTH {width or n}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {mode}\n").encode()
    if mode == "ascii":
        body = "".join(r + "\n" for r in ascii_rows).encode()
    elif mode == "binary":
        body = table.tobytes()
    else:
        raw = b"".join(np.ascontiguousarray(table[k]).tobytes() for k in names)
        comp = b"".join(bytes([len(raw[i:i + 32]) - 1]) + raw[i:i + 32] for i in range(0, len(raw), 32))
        body = struct.pack("<II", len(comp), len(raw)) + comp
    path.write_bytes(head + body)


def _xyz(n=20, dtype="<f4", extra=(), seed=0):
    rng = np.random.default_rng(seed)
    t = np.zeros(n, [("x", dtype), ("y", dtype), ("z", dtype), *extra])
    for c in "xyz":
        t[c] = rng.normal(0, 2, n)
    return t


@pytest.mark.parametrize("mode", ["binary", "binary_compressed"])
def test_pcd_double_fields(tmp_path, mode):
    # open3d 0.20 reads the points of a binary PCD with SIZE 8 fields as zeros
    t = _xyz(dtype="<f8")
    _pcd(tmp_path / "d.pcd", t, mode)
    pc = read_point_cloud(tmp_path / "d.pcd")
    assert np.array_equal(pc.points, np.column_stack([t["x"], t["y"], t["z"]]))


@pytest.mark.parametrize("mode", ["ascii", "binary", "binary_compressed"])
def test_pcd_intensity_ring_padding_count_kept(tmp_path, mode):
    t = _xyz(extra=[("_", "u1", (4,)), ("intensity", "<f4"), ("ring", "<u2"), ("hist", "<f4", (2,))])
    t["intensity"] = np.arange(20) * 0.5
    t["ring"] = np.arange(20) % 16
    t["hist"] = np.arange(40).reshape(20, 2)
    rows = [f"{float(r['x'])!r} {float(r['y'])!r} {float(r['z'])!r} 0 0 0 0 {float(r['intensity'])!r} {r['ring']} "
            f"{float(r['hist'][0])!r} {float(r['hist'][1])!r}" for r in t]
    _pcd(tmp_path / "c.pcd", t, mode, ascii_rows=rows)
    pc = read_point_cloud(tmp_path / "c.pcd")
    assert np.allclose(pc.points, np.column_stack([t["x"], t["y"], t["z"]]))
    assert pc.extra_names == ("intensity", "ring", "hist[0]", "hist[1]")
    assert np.array_equal(pc.extra, np.column_stack([t["intensity"], t["ring"], t["hist"]]))


@pytest.mark.parametrize("mode", ["ascii", "binary", "binary_compressed"])
def test_pcd_packed_rgb_organized_nan(tmp_path, mode):
    t = _xyz(n=12, extra=[("rgb", "<f4")])
    t["x"][::4] = t["y"][::4] = t["z"][::4] = np.nan  # organized 4x3 cloud with holes
    c = np.random.default_rng(1).integers(0, 256, (12, 3)).astype(np.uint32)
    bits = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    t["rgb"] = bits.view(np.float32)
    # PCL's ascii writer prints a float 'rgb' field's bits as an unsigned integer
    rows = [f"{x!r} {y!r} {z!r} {b}" for (x, y, z, _), b in zip(t.tolist(), bits, strict=True)]
    _pcd(tmp_path / "o.pcd", t, mode, width=4, height=3, ascii_rows=rows)
    pc = read_point_cloud(tmp_path / "o.pcd")
    assert pc.points.shape == (12, 3)
    assert np.allclose(pc.points, np.column_stack([t["x"], t["y"], t["z"]]), equal_nan=True)
    assert np.allclose(pc.colors, c / 255)


def test_pcd_without_points_line(tmp_path):
    p = tmp_path / "v5.pcd"
    p.write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nDATA ascii\n1 2 3\n4 5 6\n")
    assert np.array_equal(read_point_cloud(p).points, [[1, 2, 3], [4, 5, 6]])


def test_pcd_binary_compressed_written_by_open3d(tmp_path):
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(2)
    P = np.round(rng.normal(size=(3000, 3)), 2)  # repeats: LZF back references
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pc.colors = o3d.utility.Vector3dVector(rng.integers(0, 3, (3000, 3)) / 255)
    p = tmp_path / "c.pcd"
    assert o3d.io.write_point_cloud(str(p), pc, compressed=True)
    ref = o3d.io.read_point_cloud(str(p))
    mine = read_point_cloud(p)
    assert np.array_equal(mine.points, np.asarray(ref.points))
    assert np.allclose(mine.colors, np.asarray(ref.colors))


def test_pcd_corrupt_or_truncated(tmp_path):
    t = _xyz()
    _pcd(tmp_path / "c.pcd", t, "binary_compressed")
    good = (tmp_path / "c.pcd").read_bytes()
    for name, data in {"short.pcd": good[:-9], "bad.pcd": good[:-60] + b"\xff" * 60}.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(FileFormatError, match=name):
            read_point_cloud(tmp_path / name)


def _ply(path, props, table, fmt, faces_first=False, nl="\n"):
    e = {"ascii": "=", "binary_little_endian": "<", "binary_big_endian": ">"}[fmt]
    head = ["ply", f"format {fmt} 1.0", "comment CloudCompare", "obj_info exported"]
    face = ["element face 1", "property list uchar int vertex_indices"]
    vert = [f"element vertex {len(table)}"] + [f"property {t} {n}" for n, t in props]
    head += (face + vert) if faces_first else (vert + face)
    out = (nl.join([*head, "end_header"]) + nl).encode()
    if fmt == "ascii":
        fb = b"3 0 1 2\n"
        vb = "".join(" ".join(repr(v) for v in row) + "\n" for row in table.tolist()).encode()
    else:
        fb = b"\x03" + np.array([0, 1, 2], e + "i4").tobytes()
        vb = table.astype(table.dtype.newbyteorder(e)).tobytes()
    path.write_bytes(out + (fb + vb if faces_first else vb + fb))


PLY_NP = {"double": "f8", "float": "f4", "uchar": "u1"}


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("faces_first", [False, True])
def test_ply_any_property_order_types_and_colors(tmp_path, fmt, faces_first):
    # CloudCompare-like: a scalar field first, z before x, doubles, colours between; open3d returns garbage
    props = [("scalar_Intensity", "float"), ("z", "double"), ("red", "uchar"), ("x", "double"),
             ("green", "uchar"), ("y", "double"), ("blue", "uchar")]
    rng = np.random.default_rng(3)
    t = np.zeros(10, [(n, PLY_NP[ty]) for n, ty in props])
    for n, ty in props:
        t[n] = rng.integers(0, 256, 10) if ty == "uchar" else rng.normal(0, 1e3, 10) + 4.4e6
    _ply(tmp_path / "c.ply", props, t, fmt, faces_first)
    pc = read_point_cloud(tmp_path / "c.ply")
    assert np.array_equal(pc.points, np.column_stack([t["x"], t["y"], t["z"]]))
    assert np.allclose(pc.colors, np.column_stack([t["red"], t["green"], t["blue"]]) / 255)
    assert pc.extra_names == ("scalar_Intensity",) and np.array_equal(pc.extra[:, 0], t["scalar_Intensity"])


@pytest.mark.parametrize("fmt", ["ascii", "binary_big_endian"])
def test_ply_float_colors_are_not_divided_by_255(tmp_path, fmt):
    props = [("x", "float"), ("y", "float"), ("z", "float"), ("red", "float"), ("green", "float"), ("blue", "float")]
    t = np.zeros(4, [(n, "f4") for n, _ in props])
    t["red"], t["green"], t["blue"] = 0.25, 0.5, 1.0
    _ply(tmp_path / "f.ply", props, t, fmt)
    assert np.allclose(read_point_cloud(tmp_path / "f.ply").colors, [[0.25, 0.5, 1.0]] * 4)


def test_ply_windows_line_endings(tmp_path):
    props = [("x", "float"), ("y", "float"), ("z", "float")]
    t = _xyz(n=5)
    _ply(tmp_path / "w.ply", props, t, "binary_little_endian", nl="\r\n")
    assert np.allclose(read_point_cloud(tmp_path / "w.ply").points, np.column_stack([t["x"], t["y"], t["z"]]))


@pytest.mark.parametrize("binary", [True, False])
def test_ply_write_keeps_full_precision(tmp_path, binary):
    # open3d's ascii PLY writer keeps 6 significant digits: metres lost on georeferenced points
    P = np.array([[500123.456789, 4400123.123456, 12.3456789], [1e-9, -2.5, 3.0]])
    p = write_point_cloud(tmp_path / "g.ply", P, binary=binary)
    assert np.array_equal(read_point_cloud(p).points, P)
    o3d = pytest.importorskip("open3d")
    assert np.array_equal(np.asarray(o3d.io.read_point_cloud(str(p)).points), P)


def test_pcd_write_refuses_float32_rounding(tmp_path):
    with pytest.raises(InvalidParameter, match="float32"):
        write_point_cloud(tmp_path / "g.pcd", [[500123.456789, 4400123.123456, 12.3]])
    assert not any(tmp_path.iterdir())


def test_empty_ply_round_trip(tmp_path):
    for binary in (True, False):
        p = write_point_cloud(tmp_path / f"e{binary}.ply", np.zeros((0, 3)), binary=binary)
        assert read_point_cloud(p).points.shape == (0, 3)


def test_real_leaf_through_ply_and_pcd(reference_leaves, tmp_path):
    leaf = read_reference_leaf(sorted(reference_leaves.glob("soybean/*.txt"))[0])
    for suffix, binary in ((".ply", True), (".ply", False), (".pcd", True)):
        p = write_point_cloud(tmp_path / f"l{binary}{suffix}", leaf.points, leaf.normals, binary=binary)
        back = read_point_cloud(p)
        assert np.allclose(back.points, leaf.points, atol=0 if suffix == ".ply" else 1e-7, rtol=0)
        assert np.allclose(back.normals, leaf.normals, atol=1e-6)


# ----------------------------------------------------------------------------- fsutil


def test_disk_full_is_one_output_error_and_loses_nothing(tmp_path, monkeypatch):
    import errno
    import os

    from leafkit.errors import OutputError
    from leafkit.fsutil import atomic_path, atomic_write

    target = tmp_path / "r.txt"
    target.write_text("old")
    with pytest.raises(OutputError, match=r"r\.txt: No space left on device"):
        with atomic_write(target) as fh:  # the writer fails (a full disk shows at write or close)
            fh.write("new")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OutputError, match=r"r\.txt: No space left on device"):
        with atomic_path(target) as tmp:
            tmp.write_text("new")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["r.txt"]
    monkeypatch.undo()
    with pytest.raises(FileNotFoundError):  # a reading error in the block is not a write error
        with atomic_write(target):
            open(tmp_path / "absent")


def test_symlink_destination_is_written_through(tmp_path):
    from leafkit.fsutil import atomic_write

    real = tmp_path / "shared" / "rig.yaml"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "rig.yaml"
    link.symlink_to(real)
    with atomic_write(link) as fh:
        fh.write("new")
    assert link.is_symlink() and real.read_text() == "new"


def test_long_file_name_that_the_system_allows(tmp_path):
    from leafkit.fsutil import atomic_write

    target = tmp_path / ("x" * 240 + ".json")
    with atomic_write(target) as fh:
        fh.write("{}")
    assert target.read_text() == "{}" and len(list(tmp_path.iterdir())) == 1


def test_new_file_mode_does_not_touch_the_process_umask(tmp_path, monkeypatch):
    # os.umask(0) to read the umask makes, for that moment, other threads' new files world-writable
    import os

    from leafkit.fsutil import atomic_write

    calls = []
    real = os.umask
    monkeypatch.setattr(os, "umask", lambda m: calls.append(m) or real(m))
    with atomic_write(tmp_path / "m.txt") as fh:
        fh.write("1")
    assert 0 not in calls
    assert (tmp_path / "m.txt").stat().st_mode & 0o777 == 0o666 & ~real(real(0o022))


def test_rename_is_made_durable(tmp_path, monkeypatch):
    import os
    import stat

    from leafkit.fsutil import atomic_write

    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: synced.append(stat.S_ISDIR(os.fstat(fd).st_mode)) or real(fd))
    with atomic_write(tmp_path / "d.txt") as fh:
        fh.write("1")
    assert synced == [False, True]  # the file, then its folder (the rename)


def test_a_frame_written_again_without_depth_or_truth_does_not_keep_the_old_ones(tmp_path):
    from leafkit.io import dataset as layout

    rng = np.random.default_rng(0)
    old_rgb = rng.integers(0, 255, (4, 4, 3), dtype=np.uint8)
    layout.write_frame(tmp_path, "train", "f", old_rgb, depth_mm=np.full((4, 4), 500, np.uint16),
                       truth={"synthetic": True, "seed": 1})
    new_rgb = rng.integers(0, 255, (8, 8, 3), dtype=np.uint8)
    layout.write_frame(tmp_path, "train", "f", new_rgb)
    rec = layout.read_frame(tmp_path, "train", "f")
    assert np.array_equal(rec.rgb, new_rgb)
    assert rec.depth_mm is None and rec.truth is None  # not the 4 x 4 depth and the truth of the old frame


def test_binary_bodies_are_read_from_the_file_not_through_python_bytes(tmp_path, monkeypatch):
    # a LiDAR session can be GBs: only the header is read in Python, the body by numpy / plyfile
    import builtins

    pts = np.random.default_rng(4).normal(size=(30000, 3))
    ply = write_point_cloud(tmp_path / "big.ply", pts)
    t = _xyz(n=30000)
    _pcd(tmp_path / "big.pcd", t, "binary")
    real_open, reads = builtins.open, []

    class Spy:
        def __init__(self, fh):
            self.fh = fh

        def read(self, n=-1):
            out = self.fh.read(n)
            reads.append(len(out))
            return out

        def __getattr__(self, name):
            return getattr(self.fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.fh.close()

    def spy_open(file, mode="r", *a, **k):
        fh = real_open(file, mode, *a, **k)
        return Spy(fh) if str(file).startswith(str(tmp_path)) and "b" in mode and "r" in mode else fh

    monkeypatch.setattr(builtins, "open", spy_open)
    assert np.array_equal(read_point_cloud(ply).points, pts)
    assert np.allclose(read_point_cloud(tmp_path / "big.pcd").points, np.column_stack([t["x"], t["y"], t["z"]]))
    assert reads and max(reads) <= 65537  # the header's bytes, never the 720 kB body


def test_binary_label_or_truth_files_are_named_in_one_error(tmp_path):
    from leafkit.io import dataset as layout

    rgb = np.zeros((4, 4, 3), np.uint8)
    paths = layout.write_frame(tmp_path, "train", "f", rgb, truth={"synthetic": True})
    paths["label"].write_bytes(b"\xff\xfe\x00\x89PNG")
    with pytest.raises(FileFormatError, match=r"label file .*f\.txt: not a text file"):
        layout.read_frame(tmp_path, "train", "f")
    paths["label"].write_text("")
    paths["truth"].write_bytes(b"\x89PNG\r\n\x1a\n\xff")
    with pytest.raises(FileFormatError, match=r"truth file .*f\.json is not text"):
        layout.read_frame(tmp_path, "train", "f")


def test_label_and_frame_time_files_that_are_wrong_are_named_in_one_error(tmp_path):
    """A label class of -1 (refused by training too), a label path that is a folder, a label file that
    is not text counted by the summary, and a frames.csv field past the csv module's limit."""
    from leafkit.io import dataset as layout

    neg = tmp_path / "neg.txt"
    neg.write_text("-1 0.5 0.5 0.1 0.1\n")
    with pytest.raises(FileFormatError, match=r"neg\.txt:1: the class must be an index >= 0"):
        layout.read_yolo(neg, (640, 480))
    (tmp_path / "dir.txt").mkdir()
    with pytest.raises(FileFormatError, match=r"dir\.txt is a folder"):
        layout.read_yolo(tmp_path / "dir.txt", (640, 480))
    bom = tmp_path / "bom.txt"
    bom.write_bytes("\ufeff0 0.5 0.5 0.25 0.5\n".encode())  # a Windows tool's byte-order mark
    boxes, classes = layout.read_yolo(bom, (640, 480))
    assert classes.tolist() == [0] and boxes.tolist() == [[240.0, 120.0, 400.0, 360.0]]
    ds = tmp_path / "ds"
    paths = layout.write_frame(ds, "train", "f", np.zeros((8, 8, 3), np.uint8))
    paths["label"].write_bytes(b"\xff0 0.5 0.5 0.1 0.1\n")
    with pytest.raises(FileFormatError, match=r"f\.txt: not a text file"):
        layout.dataset_summary(ds)
    paths["label"].write_text("0 0.5 0.5 0.1 0.1\n0 0.2 0.2 0.1 0.1\n")
    assert layout.dataset_summary(ds)["train"]["boxes"] == 2
    (ds / "frames.csv").write_text("name,t_depth_ns\n" + "a" * 200_000 + ",1\n")
    with pytest.raises(FileFormatError, match=r"frames\.csv: not the CSV of leafkit recording extract"):
        layout.frame_times(ds)


def test_every_label_reader_reads_what_training_reads(tmp_path):
    """read_yolo, read_frame and dataset_summary read labels with training's own parser: a class written
    0.0, rounding a hair outside [0, 1] and an exact duplicate line are read alike by all of them,
    and a label path that is a folder is one FileFormatError for training too."""
    from leafkit.detect.data import YoloDataset, read_labels
    from leafkit.io import dataset as layout

    ds = tmp_path / "ds"
    layout.write_frame(ds, "train", "f", np.zeros((48, 64, 3), np.uint8))
    lab = ds / "labels" / "train" / "f.txt"
    lab.write_text("0.0 0.5 0.5 0.25 0.5\n0 1.000001 -0.000001 0.2 0.2\n0.0 0.5 0.5 0.25 0.5\n")
    cls, norm = read_labels(lab)
    boxes, classes = layout.read_yolo(lab, (64, 48))
    assert classes.tolist() == cls.tolist() == [0, 0]
    np.testing.assert_allclose(boxes[0], [24.0, 12.0, 40.0, 36.0])
    np.testing.assert_allclose(boxes[1], [57.6, 0.0, 64.0, 4.8])  # clipped into the image
    assert layout.read_frame(ds, "train", "f").boxes.shape == (2, 4)
    assert layout.dataset_summary(ds)["train"]["boxes"] == len(YoloDataset(ds, "train", 64).classes(0)) == 2
    lab.unlink()
    lab.mkdir()
    with pytest.raises(FileFormatError, match=r"f\.txt is a folder"):
        read_labels(lab)
