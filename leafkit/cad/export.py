"""Printable files: one binary STL and one STEP per printable part, a STEP of the assembly, a manifest.

* Each part is turned to its printing orientation (:data:`PRINT_ROTATION`), centred
  on the bed and put on z = 0.
* STL chord tolerance (OpenCASCADE's absolute linear deflection) defaults to
  0.05 mm, angular deflection 0.1 rad.
* Every STL is checked before it replaces an existing file: closed (watertight),
  consistently wound, positive volume within 1 % of the CAD solid's, one body.
  A mesh that fails raises and leaves nothing behind (files go through
  :func:`leafkit.fsutil.atomic_path`).
* File names carry the key parameters: ``tray_N20_d21_R88.stl``,
  ``punch_d20.step``, ``end_effector_N20_d21_R88_<digest>.step``; the manifest
  (``manifest.json``) records every parameter, file, size and checksum.
"""

from __future__ import annotations

import hashlib
import os
import re
import time
from pathlib import Path
from typing import Any, Iterable

from leafkit.cad.params import EndEffector
from leafkit.cad.parts import PRINTABLE, bbox, solid
from leafkit.errors import InvalidParameter

DEFAULT_TOLERANCE_MM = 0.05
DEFAULT_ANGULAR_TOLERANCE = 0.1
FORMATS = ("stl", "step")

# (axis, degrees) that turns each part from its assembly orientation to its printing orientation.
PRINT_ROTATION: dict[str, tuple[tuple[float, float, float], float]] = {
    "lid": ((1, 0, 0), 180.0),  # flat top on the bed; the knuckle stays above
    "punch": ((1, 0, 0), 180.0),  # stem on the bed, cutting ring printed last; the shoulder round the stem overhangs
    "bracket": ((0, 1, 0), 90.0),  # on its side: the bridge profile on the bed, no overhangs
}


def _num(v: float) -> str:
    """21.0 -> '21', 20.3 -> '20p3' (no dots in file names)."""
    return f"{v:.2f}".rstrip("0").rstrip(".").replace(".", "p")


def file_stem(name: str, p: EndEffector) -> str:
    """File name (no suffix) of a part, encoding the parameters that distinguish it."""
    tray_key = f"N{p.tray.holes}_d{_num(p.hole_diameter)}_R{_num(p.tray_radius)}"
    keys = {
        "tray": tray_key,
        "shaft": f"trilobe{p.shaft.lobes}_r{_num(p.shaft.mean_radius)}_a{_num(p.shaft.lobe_amplitude)}_L{_num(p.shaft_length)}",
        "bottom_tray": f"R{_num(p.bottom_outer_radius)}_h{_num(p.z['lid_bottom'] + p.bottom_tray.floor)}",
        "lid": f"R{_num(p.bottom_outer_radius)}_hole{_num(p.hole_diameter)}_at{_num(p.pitch_radius)}",
        "die": f"d{_num(p.die_hole_diameter)}",
        "punch": f"d{_num(p.punch_diameter)}",
        "collar": f"bore{_num(p.solenoid.plunger_diameter + p.collar.bore_clearance)}",
        "bracket": f"h{_num(p.bracket_height)}_bushing{_num(p.solenoid.bushing_diameter)}",
        "stepper_mount": f"nema17_t{_num(p.stepper_mount.thickness)}",
        "assembly": f"{tray_key}_{p.digest()}",
    }
    prefix = "end_effector" if name == "assembly" else name
    return f"{prefix}_{keys[name]}"


def print_oriented(name: str, p: EndEffector):
    """The part's solid in printing orientation: rotated, centred in x/y, lowest point at z = 0."""
    import cadquery as cq

    s = solid(name, p)
    if name in PRINT_ROTATION:
        axis, deg = PRINT_ROTATION[name]
        s = s.rotate(cq.Vector(0, 0, 0), cq.Vector(*axis), deg)
    bb = bbox(s)
    return s.translate(cq.Vector(-(bb.xmin + bb.xmax) / 2, -(bb.ymin + bb.ymax) / 2, -bb.zmin))


def mesh_report(path: str | Path) -> dict[str, Any]:
    """Load an STL with trimesh and report closed / manifold / orientation / volume."""
    import trimesh

    mesh = trimesh.load(str(path), file_type="stl", force="mesh")
    bodies = mesh.body_count
    return {
        "triangles": int(len(mesh.faces)),
        "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "volume_mm3": float(mesh.volume),
        "bodies": int(bodies),
        "euler_number": int(mesh.euler_number),
    }


