"""Part builders: valid solids, bounding boxes and every volume against a closed-form reference,
pockets measured from the tray solid, keying, clashes in the assembly."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cadquery")

from leafkit import cad  # noqa: E402
from leafkit.cad import assembly, checks, parts  # noqa: E402
from leafkit.cad.params import EndEffector  # noqa: E402


def expected_bbox(name: str, p: EndEffector) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Each part's bounding box (mm, in its own frame) from the YAML's own dimensions, by hand rather than
    through the derived properties of EndEffector: the stack from the die up is leaf gap, punch, half the
    collar, plunger, bushing; the bottom tray's wall is the tray's radius plus the clearance and the wall;
    the hinge knuckles stand one gap and one knuckle radius beyond it."""
    t, b, h, br, st, so = p.tray, p.bottom_tray, p.hinge, p.bracket, p.stepper, p.solenoid
    R_out = t.radius + b.radial_clearance + b.wall
    x_knuckle = -(R_out + h.gap + 2 * h.knuckle_radius)  # the knuckle's outer edge
    die_half = (p.sample.diameter + 2 * p.die.clearance + 2 * p.die.margin) / 2
    half_width = br.window / 2 + br.upright + br.foot
    stack = br.leaf_gap + p.punch.length + p.collar.length / 2 + so.plunger_extension + so.bushing_length
    s = p.shaft
    if name == "tray":
        return (-t.radius, -t.radius, 0.0), (t.radius, t.radius, t.thickness)
    if name == "shaft":  # the lobed curve's extent is sampled below (test_shaft_bbox_from_its_profile_curve);
        # from the stepper's boss and an end gap up to the tray's top, the stepper's face under floor and mount
        length = t.thickness - (-(b.floor + p.stepper_mount.thickness) + st.boss_height + s.end_gap)
        return (-6.069, -7.812, 0.0), (s.mean_radius + s.lobe_amplitude + s.index_rib / 2, 7.812, length)
    if name == "bottom_tray":  # the knuckles' axis at the lid's underside, the tray's top plus the top gap
        return (x_knuckle, -R_out, -b.floor), (R_out, R_out, t.thickness + b.top_gap + h.knuckle_radius)
    if name == "lid":
        return (x_knuckle, -R_out, -h.knuckle_radius), (R_out, R_out, p.lid.thickness)
    if name == "die":
        return (-die_half, -half_width, 0.0), (die_half, half_width, p.die.thickness)
    if name == "punch":  # the stem reaches half a millimetre short of the collar's middle
        r = p.sample.diameter / 2
        return (-r, -r, 0.0), (r, r, p.punch.length + p.collar.length / 2 - 0.5)
    if name == "collar":
        r = p.collar.outer_diameter / 2
        return (-r, -r, 0.0), (r, r, p.collar.length)
    if name == "bracket":
        return (-die_half, -half_width, 0.0), (die_half, half_width, stack)
    if name == "stepper_mount":
        r = p.stepper_mount.diameter / 2
        return (-r, -r, 0.0), (r, r, p.stepper_mount.thickness)
    if name == "solenoid":
        r = so.body_diameter / 2
        return (-r, -r, -(so.bushing_length + so.plunger_extension)), (r, r, so.body_length)
    if name == "stepper":
        r = st.face / 2
        return (-r, -r, -st.body_length), (r, r, st.shaft_length)
    raise KeyError(name)


PART_NAMES = ["tray", "shaft", "bottom_tray", "lid", "die", "punch", "collar", "bracket", "stepper_mount", "solenoid", "stepper"]

@pytest.fixture(scope="module")
def p() -> EndEffector:
    return cad.load()


@pytest.fixture(scope="module")
def solids(p):
    return {n: cad.solid(n, p) for n in cad.BUILDERS}


def _perimeter(a: float, b: float, k: int) -> float:
    t = np.linspace(0, 2 * np.pi, 200001)
    r = a + b * np.cos(k * t)
    dr = -b * k * np.sin(k * t)
    return float(np.trapezoid(np.hypot(r, dr), t))


