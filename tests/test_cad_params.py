"""End-effector parameters: YAML, overrides, derived geometry, refusals.  No CadQuery builds here."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from leafkit.cad import params as P
from leafkit.cad.params import EndEffector
from leafkit.cli import main
from leafkit.errors import InvalidParameter


def test_yaml_file_holds_the_defaults():
    assert P.load() == EndEffector()
    raw = yaml.safe_load(P.default_path().read_text())
    assert set(raw) - {"units"} == set(P.SECTIONS)


def test_thesis_geometry_by_default():
    p = EndEffector().validate()
    assert p.sample.diameter == 20.0  # requirement b
    assert p.tray.holes == 20  # requirement c
    assert p.hole_diameter == 21.0  # "a 20x 21mm circular sample tray"
    assert p.index_angle_deg == pytest.approx(18.0)  # "can rotate at 18 deg"
    assert p.stepper.face == 42.3 and p.stepper.hole_spacing == 31.0 and p.stepper.shaft_diameter == 5.0


def test_smallest_radius_for_the_thesis_tray_by_hand():
    # 20 pockets of 21 mm, 2 mm walls: neighbours 23 mm apart on a pitch circle r = 23 / (2 sin 9 deg)
    p = EndEffector()
    pitch = 23.0 / (2 * math.sin(math.radians(9)))
    assert p.smallest_tray_radius() == pytest.approx(pitch + 10.5 + 2.5, abs=1e-9)
    assert p.smallest_tray_radius() == pytest.approx(86.513, abs=1e-3)
    assert p.smallest_tray_radius() < 100.0  # the thesis's radius is not forced by the holes


@settings(max_examples=40, deadline=None)
@given(holes=st.integers(3, 40), diameter=st.floats(8.0, 30.0), wall=st.floats(1.0, 4.0))
def test_smallest_radius_is_the_feasibility_edge(holes, diameter, wall):
    base = EndEffector().with_overrides(
        {"tray.holes": holes, "sample.diameter": diameter, "tray.min_wall": wall, "tray.rim": max(2.5, wall)},
        validate=False,
    )
    r = base.smallest_tray_radius()

    def fits(radius):
        q = base.with_overrides({"tray.radius": radius}, validate=False)
        return q.hole_gap >= wall - 1e-9 and q.hub_wall >= wall - 1e-9

    assert fits(r + 1e-6)
    assert not fits(r - 1e-3)
    # at the edge the geometry agrees: neighbours on the pitch circle are exactly d + wall apart
    q = base.with_overrides({"tray.radius": r}, validate=False)
    if q.hole_gap <= q.hub_wall:
        (x0, y0), (x1, y1) = q.hole_centres()[:2]
        assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(q.hole_diameter + wall, abs=1e-6)


def test_auto_radius_rounds_up_and_regenerates_a_consistent_set():
    p = P.load(overrides=["tray.holes=24", "tray.radius=auto"])
    assert p.tray_radius >= p.smallest_tray_radius()
    assert p.tray_radius - p.smallest_tray_radius() < 0.5
    assert p.hole_gap >= p.tray.min_wall
    assert len(p.hole_centres()) == 24
    # the punch station stays on pocket 0 and the lid grows with the tray
    assert p.hole_centres()[0] == pytest.approx((p.pitch_radius, 0.0))
    assert p.bottom_outer_radius == pytest.approx(p.tray_radius + 3.5)
    small = P.load(overrides=["sample.diameter=15", "tray.holes=16", "tray.radius=auto"])
    assert small.hole_diameter == 16.0 and small.punch_diameter == 15.0
    assert small.die_hole_diameter == pytest.approx(15.3)


def test_overlapping_holes_refused_with_the_shortfall():
    with pytest.raises(InvalidParameter) as exc:
        P.load(overrides=["tray.holes=24"])
    msg = str(exc.value)
    p = EndEffector().with_overrides({"tray.holes": 24}, validate=False)
    assert "tray.holes" in msg and "overlap" in msg
    assert f"short by {2.0 - p.hole_gap:.2f} mm" in msg
    assert f">= {p.smallest_tray_radius():.2f} mm" in msg


def test_tray_too_small_refused():
    with pytest.raises(InvalidParameter, match=r"tray\.radius 12 mm is too small .*short by 74\.51 mm"):
        P.load(overrides=["tray.radius=12"])
    # few pockets: the limit is the hub around the shaft, not the neighbours
    with pytest.raises(InvalidParameter, match=r"tray\.radius 30 mm is too small for its pockets around the shaft"):
        P.load(overrides=["tray.holes=3", "tray.radius=30"])


@pytest.mark.parametrize(
    ("override", "pattern"),
    [
        ("solenoid.stroke=8", r"solenoid\.stroke 8 mm.*short by 4\.50 mm"),
        ("stepper.shaft_length=30", r"stepper\.shaft_length 30 mm.*short by"),
        ("solenoid.plunger_extension=5", r"solenoid\.plunger_extension 5 mm.*short by 7\.00 mm"),
        ("shaft.mean_radius=4", r"shaft\.mean_radius 4 mm"),
        ("die.margin=10", r"die screws reach.*over by"),
        ("lid.pilot_depth=4", r"lid\.pilot_depth"),
        ("tray.rim=1", r"tray\.rim 1 mm is thinner than tray\.min_wall"),
        # each of these used to build a silently wrong part or end in an OpenCASCADE traceback
        ("collar.length=1", r"collar\.length 1 mm is too short.*needs >= 9\.00 mm.*short by 8\.00 mm"),
        ("collar.length=0.8", r"collar\.length 0\.8 mm is too short"),
        ("punch.length=5", r"punch\.length 5 mm: at the end of its 12\.7 mm stroke the collar.*short by 3\.70 mm"),
        ("punch.relief_depth=20", r"punch\.relief_depth 20 mm must be < punch\.length 18 mm"),
        ("punch.land=9.5", r"punch\.land 9\.5 mm is too wide for a 20 mm punch with a relief"),
        ("shaft.fit_clearance=1.2", r"shaft\.index_rib 2 mm stands -0\.20 mm proud"),
        ("shaft.index_rib=7", r"shaft\.index_rib 7 mm must be < shaft\.mean_radius 7 mm"),
        ("hinge.knuckle_width=30", r"hinge\.knuckle_width 30 mm: the three knuckles span 90\.8 mm"),
        # 25 - 12.5 mm of travel = 12.5 mm into a 12 - 1.2 = 10.8 mm pocket
        ("solenoid.stroke=25", r"solenoid\.stroke 25 mm drives the punch 12\.50 mm into the pocket, which is only 10\.80 mm deep"),
    ],
)
def test_unbuildable_sets_refused(override, pattern):
    with pytest.raises(InvalidParameter, match=pattern):
        P.load(overrides=[override])


@pytest.mark.parametrize(
    ("override", "pattern"),
    [
        ("tray.holes=abc", r"tray\.holes must be a whole number, got 'abc'"),
        ("tray.holes=20.5", r"tray\.holes must be a whole number"),
        ("tray.thickness=-1", r"tray\.thickness must be > 0"),
        ("material.infill=1.5", r"material\.infill must be <= 1"),
        ("tray.radius=big", r"tray\.radius must be a number of mm or 'auto'"),
        ("tray.bogus=1", r"unknown parameter tray\.bogus; tray has: holes"),
        ("nosuch.x=1", r"unknown parameter section 'nosuch'"),
        ("holes=3", r"section\.field=value"),
        ("tray.holes=1" + "0" * 400, r"tray\.holes is far out of range, got a number of 401 digits"),
        ("tray.holes=.nan", r"tray\.holes must be finite"),
        ("tray.holes=" + "[" * 3000 + "]" * 3000, r"tray\.holes must be a whole number"),
    ],
)
def test_bad_overrides_name_the_input(override, pattern):
    with pytest.raises(InvalidParameter, match=pattern):
        P.load(overrides=[override])


def test_save_load_round_trip_and_digest(tmp_path):
    p = P.load(overrides=["tray.holes=16", "tray.radius=auto", "material.infill=0.5"])
    path = P.save(p, tmp_path / "ee.yaml")
    assert P.load(path) == p
    assert p.digest() != EndEffector().digest()
    assert P.load(path).digest() == p.digest()


def test_bad_file(tmp_path):
    from leafkit.errors import DataNotFound, FileFormatError

    with pytest.raises(DataNotFound, match="does not exist"):
        P.load(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(FileFormatError, match="expected a mapping"):
        P.load(bad)
    bad.write_text("tray: " + "[" * 3000 + "]" * 3000 + "\n")
    with pytest.raises(FileFormatError, match="nested too deeply"):
        P.load(bad)
    bad.write_text("1: a\nfoo: b\n")  # keys of two types: the unknown ones are still listed
    with pytest.raises(InvalidParameter, match="unknown parameter section 1"):
        P.load(bad)
    bad.write_text("tray: {holes: .nan}\n")
    with pytest.raises(InvalidParameter, match="tray.holes must be finite"):
        P.load(bad)


def test_z_stack_is_consistent():
    p = EndEffector()
    z = p.z
    # the bracket's top plate carries the solenoid; the plunger reaches half-way into the collar
    assert z["die_top"] + p.bracket_height == pytest.approx(z["solenoid_bottom"])
    assert z["plunger_bottom"] == pytest.approx((z["collar_bottom"] + z["collar_top"]) / 2)
    # a full stroke pushes the punch's face below the lid into the pocket
    assert z["punch_tip"] - p.solenoid.stroke <= z["lid_bottom"]
    # the stepper shaft ends inside the trilobe shaft's bore, under its cap
    assert z["shaft_bottom"] + p.shaft_bore_depth <= z["shaft_top"] - p.shaft.top_cap


def test_cli_params_in_process(capsys):
    assert main(["cad", "params", "--set", "tray.holes=16", "--set", "tray.radius=auto"]) == 0
    out = yaml.safe_load(capsys.readouterr().out)
    assert out["tray"]["holes"] == 16 and out["tray"]["radius"] == "auto"
    assert main(["cad", "params", "--set", "tray.holes=24"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tray.holes" in err[0] and "short by" in err[0]


def test_cli_params_save(tmp_path, capsys):
    target = tmp_path / "mine.yaml"
    assert main(["cad", "params", "--set", "sample.diameter=15", "--set", "tray.radius=auto", "--save", str(target)]) == 0
    assert str(target) in capsys.readouterr().out
    q = P.load(target)
    assert q.sample.diameter == 15.0 and q.tray.radius == "auto" and q.hole_diameter == 16.0


def test_short_collar_is_one_line_not_a_traceback(capsys):
    # collar.length=1 once reached cadquery and ended in Standard_ConstructionError
    assert main(["cad", "check", "--no-interference", "--set", "collar.length=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("leafkit cad: error: collar.length 1 mm")


def test_console_script_refuses_in_one_line():
    proc = subprocess.run(
        [sys.executable, "-m", "leafkit", "cad", "check", "--set", "sample.diameter=25"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "sample.diameter" in lines[0] and "Traceback" not in proc.stderr


@settings(max_examples=60, deadline=None)
@given(holes=st.integers(1, 40), diameter=st.floats(10.0, 32.0))  # below the 9.5 mm plunger: refused
def test_auto_radius_always_gives_a_buildable_set(holes, diameter):
    p = P.load(overrides={"tray.holes": holes, "sample.diameter": diameter, "tray.radius": "auto"})
    assert p.hole_gap >= p.tray.min_wall - 1e-9
    assert p.hub_wall >= p.tray.min_wall - 1e-9
    assert p._die_screw_excess(p.tray_radius) <= 1e-9
    assert p.die_hole_diameter < p.hole_diameter  # the disc is guided into its pocket
    assert p.die_length > p.die_hole_diameter
    # half a millimetre less is either refused or no longer the smallest
    smaller = p.with_overrides({"tray.radius": p.tray_radius - 0.5}, validate=False)
    with pytest.raises(InvalidParameter):
        smaller.validate()


def test_a_file_in_other_units_is_refused(tmp_path):
    p = P.save(EndEffector(), tmp_path / "ee.yaml")
    assert P.load(p) == EndEffector()  # what save writes says units: mm
    inch = tmp_path / "inch.yaml"
    inch.write_text(p.read_text().replace("units: mm", "units: inch"))
    with pytest.raises(InvalidParameter, match=r"units must be mm .*'inch'"):
        P.load(inch)
    bare = tmp_path / "bare.yaml"
    bare.write_text("tray:\n  holes: 16\n  radius: auto\n")  # no units line: millimetres
    assert P.load(bare).tray.holes == 16


def test_cli_params_save_keeps_an_existing_file(tmp_path, capsys):
    target = tmp_path / "mine.yaml"
    target.write_text("# my own effector\ntray:\n  holes: 16\n  radius: auto\n")
    before = target.read_text()
    assert main(["cad", "params", "--set", "sample.diameter=15", "--save", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0] and target.read_text() == before
    assert main(["cad", "params", "--params", str(target), "--set", "sample.diameter=15", "--set", "tray.radius=auto",
                 "--save", str(target), "--force"]) == 0
    q = P.load(target)
    assert q.tray.holes == 16 and q.sample.diameter == 15.0
    assert main(["cad", "params", "--save", str(tmp_path)]) == 2  # a folder
    assert "names a folder" in capsys.readouterr().err


def test_a_yaml_error_is_one_line_with_its_place(tmp_path, capsys):
    from leafkit.cli import main

    bad = tmp_path / "some.py"
    bad.write_text("import os\ndef f(x):\n    return {x: [1, 2}\n")
    assert main(["cad", "check", "--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not valid YAML (at line 2, column 9: mapping values are not allowed here)" in err