def write_stl(shape, path: str | Path, tolerance: float = DEFAULT_TOLERANCE_MM,
              angular_tolerance: float = DEFAULT_ANGULAR_TOLERANCE) -> dict[str, Any]:
    """Write ``shape`` as a binary STL, atomically, after checking the mesh; returns the mesh report."""
    from leafkit.fsutil import atomic_path

    if not 0 < tolerance <= 0.05:
        raise InvalidParameter(f"STL chord tolerance must be in (0, 0.05] mm for printing, got {tolerance!r}")
    path = Path(path)
    with atomic_path(path) as tmp:
        ok = shape.exportStl(str(tmp), tolerance=tolerance, angularTolerance=angular_tolerance, ascii=False, relative=False)
        if not ok:
            _check_writable(path.parent, path.name)  # OpenCASCADE says False for a full disk too
            raise InvalidParameter(f"{path.name}: OpenCASCADE could not mesh the part")
        rep = mesh_report(tmp)
        cad_vol = float(shape.Volume())
        rep["cad_volume_mm3"] = cad_vol
        problems = []
        if not rep["watertight"]:
            problems.append("not closed")
        if not rep["winding_consistent"]:
            problems.append("inconsistent winding")
        if rep["volume_mm3"] <= 0:
            problems.append(f"volume {rep['volume_mm3']:.1f} mm^3 (inside out)")
        elif abs(rep["volume_mm3"] - cad_vol) > 0.01 * cad_vol:
            problems.append(f"mesh volume {rep['volume_mm3']:.1f} vs solid {cad_vol:.1f} mm^3")
        if rep["bodies"] != 1:
            problems.append(f"{rep['bodies']} separate bodies")
        if problems:
            raise InvalidParameter(f"{path.name}: mesh check failed ({', '.join(problems)}); file not written")
        _readable(tmp)
    return rep


def write_step(shape_or_assy, path: str | Path) -> None:
    """Write a Shape or an Assembly as STEP, atomically."""
    import cadquery as cq

    from leafkit.fsutil import atomic_path

    with atomic_path(path) as tmp:
        if isinstance(shape_or_assy, cq.Assembly):
            shape_or_assy.export(str(tmp), exportType="STEP")
        else:
            cq.exporters.export(shape_or_assy, str(tmp), exportType="STEP")
        _readable(tmp)


def _check_writable(folder: Path, name: str, probe_bytes: int = 1 << 20) -> None:
    """OutputError when ``folder`` cannot take ``probe_bytes`` more (a full or read-only disk): what
    an exporter that only returns False leaves unsaid."""
    import tempfile

    from leafkit.errors import OutputError

    try:
        with tempfile.TemporaryFile(dir=folder) as fh:
            fh.write(b"\0" * probe_bytes)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise OutputError(f"cannot write {folder / name}: {exc.strerror or exc}") from None