def _shoelace(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def keyed_hole_area(p: EndEffector) -> float:
    """Area inside the lobed curve offset by the fit clearance: Steiner's A + L c + pi c^2."""
    s = p.shaft
    c = s.fit_clearance
    return parts.lobed_area(s.mean_radius, s.lobe_amplitude) + _perimeter(s.mean_radius, s.lobe_amplitude, s.lobes) * c + math.pi * c**2


def tray_volume(p: EndEffector) -> float:
    t = p.tray
    rh, rd = p.hole_diameter / 2, t.drain_diameter / 2
    pockets = t.holes * (math.pi * rh**2 * (t.thickness - t.pocket_floor) + math.pi * rd**2 * t.pocket_floor)
    return math.pi * p.tray_radius**2 * t.thickness - pockets - keyed_hole_area(p) * t.thickness


def rib_area_outside_lobes(p: EndEffector, step: float = 0.002) -> float:
    """Area of the index rib's disc outside the lobed curve, by counting grid points (polar test)."""
    s = p.shaft
    rho = s.index_rib / 2
    g = np.arange(-rho + step / 2, rho, step)
    x, y = np.meshgrid(g, g)
    inside_disc = x**2 + y**2 <= rho**2
    px, py = x + s.mean_radius + s.lobe_amplitude, y
    inside_lobes = np.hypot(px, py) <= s.mean_radius + s.lobe_amplitude * np.cos(s.lobes * np.arctan2(py, px))
    return float(np.count_nonzero(inside_disc & ~inside_lobes)) * step**2


def _strip_under_arc(R: float, y0: float, y1: float) -> float:
    """Integral of sqrt(R^2 - y^2) dy from y0 to y1: the area between a circle's arc and its centre line."""
    F = lambda y: 0.5 * (y * math.sqrt(R**2 - y**2) + R**2 * math.asin(y / R))  # noqa: E731
    return F(y1) - F(y0)


def d_area(diameter: float, across_flat: float) -> float:
    """Area of a D profile: the circle less the segment beyond the flat."""
    r = diameter / 2
    h = across_flat - r
    return math.pi * r**2 - (r**2 * math.acos(h / r) - h * math.sqrt(r**2 - h**2))


def countersunk_hole_volume(d: float, D: float, angle_deg: float, depth: float) -> float:
    """A through hole of diameter d and depth ``depth`` with a countersink of diameter D (included angle)."""
    r, rc = d / 2, D / 2
    hc = (rc - r) / math.tan(math.radians(angle_deg / 2))
    return math.pi * r**2 * depth + math.pi * hc / 3 * (rc**2 + rc * r + r**2) - math.pi * r**2 * hc


def _knuckle_section(h) -> float:
    """Hinge knuckle's cross-section (x-z) beyond its tab: the knuckle circle less the quarter inside the tab."""
    return 0.75 * math.pi * h.knuckle_radius**2


def lid_volume(p: EndEffector) -> float:
    """Disc, less the station hole and the four pilot holes, plus the middle knuckle (its circle and a
    tab reaching 1 mm into the disc at the knuckle's edges), less the pin hole."""
    L, h, R, xa, w = p.lid, p.hinge, p.bottom_outer_radius, p.hinge_axis_x, p.hinge.knuckle_width
    v = math.pi * R**2 * L.thickness - math.pi * (p.hole_diameter / 2) ** 2 * L.thickness
    v -= 4 * math.pi * (L.screw_pilot / 2) ** 2 * L.pilot_depth
    tab_end = -math.sqrt(R**2 - (w / 2) ** 2) + 1.0
    tab_in_disc = tab_end * w + _strip_under_arc(R, -w / 2, w / 2)  # the tab's part over the disc, in x-y
    v += ((tab_end - xa) * L.thickness + _knuckle_section(h)) * w - tab_in_disc * L.thickness
    return v - math.pi * ((h.pin_diameter + h.pin_clearance) / 2) ** 2 * w


def bottom_tray_volume(p: EndEffector) -> float:
    """Floor and wall, less the shaft hole and four countersunk bolt holes, plus two knuckles: each its
    circle and the part of its tab outside the wall (the rest lies in the wall or is cut off with the dish),
    less the pin hole."""
    b, h, R, xa, w = p.bottom_tray, p.hinge, p.bottom_outer_radius, p.hinge_axis_x, p.hinge.knuckle_width
    top, inner = p.z["lid_bottom"], p.bottom_outer_radius - p.bottom_tray.wall
    v = math.pi * R**2 * b.floor + math.pi * (R**2 - inner**2) * top
    v -= math.pi * (p.shaft_outer_radius + b.shaft_clearance) ** 2 * b.floor
    v -= 4 * countersunk_hole_volume(b.bolt_clearance, b.countersink, 90, b.floor)
    tab_height = top - max(top - 2 * h.knuckle_radius, -b.floor)
    yc = w + h.gap
    tab_outside = -xa * w - _strip_under_arc(R, yc - w / 2, yc + w / 2)  # x from the axis to the wall's outside
    v += 2 * (_knuckle_section(h) * w + tab_outside * tab_height)
    return v - 2 * math.pi * ((h.pin_diameter + h.pin_clearance) / 2) ** 2 * w


def closed_form_volume(name: str, p: EndEffector) -> float:
    pi = math.pi
    if name == "tray":
        return tray_volume(p)
    if name == "shaft":
        s = p.shaft
        section = parts.lobed_area(s.mean_radius, s.lobe_amplitude) + rib_area_outside_lobes(p)
        return section * p.shaft_length - d_area(s.bore_diameter, s.bore_flat) * p.shaft_bore_depth
    if name == "punch":
        r, pu = p.punch_diameter / 2, p.punch
        r1, r2, h = r - pu.land, 1.0, pu.relief_depth
        stem = pi * (p.solenoid.plunger_diameter / 2) ** 2 * (p.collar.length / 2 - 0.5)
        return pi * r**2 * pu.length - pi * h * (r1**2 + r1 * r2 + r2**2) / 3 + stem
    if name == "collar":
        c = p.collar
        R, r = c.outer_diameter / 2, (p.solenoid.plunger_diameter + c.bore_clearance) / 2
        return pi * (R**2 - r**2) * c.length - 2 * pi * (c.set_screw / 2) ** 2 * (R - r)
    if name == "die":
        d = p.die
        holes = pi * (p.die_hole_diameter / 2) ** 2 + 4 * pi * (p.bracket.screw_clearance / 2) ** 2
        return (p.die_length * 2 * p.bracket_half_width - holes) * d.thickness
    if name == "bracket":
        b, H, L = p.bracket, p.bracket_height, p.die_length
        solid_ = 2 * L * b.upright * H + 2 * L * b.foot * b.plate + L * b.window * b.plate
        holes = pi * ((p.solenoid.bushing_diameter + b.bushing_clearance) / 2) ** 2 + 4 * pi * (b.screw_clearance / 2) ** 2
        return solid_ - holes * b.plate
    if name == "stepper_mount":
        m, st, bt = p.stepper_mount, p.stepper, p.bottom_tray
        rc = max(st.boss_diameter / 2 + m.boss_clearance, p.shaft_max_radius + p.shaft.index_rib / 2 + bt.shaft_clearance)
        rs, rcb = m.screw_clearance / 2, m.counterbore_diameter / 2
        holes = pi * rc**2 * m.thickness + 4 * (pi * rs**2 * m.thickness + pi * (rcb**2 - rs**2) * m.counterbore_depth)
        holes += 4 * pi * (bt.bolt_clearance / 2) ** 2 * m.thickness
        return pi * (m.diameter / 2) ** 2 * m.thickness - holes
    if name == "lid":
        return lid_volume(p)
    if name == "bottom_tray":
        return bottom_tray_volume(p)
    if name == "stepper":
        st = p.stepper
        body = st.face**2 * st.body_length - 4 * (3.0**2 / 2) * st.body_length - 4 * pi * 1.25**2 * 4.5  # 3 mm chamfers, M3 holes
        boss = pi * (st.boss_diameter / 2) ** 2 * st.boss_height
        return body + boss + d_area(st.shaft_diameter, st.shaft_flat) * (st.shaft_length - st.boss_height)
    if name == "solenoid":
        s = p.solenoid
        return pi * ((s.body_diameter / 2) ** 2 * s.body_length + (s.bushing_diameter / 2) ** 2 * s.bushing_length
                     + (s.plunger_diameter / 2) ** 2 * s.plunger_extension)
    raise KeyError(name)


@pytest.mark.parametrize("name", PART_NAMES)
def test_every_part_is_one_valid_solid_with_its_bbox(solids, p, name):
    assert sorted(PART_NAMES) == sorted(cad.BUILDERS)
    s = solids[name]
    assert s.isValid()
    assert len(s.Solids()) == 1
    bb = parts.bbox(s)
    lo, hi = expected_bbox(name, p)
    assert (bb.xmin, bb.ymin, bb.zmin) == pytest.approx(lo, abs=0.01)
    assert (bb.xmax, bb.ymax, bb.zmax) == pytest.approx(hi, abs=0.01)


def test_every_bbox_follows_changed_dimensions():
    """The same hand derivation with other dimensions: each builder follows its parameters."""
    q = cad.load(overrides=["sample.diameter=15", "tray.radius=80", "tray.holes=16", "tray.thickness=10",
                            "hinge.knuckle_radius=4", "hinge.gap=0.6", "bracket.window=30", "bracket.leaf_gap=3.5",
                            "collar.length=18", "lid.thickness=4.5", "bottom_tray.floor=4", "stepper_mount.thickness=13"])
    for name in PART_NAMES:
        if name == "shaft":
            continue  # its lobed extent is the profile curve's (below)
        bb = parts.bbox(cad.solid(name, q))
        lo, hi = expected_bbox(name, q)
        assert (bb.xmin, bb.ymin, bb.zmin) == pytest.approx(lo, abs=0.01), name
        assert (bb.xmax, bb.ymax, bb.zmax) == pytest.approx(hi, abs=0.01), name


def test_shaft_bbox_from_its_profile_curve(solids, p):
    """The shaft's golden box derived, not copied: the lobed curve r(t) = a + b cos(k t) sampled
    densely in x and y, the index rib (a disc of its width centred on lobe 0's tip, +x) and the length."""
    s = p.shaft
    t = np.linspace(0, 2 * np.pi, 2_000_001)
    r = s.mean_radius + s.lobe_amplitude * np.cos(s.lobes * t)
    x, y = r * np.cos(t), r * np.sin(t)
    want_lo = (x.min(), y.min(), 0.0)
    want_hi = (max(x.max(), s.mean_radius + s.lobe_amplitude + s.index_rib / 2), y.max(), p.shaft_length)
    bb = parts.bbox(solids["shaft"])
    assert (bb.xmin, bb.ymin, bb.zmin) == pytest.approx(want_lo, abs=2e-3)
    assert (bb.xmax, bb.ymax, bb.zmax) == pytest.approx(want_hi, abs=2e-3)
    assert expected_bbox("shaft", p) == (pytest.approx(want_lo, abs=1e-3), pytest.approx(want_hi, abs=1e-3))


def _mesh_volume(shape, tolerance: float = 0.01) -> float:
    import trimesh

    v, t = shape.tessellate(tolerance, 0.02)
    mesh = trimesh.Trimesh(np.array([x.toTuple() for x in v]), np.array(t))
    assert mesh.is_watertight
    return float(mesh.volume)


@pytest.mark.parametrize("name", PART_NAMES)
def test_volumes_match_closed_forms(solids, p, name):
    rel = 2e-3 if name in ("collar", "tray") else 5e-4
    if name == "shaft":
        # OpenCASCADE's volume integral runs ~0.2 % low on the shaft's extruded, trimmed spline faces;
        # a fine mesh of the same solid is the closer measure
        assert solids[name].Volume() == pytest.approx(closed_form_volume(name, p), rel=3e-3)
        assert _mesh_volume(solids[name]) == pytest.approx(closed_form_volume(name, p), rel=rel)
        return
    assert solids[name].Volume() == pytest.approx(closed_form_volume(name, p), rel=rel)


def test_bottom_tray_bolts_are_countersunk_into_the_floor(solids, p):
    """The floor's four bolt holes are countersunk from its top (z = 0), so that flat-head screws sit
    flush under the sample tray: probed on the solid, not read from the builder."""
    import cadquery as cq

    s, b = solids["bottom_tray"], p.bottom_tray
    depth = (b.countersink - b.bolt_clearance) / 2  # 90 degrees: as deep as the cone narrows
    for a in np.radians([0, 90, 180, 270]):
        c = np.array([math.cos(a), math.sin(a)]) * b.bolt_circle / 2
        out = np.array([-math.sin(a), math.cos(a)])  # sideways from the bolt circle, clear of the floor hole
        def inside(r, z, c=c, out=out):
            x, y = c + r * out
            return s.isInside(cq.Vector(float(x), float(y), float(z)))
        # just under the floor's top: empty to (almost) the countersink's rim, material beyond it
        assert not inside(b.countersink / 2 - 0.1, -0.05) and inside(b.countersink / 2 + 0.1, -0.05)
        # halfway down the cone, the countersink's radius there; below the cone, the clearance hole only
        r_half = b.countersink / 2 - depth / 2
        assert not inside(r_half - 0.1, -depth / 2) and inside(r_half + 0.1, -depth / 2)
        assert not inside(b.bolt_clearance / 2 - 0.1, -b.floor + 0.1) and inside(b.bolt_clearance / 2 + 0.1, -depth - 0.1)


def test_offset_profile_follows_steiners_formula(p):
    s = p.shaft
    dense = parts.lobed_profile(s.mean_radius, s.lobe_amplitude, s.lobes, offset=0.0, n=20000)
    assert _shoelace(dense) == pytest.approx(parts.lobed_area(s.mean_radius, s.lobe_amplitude), rel=1e-6)
    off = parts.lobed_profile(s.mean_radius, s.lobe_amplitude, s.lobes, offset=0.4, n=20000)
    steiner = parts.lobed_area(s.mean_radius, s.lobe_amplitude) + _perimeter(s.mean_radius, s.lobe_amplitude, 3) * 0.4 + math.pi * 0.16
    assert _shoelace(off) == pytest.approx(steiner, rel=1e-5)
    # every offset point is 0.4 mm from the curve (distance to the dense un-offset polygon)
    d = np.min(np.linalg.norm(off[::200, None, :] - dense[None, :, :], axis=2), axis=1)
    assert d == pytest.approx(np.full_like(d, 0.4), abs=2e-3)


def test_pockets_measured_on_the_tray_solid(solids, p):
    m = checks.measure_holes(solids["tray"])
    assert m["count"] == 20
    assert m["diameters_mm"] == pytest.approx([21.0] * 20, abs=1e-6)
    assert m["pitch_radii_mm"] == pytest.approx([p.pitch_radius] * 20, abs=1e-6)
    # thinnest wall, from the measured centres: chord - diameter
    assert m["min_wall_mm"] == pytest.approx(2 * 75.0 * math.sin(math.pi / 20) - 21.0, abs=1e-6)


def test_changed_parameters_regenerate_the_tray():
    q = cad.load(overrides=["sample.diameter=15", "tray.holes=16", "tray.radius=auto"])
    tray = cad.solid("tray", q)
    assert tray.isValid()
    m = checks.measure_holes(tray)
    assert m["count"] == 16
    assert m["diameters_mm"] == pytest.approx([16.0] * 16, abs=1e-6)
    assert m["min_wall_mm"] >= q.tray.min_wall
    assert tray.Volume() == pytest.approx(tray_volume(q), rel=2e-3)
    assert parts.bbox(tray).xlen == pytest.approx(2 * q.tray_radius, abs=0.01)
    punch = cad.solid("punch", q)
    assert max(r for r, _, _ in checks.cylinders(punch)) == pytest.approx(7.5)


def test_shaft_keys_the_tray(p):
    import cadquery as cq

    tray = assembly.located(p, ["tray"])["tray"]
    shaft = assembly.located(p, ["shaft"])["shaft"]
    assert tray.intersect(shaft).Volume() < 1e-6  # it slides in
    for deg in (5.0,):  # but cannot turn inside the tray
        turned = shaft.rotate(cq.Vector(0, 0, 0), cq.Vector(0, 0, 1), deg)
        assert tray.intersect(turned).Volume() > 1.0
    # a whole lobe period (120 deg) does not fit: the index rib keys the tray one way
    turned = shaft.rotate(cq.Vector(0, 0, 0), cq.Vector(0, 0, 1), 120.0)
    assert tray.intersect(turned).Volume() > 1.0
    # without the rib the lobed key alone is three-fold
    bare = p.with_overrides({"shaft.index_rib": 0})
    tray0 = assembly.located(bare, ["tray"])["tray"]
    shaft0 = assembly.located(bare, ["shaft"])["shaft"]
    for deg in (120.0, 240.0):
        assert tray0.intersect(shaft0.rotate(cq.Vector(0, 0, 0), cq.Vector(0, 0, 1), deg)).Volume() < 1e-3


def test_tray_goes_on_one_way_with_pocket_0_under_the_punch(p):
    k = checks.tray_keying(p)
    assert k["ways"] == 1 and k["turns"][0]["turn_deg"] == 0.0 and k["turns"][0]["aligned"] and k["ok"]
    # the bare trilobe lets a 20-pocket tray on turned by 120 or 240 deg, where no pocket is under the punch:
    # 120 deg is 6 pockets and 12 deg, so the nearest pocket is 6 deg off, a chord 2 P sin(3 deg) away
    bare = checks.tray_keying(p.with_overrides({"shaft.index_rib": 0}))
    assert bare["ways"] == 3 and not bare["ok"]
    assert [w["aligned"] for w in bare["turns"]] == [True, False, False]
    chord = 2 * p.pitch_radius * math.sin(math.radians(3.0))
    assert [w["pocket_offset_mm"] for w in bare["turns"][1:]] == pytest.approx([chord, chord], abs=1e-6)


def test_rib_groove_is_not_counted_as_a_pocket(solids, p):
    # the groove is a part-circle face off the axis, like a pocket's wall but not a whole round hole
    groove = [h for h in checks.cylinders(solids["tray"], with_span=True)
              if abs(h[0] - (p.shaft.index_rib / 2 + p.shaft.fit_clearance)) < 1e-6]
    assert groove and all(h[3] < 2 * math.pi - 0.1 for h in groove)
    assert checks.measure_holes(solids["tray"])["count"] == p.tray.holes


def test_lobe_hollow_radius_matches_the_closed_form(p):
    from leafkit.errors import InvalidParameter

    # at a hollow of r = a + b cos(k t): r = a - b, r' = 0, r'' = b k^2, so the radius of curvature
    # is r^2 / (r'' - r)
    q = p.with_overrides({"shaft.mean_radius": 9, "shaft.lobe_amplitude": 4, "shaft.fit_clearance": 0.5})
    assert q.lobe_concave_radius() == pytest.approx(25 / (36 - 5), rel=1e-6)
    assert p.lobe_concave_radius() == pytest.approx(5.5**2 / (13.5 - 5.5), rel=1e-6)
    with pytest.raises(InvalidParameter, match=r"shaft\.fit_clearance 0\.9 mm is wider than the hollows"):
        q.with_overrides({"shaft.fit_clearance": 0.9, "shaft.index_rib": 3})


@pytest.mark.parametrize("width", [10.0, 29.0])
def test_hinge_knuckles_join_the_wall_along_their_width(p, width):
    import cadquery as cq

    q = p.with_overrides({"hinge.knuckle_width": width})
    s = cad.solid("bottom_tray", q)
    assert s.isValid() and len(s.Solids()) == 1
    # the tab meets the wall at the knuckle's far edge too, not only near the middle
    h, R = q.hinge, q.bottom_outer_radius
    y_far = 1.5 * h.knuckle_width + h.gap
    x_wall = -math.sqrt(R**2 - (y_far - 0.1) ** 2)
    top = q.z["lid_bottom"]
    probe = cq.Solid.makeBox(0.2, 0.1, 1.0, pnt=cq.Vector(x_wall - 0.1, y_far - 0.15, top - 1.5))
    assert s.intersect(probe).Volume() == pytest.approx(probe.Volume(), rel=1e-6)
    # and nothing of the tabs reaches into the dish the tray turns in
    dish = cq.Solid.makeCylinder(R - q.bottom_tray.wall - 1e-3, top, pnt=cq.Vector(0, 0, 1e-3))
    assert s.intersect(dish).Volume() < 1e-6


def test_assembly_has_no_clash_and_punch_is_coaxial(p):
    assert assembly.interferences(p) == []
    d, xy = checks.punch_axis(p)
    assert d == pytest.approx(20.0)
    assert xy == pytest.approx([p.pitch_radius, 0.0], abs=1e-9)
    (lo, hi) = assembly.bounding_box(p)
    assert np.subtract(hi, lo) == pytest.approx(p.envelope_estimate(), abs=1e-6)


def test_clash_is_found_when_the_bore_misses_the_flat(p):
    bad = p.with_overrides({"shaft.bore_flat": 4.0}, validate=False)
    clashes = {(a, b) for a, b, _ in assembly.interferences(bad)}
    assert ("shaft", "stepper") in clashes


def test_cadquery_assembly_places_every_part(p):
    assy = assembly.assembly(p)
    names = {c.name for c in assy.children}
    assert names == set(cad.BUILDERS)
    comp = assy.toCompound()
    assert comp.Volume() == pytest.approx(sum(cad.solid(n, p).Volume() for n in cad.BUILDERS), rel=1e-4)


@pytest.mark.parametrize("name", list(cad.PRINTABLE) + ["assembly"])
def test_cq_editor_scripts_show_their_part(p, name):
    import runpy

    from leafkit import paths

    shown = []
    runpy.run_path(str(paths.cad_dir() / f"{name}.py"), init_globals={"show_object": lambda obj, name=None: shown.append((obj, name))},
                   run_name="__cq_editor__")
    assert len(shown) == 1
    obj, label = shown[0]
    if name == "assembly":
        assert label == "end_effector" and {c.name for c in obj.children} == set(cad.BUILDERS)
    else:
        assert label == name
        assert obj.val().Volume() == pytest.approx(cad.solid(name, p).Volume(), rel=1e-9)
