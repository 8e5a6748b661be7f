"""Point-cloud files: PLY and PCD (through open3d), and the reference-leaf text format.

* :func:`read_point_cloud` / :func:`write_point_cloud`: ``.ply`` and ``.pcd``,
  ASCII or binary, with optional normals and colours (open3d.io does the
  parsing; we add the checks open3d leaves out: it returns an empty cloud instead
  of failing on a missing or malformed file).  Coordinates are written as given
  (leafkit uses metres).
* :func:`read_reference_leaf`: the real leaf clouds of ../shared/reference/leaves
  (Ando, Ozasa & Guo 2021, MIT licence).  Comma-separated text, no header,
  millimetres: soybean files have 10 columns ``x, y, z, nx, ny, nz, r, g, b, w``
  (the reconstruction's own unit normals and 0..1 colours; the last value is not
  documented and is returned as ``extra``), sugarbeet files 3 columns ``x, y, z``.
  Points are returned in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter
from leafkit.fsutil import atomic_path

SUFFIXES = (".ply", ".pcd")


@dataclass
class PointCloud:
    """Points (N, 3) float64 with optional normals (N, 3) and colours (N, 3) in 0..1."""

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    extra: np.ndarray | None = None  # further per-point columns (reference leaves)

    def __len__(self) -> int:
        return int(self.points.shape[0])


def _suffix(path: Path) -> str:
    s = path.suffix.lower()
    if s not in SUFFIXES:
        raise InvalidParameter(f"point-cloud file {path}: expected a .ply or .pcd name, got {path.suffix or 'no suffix'!r}")
    return s


def _check_array(name: str, a, n: int | None) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        want = "(N, 3)" if n is None else f"({n}, 3)"
        raise InvalidParameter(f"{name} must be an {want} array, got shape {arr.shape}")
    return arr


def read_point_cloud(path: str | PathLike) -> PointCloud:
    """Read a .ply or .pcd file (ASCII or binary)."""
    import open3d as o3d

    path = Path(path)
    _suffix(path)
    if not path.is_file():
        raise DataNotFound(f"point-cloud file {path} does not exist")
    with open(path, "rb") as fh:  # the header only: the points are open3d's to read
        head = fh.read(_HEADER_BYTES)
    want = b"ply" if path.suffix.lower() == ".ply" else None
    if want is not None and not head.startswith(want):
        raise FileFormatError(f"point-cloud file {path}: expected a PLY header ('ply'), found {head[:16]!r}")
    if want is None and not any(k in head for k in (b"VERSION", b"FIELDS", b"# .PCD")):
        raise FileFormatError(f"point-cloud file {path}: expected a PCD header (VERSION/FIELDS), found {head[:16]!r}")
    _check_declared_size(path, head, path.stat().st_size)
    pc = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(pc.points, dtype=np.float64)
    if pts.shape[0] == 0 and path.stat().st_size > 200:
        raise FileFormatError(f"point-cloud file {path}: no points could be read (malformed or unsupported fields)")
    normals = np.asarray(pc.normals, dtype=np.float64) if pc.has_normals() else None
    colors = np.asarray(pc.colors, dtype=np.float64) if pc.has_colors() else None
    return PointCloud(pts.copy(), None if normals is None else normals.copy(), None if colors is None else colors.copy())


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "float": 4, "int32": 4, "uint32": 4, "float32": 4, "double": 8, "float64": 8}


_HEADER_BYTES = 65536  # a PLY or PCD header is a few hundred bytes


def _check_declared_size(path: Path, data: bytes, file_size: int) -> None:
    """FileFormatError when the header declares no point count, or more points than the file can hold.

    ``data`` is the file's first bytes (its header), ``file_size`` its size in bytes.

    open3d trusts the header: a PCD with no POINTS line allocates millions of garbage points and a
    truncated PLY comes back padded, with only a message on stderr.  Written here because neither
    open3d nor another kept library checks a point-cloud header against the file's size.
    """
    ply = path.suffix.lower() == ".ply"
    end = data.find(b"end_header\n" if ply else b"\nDATA ")
    if end < 0:
        raise FileFormatError(f"point-cloud file {path}: no {'end_header' if ply else 'DATA'} line ends the header")
    if ply:
        body_start = end + len(b"end_header\n")
    else:
        nl = data.find(b"\n", end + 1)
        body_start = file_size if nl < 0 else nl + 1
    header = data[:body_start].decode("latin-1").splitlines()
    n, fmt, point_bytes, in_vertex = None, "ascii", 0, False
    sizes, counts = [], []
    for line in header:
        f = line.split()
        if ply and f[:1] == ["element"]:
            in_vertex = f[1:2] == ["vertex"]
            if in_vertex and len(f) == 3:
                n = f[2]
        elif ply and f[:1] == ["property"] and in_vertex and len(f) == 3:
            point_bytes += _PLY_SIZES.get(f[1], 0)
        elif ply and f[:1] == ["format"] and len(f) >= 2:
            fmt = "ascii" if f[1] == "ascii" else "binary"
        elif not ply and f[:1] == ["POINTS"] and len(f) == 2:
            n = f[1]
        elif not ply and f[:1] == ["DATA"] and len(f) == 2:
            fmt = f[1]
        elif not ply and f[:1] == ["SIZE"]:
            sizes = f[1:]
        elif not ply and f[:1] == ["COUNT"]:
            counts = f[1:]
    if not ply:
        try:
            point_bytes = sum(int(a) * int(b) for a, b in zip(sizes, counts or ["1"] * len(sizes)))
        except ValueError:
            point_bytes = 0
    try:
        n = int(n)
    except (TypeError, ValueError):
        raise FileFormatError(f"point-cloud file {path}: the header declares no point count "
                              f"({'element vertex N' if ply else 'POINTS N'})") from None
    body = file_size - body_start
    need = n * (max(point_bytes, 12) if fmt == "binary" else 6)  # the fields' bytes, or "0 0 0\n" at the least
    if n < 0 or (fmt in ("ascii", "binary") and body < need):
        raise FileFormatError(f"point-cloud file {path}: the header declares {n} points but the file holds "
                              f"{body} bytes of data, too few for them (truncated?)")


def write_point_cloud(path: str | PathLike, points, normals=None, colors=None, binary: bool = True) -> Path:
    """Write points (N, 3) [+ normals (N, 3), colours (N, 3) in 0..1] as .ply or .pcd, atomically."""
    import open3d as o3d

    path = Path(path)
    _suffix(path)
    P = _check_array("points", points, None)
    n = P.shape[0]
    N = _check_array("normals", normals, n)
    C = _check_array("colors", colors, n)
    if C is not None and (not np.isfinite(C).all() or C.min(initial=0) < 0 or C.max(initial=0) > 1):
        raise InvalidParameter("colors must be finite numbers in 0..1")
    if N is not None and not np.isfinite(N).all():
        raise InvalidParameter("normals must be finite numbers")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    if N is not None:
        pc.normals = o3d.utility.Vector3dVector(N)
    if C is not None:
        pc.colors = o3d.utility.Vector3dVector(C)
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pc, write_ascii=not binary):
            raise FileFormatError(f"could not write point-cloud file {path}")
    return path


def read_reference_leaf(path: str | PathLike) -> PointCloud:
    """Read one reference leaf (see the module text): points in metres, normals when the file has them."""
    path = Path(path)
    if not path.is_file():
        raise DataNotFound(f"reference leaf file {path} does not exist")
    try:
        data = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise FileFormatError(f"reference leaf file {path}: expected comma-separated numbers, {exc}") from None
    if data.shape[0] == 0 or data.shape[1] not in (3, 6, 9, 10):
        raise FileFormatError(
            f"reference leaf file {path}: expected 3 (x, y, z) or 10 (x, y, z, nx, ny, nz, r, g, b, w) columns, "
            f"found {data.shape[1] if data.ndim == 2 else 0}"
        )
    pts = data[:, :3] * 1e-3
    normals = colors = extra = None
    if data.shape[1] >= 6:
        normals = data[:, 3:6]
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if data.shape[1] >= 9:
        colors = data[:, 6:9]
    if data.shape[1] == 10:
        extra = data[:, 9:10]
    return PointCloud(pts, normals, colors, extra)


def reference_leaves(species: str | None = None) -> list[Path]:
    """The reference leaf files (sorted), optionally of one species folder ("soybean", "sugarbeet").

    Raises DataNotFound naming the folder when it is absent.
    """
    from leafkit.paths import reference_leaves_dir

    root = reference_leaves_dir()
    if not root.is_dir():
        raise DataNotFound(f"reference leaf folder {root} does not exist (set LEAFKIT_REFERENCE_LEAVES)")
    pattern = f"{species}/*.txt" if species else "*/*.txt"
    return sorted(root.glob(pattern))