def _readable(tmp: Path) -> None:
    """Give a finished file the usual rw-r--r-- (less the umask); temporary files start as 0600."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def parse_formats(formats: str | Iterable[str]) -> tuple[str, ...]:
    items = [f.strip().lower() for f in (formats.split(",") if isinstance(formats, str) else formats) if f.strip()]
    bad = [f for f in items if f not in FORMATS]
    if bad or not items:
        raise InvalidParameter(f"--format must be a comma-separated subset of {','.join(FORMATS)}, got {formats!r}")
    return tuple(dict.fromkeys(items))


def parse_parts(parts: str | Iterable[str] | None) -> tuple[str, ...]:
    if parts is None:
        return PRINTABLE
    items = [x.strip() for x in (parts.split(",") if isinstance(parts, str) else parts) if x.strip()]
    bad = [x for x in items if x not in PRINTABLE]
    if bad or not items:
        raise InvalidParameter(f"--parts must be a comma-separated subset of {','.join(PRINTABLE)}, got {parts!r}")
    return tuple(dict.fromkeys(items))


def _ours(entry: Path) -> bool:
    """An entry an export writes: ``manifest.json`` or a part's STL/STEP (by its name's part prefix),
    or the temporary file of one that a killed export left (:func:`_stale_temp`)."""
    if entry.name == "manifest.json" or _stale_temp(entry):
        return True
    prefixes = (*PRINTABLE, "end_effector")
    return entry.is_file() and entry.suffix in (".stl", ".step") and entry.stem.startswith(prefixes)


#: a temporary file of :func:`leafkit.fsutil.atomic_path` for a part or the manifest
_STALE_TEMP = re.compile(r"\.(?:" + "|".join(re.escape(x) for x in (*PRINTABLE, "end_effector", "manifest"))
                         + r")[^/]*\.[A-Za-z0-9_]{8}\.tmp\.(?:stl|step|json)")


def _stale_temp(entry: Path) -> bool:
    """A temporary file of a part or the manifest (``.tray_N20_d21_R88.gg95lzg5.tmp.stl``): what an
    export killed mid-write leaves behind."""
    return entry.is_file() and _STALE_TEMP.fullmatch(entry.name) is not None


def _earlier_manifest(out: Path) -> dict | None:
    import json

    try:
        have = json.loads((out / "manifest.json").read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return have if isinstance(have, dict) and isinstance(have.get("files"), list) else None


def _check_foreign(out: Path) -> None:
    """InvalidParameter when ``out`` holds files an export did not write, or a manifest.json of something else.

    An export replaces ``manifest.json`` and same-named part files; in a folder of one's own that
    would overwrite them, so such a folder is refused before anything is written."""
    from leafkit.fsutil import user_entries

    entries = user_entries(out)
    if not entries:
        return
    foreign = [e.name for e in entries if not _ours(e)]
    if not foreign and (out / "manifest.json").is_file():
        have = _earlier_manifest(out)
        if have is None or "params_digest" not in have:
            foreign = ["manifest.json (not a leafkit CAD manifest)"]
    if foreign:
        raise InvalidParameter(
            f"CAD output folder {out} holds files a CAD export did not write ({', '.join(foreign[:3])}"
            f"{', ...' if len(foreign) > 3 else ''}); name an empty folder or an earlier export's (refusing to overwrite them)"
        )


def export(
    p: EndEffector,
    out_dir: str | Path,
    formats: str | Iterable[str] = FORMATS,
    parts: str | Iterable[str] | None = None,
    *,
    assembly: bool = True,
    tolerance: float = DEFAULT_TOLERANCE_MM,
    angular_tolerance: float = DEFAULT_ANGULAR_TOLERANCE,
    progress: bool = True,
) -> dict[str, Any]:
    """Write the printable parts (and the assembly STEP) under ``out_dir``; returns the manifest.

    The manifest is also written as ``out_dir/manifest.json`` (it replaces an earlier one).  A
    folder holding files an export did not write is refused before anything is written.
    """
    fmts = parse_formats(formats)
    names = parse_parts(parts)
    if not 0 < tolerance <= 0.05:
        raise InvalidParameter(f"STL chord tolerance must be in (0, 0.05] mm for printing, got {tolerance!r}")
    from leafkit.fsutil import make_dir

    _check_foreign(Path(out_dir))
    created = not Path(out_dir).exists()
    out = make_dir(out_dir, "CAD output folder")  # a file in the way is one line, not FileExistsError
    earlier = _earlier_manifest(out)
    try:
        manifest = _export(p, out, fmts, names, assembly, tolerance, angular_tolerance, progress, earlier)
    except BaseException:
        if created and not any(out.iterdir()):  # a failed export into a new folder leaves none
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    for entry in out.iterdir():  # what an earlier, killed export left half-written
        if _stale_temp(entry):
            entry.unlink(missing_ok=True)
    return manifest


def _export(p, out, fmts, names, assembly, tolerance, angular_tolerance, progress, earlier=None) -> dict[str, Any]:
    from leafkit.cad.assembly import assembly as build_assembly
    from leafkit.fsutil import write_json
    from leafkit.progress import tqdm

    t0 = time.perf_counter()
    files = []
    jobs = [(n, f) for n in names for f in fmts]
    with_assy = assembly and "step" in fmts
    bar = tqdm(total=len(jobs) + int(with_assy), desc="cad export", unit="file", disable=not progress)
    for name, fmt in jobs:
        shape = print_oriented(name, p)
        path = out / f"{file_stem(name, p)}.{fmt}"
        entry: dict[str, Any] = {"part": name, "format": fmt, "file": path.name}
        if fmt == "stl":
            entry["mesh"] = write_stl(shape, path, tolerance, angular_tolerance)
        else:
            write_step(shape, path)
        entry["bytes"] = path.stat().st_size
        entry["sha256"] = _sha256(path)
        files.append(entry)
        bar.update(1)
    if with_assy:
        path = out / f"{file_stem('assembly', p)}.step"
        write_step(build_assembly(p), path)
        files.append({"part": "assembly", "format": "step", "file": path.name, "bytes": path.stat().st_size, "sha256": _sha256(path)})
        bar.update(1)
    bar.close()
    # An earlier export into this folder: its other files join the manifest when they are of the same
    # parameters (exporting one part again keeps the set whole); of other parameters they are removed
    # (unchanged since then, by checksum), so the folder never mixes two designs.
    removed = []
    if earlier is not None:
        written = {f["file"] for f in files}
        same = earlier.get("params_digest") == p.digest() and earlier.get("stl_tolerance_mm") == tolerance
        for f in earlier["files"]:
            name = f.get("file") if isinstance(f, dict) else None
            if not isinstance(name, str) or name in written or Path(name).name != name:
                continue
            path = out / name
            if not path.is_file() or f.get("sha256") != _sha256(path):
                continue  # changed or gone since: not ours to list or remove
            if same:
                files.append(f)
                written.add(name)
            else:
                path.unlink()
                removed.append(name)
    manifest = {
        "units": "mm",
        "params_digest": p.digest(),
        "params": p.to_dict(),
        "stl_tolerance_mm": tolerance,
        "stl_angular_tolerance_rad": angular_tolerance,
        "print_rotation": {k: {"axis": v[0], "degrees": v[1]} for k, v in PRINT_ROTATION.items()},
        "files": files,
        "seconds": time.perf_counter() - t0,
    }
    write_json(out / "manifest.json", manifest)
    if removed:
        manifest = {**manifest, "removed": removed}  # said by the CLI; not a file of this export
    return manifest
