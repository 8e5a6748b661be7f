"""Point-cloud files: PLY and PCD, and the reference-leaf text format.

* :func:`read_point_cloud` / :func:`write_point_cloud`: ``.ply`` and ``.pcd``,
  ASCII or binary, with optional normals and colours; other per-point fields are kept
  in ``extra``.  PLY is read and written with plyfile.  PCD is read here with numpy
  (LZF by python-neo-lzf) and written with open3d: open3d's PCD and PLY readers
  return wrong values silently for many files other tools write (see
  :func:`read_point_cloud`), and pypcd4 needs a POINTS line and parses ascii packed
  colours through float32, which loses the low bits of PCL's integer ``rgb``.
  Coordinates are written as given (leafkit uses metres).
* :func:`read_reference_leaf`: the real leaf clouds of ../shared/reference/leaves
  (Ando, Ozasa & Guo 2021, MIT licence).  Comma-separated text, no header,
  millimetres: soybean files have 10 columns ``x, y, z, nx, ny, nz, r, g, b, w``
  (the reconstruction's own unit normals and 0..1 colours; the last value is not
  documented and is returned as ``extra``), sugarbeet files 3 columns ``x, y, z``.
  Points are returned in metres.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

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
    extra: np.ndarray | None = None  # further per-point columns (N, k): intensity, ring...
    extra_names: tuple[str, ...] = ()  # the names of extra's columns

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
    """Read a .ply or .pcd file (PLY ascii / binary little or big endian, PCD ascii / binary /
    binary_compressed).

    Read with plyfile (PLY) and numpy (PCD), not by open3d, whose readers return wrong values without a word for
    files other tools write (double PCD fields read as zeros, PLY properties in another order than
    x y z read as garbage, float PLY colours divided by 255, PCD ascii ``rgb`` written as an
    integer misread).  Points keep the file's order, organized clouds (WIDTH x HEIGHT) row by row,
    NaN points included.  Normals: ``nx ny nz`` (PLY) or ``normal_x normal_y normal_z``.  Colours
    in 0..1: PLY ``red green blue`` (integers scaled by their type's maximum, floats taken as
    0..1, or as 0..255 when one exceeds 1), PCD ``rgb``/``rgba`` packed in a float or an integer.
    Every other per-point value (intensity, ring, alpha, curvature...; a field of COUNT k gives k
    columns ``name[i]``) is kept in ``extra``, named by ``extra_names``; PCD padding ``_`` is dropped.
    """
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise DataNotFound(f"point-cloud file {path} does not exist")
    try:  # the header only: the data is read by numpy / plyfile from the file (a cloud may be GBs)
        with open(path, "rb") as fh:
            head = fh.read(_HEADER_BYTES + 1)
        size = path.stat().st_size
        return _read_ply(path, head) if suffix == ".ply" else _read_pcd(path, head, size)
    except OSError as exc:
        raise FileFormatError(f"point-cloud file {path} cannot be read: {exc.strerror or exc}") from None


def _read_range(path: Path, offset: int, count: int | None = None) -> bytes:
    """``count`` bytes of ``path`` from ``offset`` (to the end when None)."""
    with open(path, "rb") as fh:
        fh.seek(offset)
        return fh.read() if count is None else fh.read(count)


_HEADER_BYTES = 65536  # a PLY or PCD header is a few hundred bytes

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_PLY_NORMALS = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_PLY_COLORS = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"), ("r", "g", "b"))


def _bad(path: Path, what: str) -> FileFormatError:
    return FileFormatError(f"point-cloud file {path}: {what}")


def _cloud(path: Path, cols: dict[str, np.ndarray], kinds: dict[str, str], normal_names, color_names,
           colors: np.ndarray | None = None) -> PointCloud:
    """A PointCloud from named per-point columns (``kinds``: numpy kind and size of each, e.g. 'u1')."""
    missing = [c for c in "xyz" if c not in cols]
    if missing:
        raise _bad(path, f"no {'/'.join(missing)} values (fields found: {' '.join(cols) or 'none'})")
    used = {"x", "y", "z"}
    pts = np.column_stack([cols[c].astype(np.float64) for c in "xyz"])
    normals = None
    for names in normal_names:
        if all(n in cols for n in names):
            normals = np.column_stack([cols[n].astype(np.float64) for n in names])
            used.update(names)
            break
    if colors is None:
        for names in color_names:
            if all(n in cols for n in names):
                channels = []
                for n in names:  # each channel by its own type: a file may mix uchar red with float green
                    ch, kind = cols[n].astype(np.float64), kinds[n]
                    if kind[0] in "iu":
                        ch = ch / float(np.iinfo(np.dtype(kind)).max)
                    channels.append(ch)
                c = np.column_stack(channels)
                floats = [i for i, n in enumerate(names) if kinds[n][0] not in "iu"]
                if floats and c.size and np.nanmax(c[:, floats]) > 1:  # float colours written on a 0..255 scale
                    c[:, floats] /= 255.0
                colors = c
                used.update(names)
                break
    rest = [n for n in cols if n not in used]
    extra = np.column_stack([cols[n].astype(np.float64) for n in rest]) if rest else None
    return PointCloud(pts, normals, colors, extra, tuple(rest))


def _read_ply(path: Path, head: bytes) -> PointCloud:
    """PLY through plyfile: any format, property order and type, other elements, comments."""
    import plyfile

    if not re.match(rb"ply\r?\n", head):
        raise _bad(path, f"expected a PLY header ('ply'), found {head[:16]!r}")
    source: Any = str(path)  # plyfile maps a binary body from the file
    if b"\r\n" in head.split(b"end_header", 1)[0]:
        # Windows line endings in the header (open3d and CloudCompare read them; plyfile does not)
        top, sep, body = _read_range(path, 0).partition(b"end_header\r\n")
        if sep:
            source = io.BytesIO(top.replace(b"\r\n", b"\n") + b"end_header\n" + body)
    header = head.split(b"end_header", 1)[0]
    size = path.stat().st_size
    for m in re.finditer(rb"^element\s+(\S+)\s+(\d+)\s*$", header, re.M):
        # plyfile allocates every declared row first: a count past the file's own bytes (each row takes
        # at least one, in any format) is a damaged header, not a reason to ask for terabytes
        if int(m.group(2)) > size:
            raise _bad(path, f"the header declares {int(m.group(2))} {m.group(1).decode('latin-1')} rows, more "
                             f"than the file's {size} bytes hold (truncated or damaged?)")
    try:
        ply = plyfile.PlyData.read(source)
    except (plyfile.PlyParseError, plyfile.PlyHeaderParseError, ValueError, EOFError, IndexError) as exc:
        first = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise _bad(path, f"not a readable PLY file ({first}; truncated?)") from None
    if "vertex" not in ply:
        raise _bad(path, "the header declares no 'element vertex N'")
    vertex = ply["vertex"]
    table = vertex.data
    if any(isinstance(p, plyfile.PlyListProperty) for p in vertex.properties):
        raise _bad(path, "list properties in the vertex element are not supported")
    names = [p.name for p in vertex.properties]
    cols = {n: np.asarray(table[n]) for n in names}
    kinds = {n: np.dtype(table.dtype[n]).newbyteorder("=").str[1:] for n in names}
    return _cloud(path, cols, kinds, _PLY_NORMALS, _PLY_COLORS)


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _read_pcd(path: Path, data: bytes, size: int) -> PointCloud:
    """PCD: ``data`` is the file's first bytes (the header), ``size`` its length."""
    head: dict[str, list[str]] = {}
    off = 0
    while "DATA" not in head:
        nl = data.find(b"\n", off)
        if nl < 0 or nl > _HEADER_BYTES:
            if not head.keys() & {"VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "POINTS"}:
                raise _bad(path, f"expected a PCD header (VERSION/FIELDS), found {data[:16]!r}")
            raise _bad(path, "no DATA line ends the header")
        line, off = data[off:nl].decode("latin-1").strip(), nl + 1
        if line and not line.startswith("#"):
            key, *vals = line.split()
            head[key.upper()] = vals
    fields = head.get("FIELDS") or head.get("COLUMNS")
    if not fields:
        raise _bad(path, f"expected a PCD header (VERSION/FIELDS), found {data[:16]!r}")
    sizes, types = head.get("SIZE", []), head.get("TYPE", [])
    counts = head.get("COUNT", ["1"] * len(fields))
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise _bad(path, f"FIELDS, SIZE, TYPE and COUNT must list as many entries ({len(fields)}, {len(sizes)}, "
                         f"{len(types)}, {len(counts)})")
    try:
        width = int(head.get("WIDTH", ["0"])[0])
        height = int(head.get("HEIGHT", ["1"])[0])
        n = int(head["POINTS"][0]) if "POINTS" in head else width * height
        dts = [_PCD_TYPES[(t.upper(), int(s))] for t, s in zip(types, sizes, strict=True)]
        counts = [int(c) for c in counts]
    except (KeyError, ValueError, IndexError):
        raise _bad(path, f"header not understood (SIZE {' '.join(sizes)}; TYPE {' '.join(types)}; COUNT "
                         f"{' '.join(head.get('COUNT', []))}; WIDTH/HEIGHT/POINTS must be whole numbers)") from None
    if "POINTS" not in head and "WIDTH" not in head:
        raise _bad(path, "the header declares no point count (POINTS, or WIDTH and HEIGHT)")
    if n < 0 or width < 0 or height < 0 or min(counts, default=1) < 1:
        raise _bad(path, "POINTS, WIDTH, HEIGHT and COUNT must not be negative (nor COUNT zero)")
    if max(counts, default=1) > 1 << 20:  # numpy's dtype takes a C int; no per-point field holds a million values
        raise _bad(path, f"COUNT {max(counts)} is not the size of a per-point field (damaged header?)")
    keys = [f if f != "_" else f"_{i}" for i, f in enumerate(fields)]  # padding fields may repeat
    if len(set(keys)) != len(keys):
        raise _bad(path, f"FIELDS repeats a name ({' '.join(fields)})")
    dt = np.dtype([(k, "<" + t, (c,)) if c > 1 else (k, "<" + t) for k, t, c in zip(keys, dts, counts, strict=True)])
    mode = (head["DATA"] or [""])[0].lower()
    if mode == "ascii":
        rows = [ln for ln in _read_range(path, off).splitlines() if ln.strip()][:n]
        if len(rows) < n:
            raise _bad(path, f"the header declares {n} points but the file holds {len(rows)} rows (truncated?)")
        try:
            table = (np.loadtxt(io.BytesIO(b"\n".join(rows)), dtype=np.float64, ndmin=2) if n
                     else np.zeros((0, sum(counts))))
        except ValueError as exc:
            raise _bad(path, f"rows are not {sum(counts)} numbers each ({exc})") from None
        if table.shape[1] != sum(counts):
            raise _bad(path, f"rows hold {table.shape[1]} values, the header declares {sum(counts)}")
        # the text's values, not rounded to the declared float32 (except packed colours, kept as bits)
        kinds = ["<f4" if k in ("rgb", "rgba") and t == "f4" else "<f8" for k, t in zip(keys, dts, strict=True)]
        arr = np.zeros(n, [(k, f, (c,)) if c > 1 else (k, f) for k, f, c in zip(keys, kinds, counts, strict=True)])
        at = 0
        for k, t, c in zip(keys, dts, counts, strict=True):
            v = table[:, at:at + c].reshape(n, c) if c > 1 else table[:, at]
            at += c
            if k in ("rgb", "rgba") and t == "f4":  # packed colour: PCL writes its bits as an integer
                v = np.asarray(v, dtype=np.float64)
                whole = np.isfinite(v) & (v == np.round(v)) & (v >= 0) & (v < 2 ** 32)
                bits = np.where(whole, np.where(whole, v, 0).astype(np.uint64).astype(np.uint32),
                                v.astype(np.float32).view(np.uint32))
                arr[k] = bits.view(np.float32)
            else:
                arr[k] = v
    elif mode == "binary":
        if off + n * dt.itemsize > size:
            raise _bad(path, f"the header declares {n} points of {dt.itemsize} bytes but the file holds "
                             f"{size - off} bytes for them (truncated?)")
        arr = np.fromfile(path, dt, n, offset=off) if n else np.zeros(0, dt)
    elif mode == "binary_compressed":
        if off + 8 > size:
            raise _bad(path, "binary_compressed data without its sizes (truncated?)")
        csize, usize = (int(v) for v in np.frombuffer(_read_range(path, off, 8), "<u4", 2))
        if off + 8 + csize > size:
            raise _bad(path, f"binary_compressed data of {csize} bytes, the file holds {size - off - 8} "
                             "(truncated?)")
        if usize != n * dt.itemsize:
            raise _bad(path, f"binary_compressed data unpacks to {usize} bytes, {n} points need {n * dt.itemsize}")
        if usize > 90 * csize + 64:  # LZF packs at most 264 bytes into 3: a corrupt size, not a huge cloud
            raise _bad(path, f"binary_compressed data of {csize} bytes cannot unpack to {usize} (corrupt)")
        raw = _lzf_decompress(_read_range(path, off + 8, csize), usize, path)
        arr = np.zeros(n, dt)
        at = 0
        for k in keys:  # stored field by field: all x, then all y...
            sub = dt[k]
            arr[k] = np.frombuffer(raw, sub, n, at)
            at += n * sub.itemsize
    else:
        raise _bad(path, f"DATA must be ascii, binary or binary_compressed, got {mode!r}")
    cols: dict[str, np.ndarray] = {}
    kinds: dict[str, str] = {}
    colors = None
    for k, f, t, c in zip(keys, fields, dts, counts, strict=True):
        if f == "_":
            continue
        if f in ("rgb", "rgba") and c == 1 and t in ("f4", "u4", "i4") and colors is None:
            a = np.ascontiguousarray(arr[k])
            bits = a.view(np.uint32) if a.dtype == np.float32 else (a.astype(np.int64) & 0xFFFFFFFF).astype(np.uint32)
            colors = np.column_stack([(bits >> s) & 255 for s in (16, 8, 0)]).astype(np.float64) / 255.0
            if f == "rgba":
                cols["alpha"], kinds["alpha"] = ((bits >> 24) & 255).astype(np.float64), "u1"
            continue
        if c == 1:
            cols[f], kinds[f] = arr[k], t
        else:
            for i in range(c):
                cols[f"{f}[{i}]"], kinds[f"{f}[{i}]"] = arr[k][:, i], t
    return _cloud(path, cols, kinds, (("normal_x", "normal_y", "normal_z"),), (), colors)


def _lzf_decompress(src: bytes, size: int, path: Path) -> bytes:
    """LZF (liblzf, as PCL's binary_compressed uses it) -> ``size`` bytes; FileFormatError when corrupt."""
    import lzf  # python-neo-lzf: liblzf's own C code

    try:
        out = lzf.decompress(src, size)
    except (ValueError, TypeError):
        out = None
    if out is None or len(out) != size:
        raise _bad(path, "binary_compressed data is corrupt (LZF stream does not decode to the declared size)")
    return bytes(out)


def write_point_cloud(path: str | PathLike, points, normals=None, colors=None, binary: bool = True) -> Path:
    """Write points (N, 3) [+ normals (N, 3), colours (N, 3) in 0..1] as .ply or .pcd, atomically.

    PLY (written here): coordinates and normals as double, in full precision in ascii too, colours
    as uchar.  PCD (open3d, the PCL convention): float32 fields, so points whose coordinates float32
    cannot hold to 0.1 mm (beyond about 1.6 km from the origin) are refused instead of rounded.
    """
    path = Path(path)
    suffix = _suffix(path)
    P = _check_array("points", points, None)
    n = P.shape[0]
    N = _check_array("normals", normals, n)
    C = _check_array("colors", colors, n)
    if C is not None and (not np.isfinite(C).all() or C.min(initial=0) < 0 or C.max(initial=0) > 1):
        raise InvalidParameter("colors must be finite numbers in 0..1")
    if N is not None and not np.isfinite(N).all():
        raise InvalidParameter("normals must be finite numbers")
    if suffix == ".ply":
        _write_ply(path, P, N, C, binary)
        return path
    finite = P[np.isfinite(P)]
    loss = float(np.abs(finite.astype(np.float32).astype(np.float64) - finite).max(initial=0))
    if loss > 1e-4:
        raise InvalidParameter(f"points reach {np.abs(finite).max():.6g}: a .pcd stores float32, which would move "
                               f"them by up to {loss:.3g}; write a .ply (double) or subtract an origin first")
    if n == 0:
        raise InvalidParameter("a .pcd needs at least one point (open3d writes no empty cloud); write a .ply")
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    if N is not None:
        pc.normals = o3d.utility.Vector3dVector(N)
    if C is not None:
        pc.colors = o3d.utility.Vector3dVector(C)
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pc, write_ascii=not binary):
            raise FileFormatError(f"could not write point-cloud file {path}")
    return path


def _write_ply(path: Path, P: np.ndarray, N: np.ndarray | None, C: np.ndarray | None, binary: bool) -> None:
    """PLY through plyfile: doubles for coordinates and normals (ascii keeps every digit), uchar colours."""
    import plyfile

    from leafkit.fsutil import atomic_write

    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if N is not None:
        fields += [("nx", "<f8"), ("ny", "<f8"), ("nz", "<f8")]
    if C is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    table = np.zeros(P.shape[0], fields)
    for i, c in enumerate("xyz"):
        table[c] = P[:, i]
        if N is not None:
            table["n" + c] = N[:, i]
    if C is not None:
        rgb = np.round(C * 255).astype(np.uint8)
        table["red"], table["green"], table["blue"] = rgb.T
    ply = plyfile.PlyData([plyfile.PlyElement.describe(table, "vertex")], text=not binary, byte_order="<",
                          comments=["written by leafkit"])
    with atomic_write(path, "wb") as fh:
        ply.write(fh)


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
    return PointCloud(pts, normals, colors, extra, ("w",) if extra is not None else ())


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
