"""Requirement checks measured on the geometry, the Eq. 2.2 torque, the tray-radius tension."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("cadquery")

from leafkit import cad, sizing  # noqa: E402
from leafkit.cad import assembly, checks  # noqa: E402
from leafkit.cad.params import Material  # noqa: E402
from leafkit.cli import main  # noqa: E402


@pytest.fixture(scope="module")
def p():
    return cad.load()


@pytest.fixture(scope="module")
def report(p):
    return checks.check(p)


def test_default_design_meets_the_geometric_requirements(report):
    reqs = report["requirements"]
    for k in "abcefgh":
        assert reqs[k]["ok"] is True, (k, reqs[k])
    assert reqs["d"]["ok"] is None  # not a geometric property; said so, not faked
    assert report["ok"] is True
    assert report["interferences"] == []
    assert report["tray_keying"]["ok"] and report["stroke"]["ok"] and report["broken_parts"] == []


def test_measured_not_echoed(report, p):
    assert report["tray_holes"] == 20
    assert report["hole_diameter_mm"] == pytest.approx(21.0, abs=1e-6)
    assert report["hole_pitch_radius_mm"] == pytest.approx(p.pitch_radius, abs=1e-6)
    assert report["punch_diameter_mm"] == pytest.approx(20.0, abs=1e-6)
    assert report["punch_to_hole_offset_mm"] < 1e-9
    # the envelope is the located solids' bounding box, which the parameter formula must agree with
    assert report["envelope_mm"] == pytest.approx(report["envelope_estimate_mm"], abs=1e-6)
    # and both agree with the YAML's dimensions, added up by hand: in x from the hinge knuckles' outer edge
    # to the solenoid body's edge over the pocket at the pitch radius; in y the bottom tray's wall; in z from
    # the stepper's bottom (under floor and mount) to the solenoid's top (tray, gap, lid, die, the bracket's
    # stack of leaf gap, punch, half the collar, plunger and bushing, then the body)
    t, b, h, br, so = p.tray, p.bottom_tray, p.hinge, p.bracket, p.solenoid
    R_out = t.radius + b.radial_clearance + b.wall
    x = (R_out + h.gap + 2 * h.knuckle_radius) + (p.pitch_radius + so.body_diameter / 2)
    stack = br.leaf_gap + p.punch.length + p.collar.length / 2 + so.plunger_extension + so.bushing_length
    z_top = t.thickness + b.top_gap + p.lid.thickness + p.die.thickness + stack + so.body_length
    z_bottom = -(b.floor + p.stepper_mount.thickness + p.stepper.body_length)
    assert report["envelope_mm"] == pytest.approx([x, 2 * R_out, z_top - z_bottom], abs=1e-6)
    assert all(v < 200 for v in report["envelope_mm"])
    assert report["requirements"]["f"]["figure"] == report["envelope_mm"]


def test_mass_is_volumes_times_density_plus_bought_parts(report, p):
    parts = report["parts"]
    printed = sum(r["mass_kg"] for r in parts.values() if r["printable"])
    assert report["mass_kg"] == pytest.approx(printed + p.solenoid.mass_kg + p.stepper.mass_kg + p.hardware.mass_kg)
    assert report["mass_kg"] < 2.0
    for r in parts.values():
        assert r["volume_mm3"] > 0 and r["valid"] and r["solids"] == 1


def test_mass_model_limits():
    solid = Material(infill=1.0)
    # fully solid: density x volume, whatever the surface (1000 cm^3 of PLA = 1.24 kg)
    assert checks.printed_mass_kg(1e6, 5e4, solid) == pytest.approx(1.24)
    # a thin plate is all skin: infill does not matter
    thin = checks.printed_mass_kg(1000.0, 2000.0, Material(infill=0.1, shell_mm=1.2))
    assert thin == pytest.approx(1000.0 * 1.24e-6)
    # a 100 mm cube at 30 % infill with a 1.2 mm skin: the exact skin is the cube less a 97.6 mm cube;
    # the model's area x skin counts the edges and corners twice, a few tenths of a percent more
    v, a = 1e6, 6e4
    skin = 100.0**3 - (100.0 - 2 * 1.2) ** 3
    exact = (skin + 0.3 * (v - skin)) * 1.24e-6
    got = checks.printed_mass_kg(v, a, Material())
    assert exact < got < exact * 1.005


def test_eq_2_2_torque_from_the_modelled_tray(report, p):
    t = report["torque"]
    parts = report["parts"]
    assert t["tray_shaft_mass_kg"] == pytest.approx(parts["tray"]["mass_kg"] + parts["shaft"]["mass_kg"])
    assert t["torque_Nm"] == pytest.approx(sizing.tray_torque(0.492, t["tray_shaft_mass_kg"], p.tray_radius / 1000))
    # the thesis's own figure: 0.71 kg on a 0.1 m tray -> 0.228 N m ("0.22")
    assert t["thesis_torque_Nm"] == pytest.approx(2 / 3 * 0.492 * 0.71 * 9.80665 * 0.1, rel=1e-9)
    assert t["thesis_torque_Nm"] == pytest.approx(0.22, abs=0.01)
    # a solid PLA tray + shaft of this geometry weighs less than the thesis's 0.71 kg
    rho = 1.24e-6
    solid_mass = (parts["tray"]["volume_mm3"] + parts["shaft"]["volume_mm3"]) * rho
    assert t["tray_shaft_mass_solid_kg"] == pytest.approx(solid_mass)
    assert solid_mass < 0.71
    assert t["torque_solid_Nm"] < t["stepper_torque_Nm"]


def test_indexing_matches_the_thesis(report):
    assert report["indexing"]["ok"] and report["indexing"]["steps_per_sample"] == 10


def test_tray_radius_tension(report, p):
    tr = report["tray_radius"]
    assert tr["smallest_mm"] == pytest.approx(86.513, abs=1e-3)
    assert tr["thesis_f_ok"] is False and max(tr["thesis_envelope_mm"]) > 200
    study = checks.tray_radius_study(p, radii_mm=[86.0, 87.0, 95.0, 100.0])
    assert [s["feasible"] for s in study] == [False, True, True, True]
    assert "tray.holes" in study[0]["reason"] and "short by" in study[0]["reason"]
    f_ok = {s["radius_mm"]: s["f_ok"] for s in study}
    assert f_ok[87.0] and not f_ok[100.0]


def test_thesis_radius_envelope_measured_on_geometry(p):
    q = p.with_overrides({"tray.radius": 100.0})
    lo, hi = assembly.bounding_box(q)
    size = np.subtract(hi, lo)
    assert size == pytest.approx(q.envelope_estimate(), abs=1e-6)
    assert size[0] > 200.0  # requirement f fails with the thesis's tray radius
    assert size[0] == pytest.approx(2 * (100 + 3.5) + 0.4 + 2 * 3.5 + max(0.0, q.pitch_radius + 19.05 - 103.5), abs=1e-6)


def test_changed_parameters_check(capsys):
    rc = main(["cad", "check", "--json", "--no-interference", "--set", "tray.holes=24", "--set", "tray.radius=auto"])
    rep = json.loads(capsys.readouterr().out)
    assert rep["tray_holes"] == 24  # counted on the new solid
    assert rep["requirements"]["c"]["ok"]
    assert rep["indexing"]["ok"] is False and "whole number" in rep["indexing"]["note"]  # 15 deg = 8.33 steps
    assert rep["requirements"]["f"]["ok"] is False  # 24 pockets of 21 mm do not fit in 200 mm
    assert rc == 1
    assert rep["interferences"] is None


def test_check_cli_text(capsys, report):
    assert main(["cad", "check", "--no-interference"]) == 0
    out = capsys.readouterr().out
    assert "20 pockets of 21.00 mm measured" in out
    assert "all checks: ok" in out
    assert math.isfinite(report["mass_kg"])


def test_lid_swings_open_clear_but_not_through_the_tray(p, report):
    assert "swung open 95 deg 0.000 mm^3" in report["requirements"]["h"]["how"]
    assert checks.lid_open_clear(p, degrees=-3.0) > 1.0  # closing it further runs into the bottom tray


def test_full_stroke_pushes_the_disc_into_the_pocket_without_a_clash(report, p):
    st = report["stroke"]
    # stroke 12.7 mm against leaf gap 4 + die 4 + lid 4 + gap to the tray 0.5 = 12.5 mm
    assert st["punch_reach_mm"] == pytest.approx(12.7 - 12.5, abs=1e-6)
    assert st["interferences"] == [] and st["ok"]
    assert "full stroke: punch tip 0.20 mm into the pocket, no clash -> ok" in checks.format_report(report)


def test_full_stroke_clash_is_measured():
    # a short punch brings the collar, wider than the die hole, down into the die at full stroke
    q = cad.load().with_overrides({"punch.length": 5, "collar.outer_diameter": 25}, validate=False)
    st = checks.stroke_report(q)
    assert not st["ok"]
    hits = {(c["a"], c["b"]): c["volume_mm3"] for c in st["interferences"]}
    assert set(hits) == {("collar", "die")}
    # collar bottom 24.5 + 5 - 12.7 = 16.8 mm, die top 20.5: 3.7 mm of the annulus outside the 20.3 mm die hole,
    # less the lower set-screw hole (r 1.25 at 16.8 + 4 = 20.8 mm, 0.3 mm above the die: a segment of it,
    # from the die hole's edge to the collar's, r 10.15 to 12.5)
    r, d = 1.25, 0.3
    segment = r**2 * math.acos(d / r) - d * math.sqrt(r**2 - d**2)
    expect = math.pi * (12.5**2 - 10.15**2) * 3.7 - segment * (12.5 - 10.15)
    assert hits[("collar", "die")] == pytest.approx(expect, rel=1e-3)


def test_check_fails_on_the_tray_going_on_the_wrong_way(p):
    rep = checks.check(p.with_overrides({"shaft.index_rib": 0}), interference=False)
    assert rep["tray_keying"]["ways"] == 3 and not rep["tray_keying"]["ok"]
    assert rep["ok"] is False
    assert "goes onto the shaft 3 way(s)" in checks.format_report(rep)
    assert "no pocket is under the punch" in rep["tray_keying"]["note"]
    # a two-lobed key on 20 pockets lines a pocket up both ways (180 deg = 10 pitches), but which is first is lost
    two = checks.tray_keying(p.with_overrides({"shaft.index_rib": 0, "shaft.lobes": 2}))
    assert two["ways"] == 2 and all(w["aligned"] for w in two["turns"]) and not two["ok"]
    assert "more than one way" in two["note"]


def test_check_fails_on_a_part_in_pieces(p, monkeypatch):
    real = checks.part_report

    def split(name, q):
        r = real(name, q)
        return {**r, "solids": 3} if name == "bottom_tray" else r

    monkeypatch.setattr(checks, "part_report", split)
    rep = checks.check(p, interference=False)
    assert rep["broken_parts"] == ["bottom_tray"] and rep["ok"] is False
    assert "parts not one valid solid: bottom_tray" in checks.format_report(rep)


def test_leaf_slot_blocked_by_a_narrow_bracket_is_measured(p):
    # requirement a: with the uprights 16 mm apart, each upright and its foot reach 2 mm into the 20 mm wide
    # slot, over the bracket's outer half (die length 28 / 2 = 14 mm) and the slot's height (4 - 2 x 0.05 mm);
    # a thinner bushing keeps its hole in the top plate out of the uprights
    q = p.with_overrides({"bracket.window": 16, "solenoid.bushing_diameter": 10}, validate=False)
    assert checks.leaf_slot_clear(p) == 0.0
    assert checks.leaf_slot_clear(q) == pytest.approx(2 * 2.0 * 14.0 * 3.9, rel=1e-6)
