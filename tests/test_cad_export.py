"""Export: binary STL + STEP per printable part, the assembly STEP, mesh checks with trimesh."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

pytest.importorskip("cadquery")
trimesh = pytest.importorskip("trimesh")

from leafkit import cad  # noqa: E402
from leafkit.cad import export  # noqa: E402
from leafkit.cli import main  # noqa: E402
from leafkit.errors import InvalidParameter  # noqa: E402


@pytest.fixture(scope="module")
def p():
    return cad.load()


@pytest.fixture(scope="module")
def exported(tmp_path_factory, p):
    out = tmp_path_factory.mktemp("cad_out")
    manifest = export.export(p, out, progress=False)
    return out, manifest


def test_one_stl_and_one_step_per_printable_part_and_the_assembly(exported):
    out, manifest = exported
    names = sorted(f.name for f in out.iterdir())
    assert len([n for n in names if n.endswith(".stl")]) == len(cad.PRINTABLE) == 9
    assert len([n for n in names if n.endswith(".step")]) == 10
    assert "manifest.json" in names
    assert not [n for n in names if ".tmp" in n or n.startswith(".")]  # nothing half-written left
    assert "tray_N20_d21_R88.stl" in names and "punch_d20.step" in names
    assert any(n.startswith("end_effector_N20_d21_R88_") and n.endswith(".step") for n in names)
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk["params_digest"] == manifest["params_digest"]
    assert {f["file"] for f in on_disk["files"]} == set(names) - {"manifest.json"}


@pytest.mark.parametrize("name", cad.PRINTABLE)
def test_stl_is_binary_closed_manifold_and_outward(exported, p, name):
    out, _ = exported
    path = out / f"{export.file_stem(name, p)}.stl"
    raw = path.read_bytes()
    (count,) = struct.unpack("<I", raw[80:84])
    assert len(raw) == 84 + 50 * count  # binary STL layout
    mesh = trimesh.load(path, file_type="stl", force="mesh")
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0  # normals point outwards
    assert mesh.body_count == 1
    assert mesh.volume == pytest.approx(cad.solid(name, p).Volume(), rel=5e-3)
    assert mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-6)  # on the bed


def test_stl_chord_error_within_tolerance(exported, p):
    # every edge along the tray's rim stays within 0.05 mm of the true circle
    out, _ = exported
    mesh = trimesh.load(out / f"{export.file_stem('tray', p)}.stl", file_type="stl", force="mesh")
    v = mesh.vertices
    R = p.tray_radius
    e = mesh.edges_unique
    r = np.hypot(v[:, 0], v[:, 1])
    on_rim = (np.abs(r[e[:, 0]] - R) < 1e-3) & (np.abs(r[e[:, 1]] - R) < 1e-3)
    mid = v[e[on_rim]].mean(axis=1)
    sag = R - np.hypot(mid[:, 0], mid[:, 1])
    assert on_rim.sum() > 100
    assert sag.max() <= 0.05 + 1e-6
    assert sag.max() > 0.01  # and the tolerance is not wasted on needless triangles


def test_tray_topology_counts_the_pockets(exported, p):
    # genus of the tray = drain holes + keyed hole, so Euler number 2 - 2 (N + 1)
    out, _ = exported
    mesh = trimesh.load(out / f"{export.file_stem('tray', p)}.stl", file_type="stl", force="mesh")
    assert mesh.euler_number == 2 - 2 * (p.tray.holes + 1)


def test_print_orientation(exported, p):
    out, _ = exported
    bracket = trimesh.load(out / f"{export.file_stem('bracket', p)}.stl", file_type="stl", force="mesh")
    assert bracket.extents[2] == pytest.approx(p.die_length, abs=1e-3)  # lies on its side
    lid = trimesh.load(out / f"{export.file_stem('lid', p)}.stl", file_type="stl", force="mesh")
    # flipped: its flat top is on the bed, so the bed layer is a full disc
    bed = lid.vertices[np.abs(lid.vertices[:, 2]) < 1e-6]
    assert np.ptp(bed[:, 1]) == pytest.approx(2 * p.bottom_outer_radius, abs=0.1)


def test_step_round_trip(exported, p):
    import cadquery as cq

    out, _ = exported
    tray = cq.importers.importStep(str(out / f"{export.file_stem('tray', p)}.step")).val()
    assert tray.Volume() == pytest.approx(cad.solid("tray", p).Volume(), rel=1e-6)
    assy_file = next(out.glob("end_effector_*.step"))
    assy = cq.importers.importStep(str(assy_file))
    total = sum(s.Volume() for s in assy.solids().vals())
    assert total == pytest.approx(sum(cad.solid(n, p).Volume() for n in cad.BUILDERS), rel=1e-4)


def test_cli_export_with_changed_parameters(tmp_path, capsys):
    out = tmp_path / "out16"
    rc = main(["cad", "export", "--set", "tray.holes=16", "--set", "tray.radius=auto", "--parts", "tray,lid",
               "--format", "stl", "--no-assembly", "--out", str(out), "--json"])
    assert rc == 0
    cap = capsys.readouterr()
    manifest = json.loads(cap.out)
    # 16 holes are 12.5 steps of 1.8 deg each: exported as asked, with a warning naming counts that index
    assert "warning: holes=16 needs 12.500 steps" in cap.err and "8, 10, 20" in cap.err
    q = cad.load(overrides=["tray.holes=16", "tray.radius=auto"])
    files = sorted(f["file"] for f in manifest["files"])
    assert files == sorted([f"lid_R{export._num(q.bottom_outer_radius)}_hole21_at{export._num(q.pitch_radius)}.stl",
                            f"tray_N16_d21_R{export._num(q.tray_radius)}.stl"])
    tray = trimesh.load(out / files[1], file_type="stl", force="mesh")
    assert tray.is_watertight and tray.euler_number == 2 - 2 * 17
    assert tray.extents[0] == pytest.approx(2 * q.tray_radius, abs=0.01)
    assert manifest["params"]["tray"]["holes"] == 16
    assert main(["cad", "export", "--parts", "tray", "--format", "stl", "--out", str(tmp_path / "out20")]) == 0
    assert "warning" not in capsys.readouterr().err  # the default 20 holes: 10 steps each


def test_bad_export_options(tmp_path, capsys):
    assert main(["cad", "export", "--format", "obj", "--out", str(tmp_path)]) == 2
    assert "--format" in capsys.readouterr().err
    assert main(["cad", "export", "--tolerance", "0.2", "--out", str(tmp_path), "--parts", "die"]) == 2
    assert "0.05" in capsys.readouterr().err
    assert main(["cad", "export", "--parts", "solenoid", "--out", str(tmp_path)]) == 2
    assert "--parts" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.stl"))


def test_a_broken_mesh_is_refused_and_not_written(tmp_path, p):
    import cadquery as cq

    # two touching cubes sharing one edge: not a manifold mesh
    a = cq.Solid.makeBox(1, 1, 1)
    b = cq.Solid.makeBox(1, 1, 1, pnt=cq.Vector(1, 1, 0))
    target = tmp_path / "bad.stl"
    with pytest.raises(InvalidParameter, match="bad.stl: mesh check failed"):
        export.write_stl(cq.Compound.makeCompound([a, b]), target)
    assert not list(tmp_path.iterdir())


def test_file_names_encode_parameters(p):
    assert export.file_stem("tray", p) == "tray_N20_d21_R88"
    assert export.file_stem("die", p) == f"die_d{export._num(p.die_hole_diameter)}" == "die_d20p3"
    q = p.with_overrides({"tray.radius": 92.25})
    assert export.file_stem("tray", q) == "tray_N20_d21_R92p25"
    assert export.file_stem("assembly", q) != export.file_stem("assembly", p)
    assert not math.isnan(float(export._num(1.5).replace("p", ".")))


def test_a_folder_of_ones_own_is_refused_before_anything_is_written(tmp_path, p, exported, capsys):
    import shutil

    again = tmp_path / "again"
    shutil.copytree(exported[0], again)
    (again / ".tray_N20_d21_R88.gg95lzg5.tmp.stl").write_bytes(b"half a mesh")  # a killed export's
    m = export.export(p, again, "stl", "punch", assembly=False, progress=False)  # an earlier export: replaced
    # the same parameters: the part written again, and the earlier export's other files kept in the manifest
    assert m["files"][0]["file"] == "punch_d20.stl" and "removed" not in m
    assert sorted(f["file"] for f in m["files"]) == sorted(f["file"] for f in exported[1]["files"])
    assert json.loads((again / "manifest.json").read_text())["files"] == m["files"]
    assert sorted(q.name for q in again.iterdir()) == sorted([f["file"] for f in m["files"]] + ["manifest.json"])

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes")
    (mine / "manifest.json").write_text('{"my": "manifest"}')
    assert main(["cad", "export", "--parts", "punch", "--format", "stl", "--no-assembly", "--out", str(mine)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "notes.txt" in err[0] and "refusing to overwrite" in err[0]
    assert sorted(q.name for q in mine.iterdir()) == ["manifest.json", "notes.txt"]
    (mine / "notes.txt").unlink()  # a manifest.json alone, but not an export's
    with pytest.raises(InvalidParameter, match="not a leafkit CAD manifest"):
        export.export(p, mine, "stl", "punch", assembly=False, progress=False)
    assert (mine / "manifest.json").read_text() == '{"my": "manifest"}'


def test_a_full_disk_is_named_and_leaves_no_folder(tmp_path, p, monkeypatch):
    import errno
    import tempfile

    import cadquery as cq

    from leafkit.errors import OutputError

    monkeypatch.setattr(cq.Shape, "exportStl", lambda self, *a, **k: False)  # what OpenCASCADE says on a full disk
    with monkeypatch.context() as m:
        def full(*a, **k):
            raise OSError(errno.ENOSPC, "No space left on device")

        m.setattr(tempfile, "TemporaryFile", full)
        with pytest.raises(OutputError, match=r"punch_d20\.stl: No space left on device"):
            export.export(p, tmp_path / "new", "stl", "punch", assembly=False, progress=False)
    assert not (tmp_path / "new").exists()
    # with room on the disk, a False from the mesher is the mesher's
    with pytest.raises(InvalidParameter, match="OpenCASCADE could not mesh the part"):
        export.export(p, tmp_path / "new", "stl", "punch", assembly=False, progress=False)
    assert not (tmp_path / "new").exists()


def test_an_export_of_other_parameters_replaces_the_earlier_set(tmp_path, p, exported, capsys):
    import shutil

    again = tmp_path / "again"
    shutil.copytree(exported[0], again)
    (again / "tray_mine.stl").write_bytes(b"solid mine")  # the user's own file, not in a manifest: kept
    assert main(["cad", "export", "--set", "sample.diameter=15", "--set", "tray.holes=25", "--set", "tray.radius=auto",
                 "--parts", "punch", "--format", "stl", "--no-assembly", "--out", str(again)]) == 0
    out = capsys.readouterr().out
    earlier = sorted(f["file"] for f in exported[1]["files"])
    assert f"removed {len(earlier)} file(s) of an earlier export of other parameters" in out
    m = json.loads((again / "manifest.json").read_text())
    assert [f["file"] for f in m["files"]] == ["punch_d15.stl"] and "removed" not in m
    assert sorted(q.name for q in again.iterdir()) == ["manifest.json", "punch_d15.stl", "tray_mine.stl"]


def test_a_tray_past_the_firmware_limit_is_said(tmp_path, capsys):
    rep = cad.checks.check(cad.load(overrides=["tray.holes=40", "tray.radius=auto"]), interference=False)
    assert rep["indexing"]["ok"] is False and "at most 32" in rep["indexing"]["note"] and rep["ok"] is False
    assert main(["cad", "export", "--set", "tray.holes=40", "--set", "tray.radius=auto", "--parts", "punch",
                 "--format", "stl", "--no-assembly", "--out", str(tmp_path / "t40")]) == 0
    assert "40 holes: the firmware and the sample log drive at most 32" in capsys.readouterr().err


def test_requirement_b_is_the_designs_own_sample_diameter():
    b20 = cad.checks.check(cad.load(), interference=False)["requirements"]["b"]
    assert b20["ok"] and b20["limit"] == "== 20 mm"
    b15 = cad.checks.check(cad.load(overrides=["sample.diameter=15"]), interference=False)["requirements"]["b"]
    assert b15["ok"] and b15["figure"] == pytest.approx(15.0) and "the thesis asks 20 mm" in b15["limit"]
