"""One pure builder per part: ``builder(params) -> cadquery.Workplane`` in the part's own frame (mm).

Each part is built in the orientation it has in the assembly (z up) around its
own datum, stated in its docstring; :mod:`leafkit.cad.assembly` moves it into
place and :mod:`leafkit.cad.export` turns it to its printing orientation.

Printable parts (PLA): tray, shaft, bottom_tray, lid, die, punch, collar,
bracket, stepper_mount.  Bought parts, modelled as simple bodies for fit and
mass: solenoid, stepper.

:func:`build` caches results per (part, parameters); treat what it returns as
read-only (CadQuery operations return new objects, so ordinary use is safe).
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import numpy as np

from leafkit.cad.params import EndEffector
from leafkit.errors import InvalidParameter


def _cq():
    import cadquery as cq

    return cq


# --------------------------------------------------------------------------- profiles


def lobed_profile(mean_radius: float, amplitude: float, lobes: int = 3, offset: float = 0.0, n: int = 144) -> np.ndarray:
    """Points (n, 2) of the closed curve r(t) = mean + amplitude cos(lobes t), offset outward by ``offset``.

    The offset is exact (each point moved along the curve's unit normal), valid while
    ``offset`` is smaller than the curve's smallest concave radius of curvature.
    A lobe points along +x.
    """
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    r = mean_radius + amplitude * np.cos(lobes * t)
    dr = -amplitude * lobes * np.sin(lobes * t)
    x, y = r * np.cos(t), r * np.sin(t)
    dx = dr * np.cos(t) - r * np.sin(t)
    dy = dr * np.sin(t) + r * np.cos(t)
    norm = np.hypot(dx, dy)
    return np.column_stack([x + offset * dy / norm, y - offset * dx / norm])


def lobed_area(mean_radius: float, amplitude: float) -> float:
    """Area enclosed by r = a + b cos(k t): pi (a^2 + b^2 / 2) for any k >= 1 (reference for tests)."""
    return math.pi * (mean_radius**2 + amplitude**2 / 2)


def _lobed_prism(p: EndEffector, height: float, offset: float = 0.0, z0: float = 0.0):
    cq = _cq()
    s = p.shaft
    pts = [tuple(v) for v in lobed_profile(s.mean_radius, s.lobe_amplitude, s.lobes, offset)]
    return (
        cq.Workplane("XY", origin=(0, 0, z0))
        .spline(pts, periodic=True, includeCurrent=False)
        .close()
        .extrude(height)
    )


def _index_rib(p: EndEffector, height: float, grow: float = 0.0, z0: float = 0.0):
    """The index rib: a round rod of ``shaft.index_rib`` (+ 2 ``grow``) centred on lobe 0's tip (+x)."""
    cq = _cq()
    return (
        cq.Workplane("XY", origin=(p.shaft_max_radius, 0, z0))
        .circle(p.shaft.index_rib / 2 + grow)
        .extrude(height)
    )


def _d_profile_prism(diameter: float, across_flat: float, height: float, z0: float = 0.0):
    """A D-shaped prism (round of ``diameter`` with a flat on +x, ``across_flat`` from flat to far side)."""
    cq = _cq()
    r = diameter / 2
    cyl = cq.Workplane("XY", origin=(0, 0, z0)).circle(r).extrude(height)
    flat_x = across_flat - r
    keep = cq.Workplane("XY", origin=(0, 0, z0)).center((flat_x - r - 1) / 2, 0).rect(flat_x + r + 1, 2 * r + 2).extrude(height)
    return cyl.intersect(keep)


# --------------------------------------------------------------------------- printable parts


def tray(p: EndEffector):
    """Sample tray: disc of tray.radius, z in [0, thickness]; pocket 0 on +x; keyed hole (and the index
    rib's groove, on +x) on the axis."""
    cq = _cq()
    t = p.tray
    body = cq.Workplane("XY").circle(p.tray_radius).extrude(t.thickness)
    centres = p.hole_centres()
    body = body.faces(">Z").workplane().pushPoints(centres).hole(p.hole_diameter, t.thickness - t.pocket_floor)
    if t.drain_diameter > 0:
        body = body.faces(">Z").workplane().pushPoints(centres).hole(t.drain_diameter)
    key = _lobed_prism(p, t.thickness + 2, offset=p.shaft.fit_clearance, z0=-1)
    if p.shaft.index_rib > 0:  # the groove for the shaft's index rib, under pocket 0
        key = key.union(_index_rib(p, t.thickness + 2, p.shaft.fit_clearance, z0=-1))
    return body.cut(key)


def shaft(p: EndEffector):
    """Trilobe shaft: lobed prism on the axis, z in [0, shaft_length]; D-bore from the bottom (flat on +x).

    The index rib (``shaft.index_rib``) runs along lobe 0's tip on +x; the tray's groove for it lies
    under pocket 0, so the tray goes on one way only, with pocket 0 under the punch.
    """
    body = _lobed_prism(p, p.shaft_length)
    s = p.shaft
    if s.index_rib > 0:
        body = body.union(_index_rib(p, p.shaft_length))
    bore = _d_profile_prism(s.bore_diameter, s.bore_flat, p.shaft_bore_depth + 1, z0=-1)
    return body.cut(bore)


def bottom_tray(p: EndEffector):
    """Bottom tray: floor top at z = 0 (the tray rests on it), wall up to the lid; two hinge knuckles on -x."""
    cq = _cq()
    b, h = p.bottom_tray, p.hinge
    R = p.bottom_outer_radius
    top = p.z["lid_bottom"]
    floor = cq.Workplane("XY", origin=(0, 0, -b.floor)).circle(R).extrude(b.floor)
    # the bolts' countersinks are drilled into the floor alone, from its top face (z = 0), so that the
    # flat heads sit flush under the tray; drilled after the wall, the ">Z" workplane is the wall's top
    # (cadquery projects the given origin onto that face) and the countersinks landed in the empty dish
    bolts = [(b.bolt_circle / 2 * math.cos(a), b.bolt_circle / 2 * math.sin(a)) for a in np.radians([0, 90, 180, 270])]
    floor = floor.faces(">Z").workplane().pushPoints(bolts).cskHole(b.bolt_clearance, b.countersink, 90, depth=None)
    wall = cq.Workplane("XY", origin=(0, 0, -b.floor)).circle(R).circle(R - b.wall).extrude(top + b.floor)
    body = floor.union(wall)
    body = body.cut(
        cq.Workplane("XY", origin=(0, 0, -b.floor - 1)).circle(p.shaft_outer_radius + b.shaft_clearance).extrude(b.floor + 2)
    )
    xa = p.hinge_axis_x
    # each knuckle's tab runs to the wall's inside at its far edge (so it is joined to the wall along its
    # whole width, whatever the width and the wall's curvature); what reaches into the dish is cut off
    inner = R - b.wall
    y_far = 1.5 * h.knuckle_width + h.gap
    tab_end = -math.sqrt(inner**2 - y_far**2)
    for yc in (-(h.knuckle_width + h.gap), h.knuckle_width + h.gap):
        knuckle = _knuckle(xa, yc, top, h, tab_x_end=tab_end, tab_z=(max(top - 2 * h.knuckle_radius, -b.floor), top))
        body = body.union(knuckle)
    dish = cq.Workplane("XY").circle(inner).extrude(top + 1)
    return body.cut(dish).cut(_pin_hole(p, top))


def _knuckle(xa: float, yc: float, za: float, h, tab_x_end: float, tab_z: tuple[float, float]):
    cq = _cq()
    w = h.knuckle_width
    cyl = cq.Workplane("XZ", origin=(xa, yc + w / 2, za)).circle(h.knuckle_radius).extrude(w)
    z0, z1 = tab_z
    tab = cq.Workplane("XY").box(tab_x_end - xa, w, z1 - z0, centered=False).translate((xa, yc - w / 2, z0))
    return cyl.union(tab)


def _pin_hole(p: EndEffector, za: float):
    cq = _cq()
    h = p.hinge
    span = 3 * h.knuckle_width + 2 * h.gap + 2
    return (
        cq.Workplane("XZ", origin=(p.hinge_axis_x, span / 2, za))
        .circle((h.pin_diameter + h.pin_clearance) / 2)
        .extrude(span)
    )


def lid(p: EndEffector):
    """Lid: disc, z in [0, thickness] (0 = its underside); station hole over pocket 0; middle hinge knuckle."""
    cq = _cq()
    L, h = p.lid, p.hinge
    R = p.bottom_outer_radius
    P = p.pitch_radius
    body = cq.Workplane("XY").circle(R).extrude(L.thickness)
    body = body.faces(">Z").workplane(origin=(0, 0, L.thickness)).center(P, 0).hole(p.hole_diameter)
    pilots = [(P + x, y) for x, y in p.die_screw_points()]
    body = body.faces(">Z").workplane(origin=(0, 0, L.thickness)).pushPoints(pilots).hole(L.screw_pilot, L.pilot_depth)
    # the tab reaches 1 mm into the disc at the knuckle's edges, not only on its middle line
    tab_end = -math.sqrt(R**2 - (h.knuckle_width / 2) ** 2) + 1.0
    knuckle = _knuckle(p.hinge_axis_x, 0.0, 0.0, h, tab_x_end=tab_end, tab_z=(0.0, L.thickness))
    return body.union(knuckle).cut(_pin_hole(p, 0.0))


def die(p: EndEffector):
    """Die / cutting plate: centred on the punch axis, z in [0, thickness]; the leaf lies on its top."""
    cq = _cq()
    d = p.die
    width = 2 * p.bracket_half_width
    body = cq.Workplane("XY").box(p.die_length, width, d.thickness, centered=(True, True, False))
    body = body.faces(">Z").workplane(origin=(0, 0, d.thickness)).hole(p.die_hole_diameter)
    return body.faces(">Z").workplane(origin=(0, 0, d.thickness)).pushPoints(p.die_screw_points()).hole(
        p.bracket.screw_clearance
    )


def punch(p: EndEffector):
    """Punch: cutting face at z = 0 with a conical relief (sharp ring edge), body, stem into the collar."""
    cq = _cq()
    pu = p.punch
    r = p.punch_diameter / 2
    body = cq.Workplane("XY").circle(r).extrude(pu.length)
    stem_len = p.collar.length / 2 - 0.5
    stem = cq.Workplane("XY", origin=(0, 0, pu.length)).circle(p.solenoid.plunger_diameter / 2).extrude(stem_len)
    body = body.union(stem)
    if pu.relief_depth > 0:
        # a truncated cone: a pointed apex meshes into a degenerate fan that is not closed
        cone = cq.Solid.makeCone(r - pu.land, 1.0, pu.relief_depth, pnt=cq.Vector(0, 0, 0), dir=cq.Vector(0, 0, 1))
        body = body.cut(cq.Workplane("XY").add(cone))
    return body


def collar(p: EndEffector):
    """Shaft collar: tube z in [0, length]; the punch stem enters from below, the plunger from above; 2 set screws."""
    cq = _cq()
    c = p.collar
    bore = p.solenoid.plunger_diameter + c.bore_clearance
    body = cq.Workplane("XY").circle(c.outer_diameter / 2).circle(bore / 2).extrude(c.length)
    for zc in (c.length / 4, 3 * c.length / 4):
        screw = cq.Workplane("YZ", origin=(0, 0, zc)).circle(c.set_screw / 2).extrude(c.outer_diameter)
        body = body.cut(screw)
    return body


def bracket(p: EndEffector):
    """Bridge bracket: feet on the die (z = 0 on the punch axis), two uprights, top plate holding the bushing."""
    cq = _cq()
    br = p.bracket
    H = p.bracket_height
    depth = p.die_length
    w2 = br.window / 2
    parts = []
    for sgn in (-1, 1):
        up_y = sgn * (w2 + br.upright / 2)
        parts.append(cq.Workplane("XY").box(depth, br.upright, H, centered=(True, True, False)).translate((0, up_y, 0)))
        # the foot overlaps the upright so that the union is one solid
        foot_y = sgn * (w2 + (br.upright + br.foot) / 2)
        parts.append(
            cq.Workplane("XY").box(depth, br.upright + br.foot, br.plate, centered=(True, True, False)).translate((0, foot_y, 0))
        )
    parts.append(
        cq.Workplane("XY").box(depth, br.window + 2 * br.upright, br.plate, centered=(True, True, False)).translate((0, 0, H - br.plate))
    )
    body = parts[0]
    for other in parts[1:]:
        body = body.union(other)
    body = body.faces(">Z").workplane(origin=(0, 0, H)).hole(p.solenoid.bushing_diameter + br.bushing_clearance)
    screws = cq.Workplane("XY", origin=(0, 0, -1)).pushPoints(p.die_screw_points()).circle(br.screw_clearance / 2).extrude(br.plate + 2)
    return body.cut(screws)


def stepper_mount(p: EndEffector):
    """Stepper mount: round plate z in [0, thickness]; the stepper's face at z = 0, the floor on top."""
    cq = _cq()
    m, st, b = p.stepper_mount, p.stepper, p.bottom_tray
    body = cq.Workplane("XY").circle(m.diameter / 2).extrude(m.thickness)
    centre_r = max(st.boss_diameter / 2 + m.boss_clearance, p.shaft_outer_radius + b.shaft_clearance)
    body = body.cut(cq.Workplane("XY", origin=(0, 0, -1)).circle(centre_r).extrude(m.thickness + 2))
    s = st.hole_spacing / 2
    nema = [(sx * s, sy * s) for sx in (-1, 1) for sy in (-1, 1)]
    body = body.faces(">Z").workplane(origin=(0, 0, m.thickness)).pushPoints(nema).cboreHole(
        m.screw_clearance, m.counterbore_diameter, m.counterbore_depth
    )
    bolts = [(b.bolt_circle / 2 * math.cos(a), b.bolt_circle / 2 * math.sin(a)) for a in np.radians([0, 90, 180, 270])]
    return body.faces(">Z").workplane(origin=(0, 0, m.thickness)).pushPoints(bolts).hole(b.bolt_clearance)


# --------------------------------------------------------------------------- bought parts


def solenoid(p: EndEffector):
    """Solenoid body (bought): mounting face at z = 0, body above, bushing and retracted plunger below."""
    cq = _cq()
    s = p.solenoid
    body = cq.Workplane("XY").circle(s.body_diameter / 2).extrude(s.body_length)
    bushing = cq.Workplane("XY", origin=(0, 0, -s.bushing_length)).circle(s.bushing_diameter / 2).extrude(s.bushing_length)
    plunger = (
        cq.Workplane("XY", origin=(0, 0, -s.bushing_length - s.plunger_extension))
        .circle(s.plunger_diameter / 2)
        .extrude(s.plunger_extension)
    )
    return body.union(bushing).union(plunger)


def stepper(p: EndEffector):
    """Nema 17 body (bought): face at z = 0, body below, pilot boss and D-shaft (flat on +x) above."""
    cq = _cq()
    st = p.stepper
    body = cq.Workplane("XY").box(st.face, st.face, st.body_length, centered=(True, True, False)).translate(
        (0, 0, -st.body_length)
    )
    body = body.edges("|Z").chamfer(3.0)
    s = st.hole_spacing / 2
    holes = [(sx * s, sy * s) for sx in (-1, 1) for sy in (-1, 1)]
    body = body.faces(">Z").workplane(origin=(0, 0, 0)).pushPoints(holes).hole(2.5, 4.5)
    boss = cq.Workplane("XY").circle(st.boss_diameter / 2).extrude(st.boss_height)
    shaft_ = _d_profile_prism(st.shaft_diameter, st.shaft_flat, st.shaft_length)
    return body.union(boss).union(shaft_)


BUILDERS: dict[str, Callable] = {
    "tray": tray,
    "shaft": shaft,
    "bottom_tray": bottom_tray,
    "lid": lid,
    "die": die,
    "punch": punch,
    "collar": collar,
    "bracket": bracket,
    "stepper_mount": stepper_mount,
    "solenoid": solenoid,
    "stepper": stepper,
}
PRINTABLE: tuple[str, ...] = ("tray", "shaft", "bottom_tray", "lid", "die", "punch", "collar", "bracket", "stepper_mount")
BOUGHT: tuple[str, ...] = ("solenoid", "stepper")
TITLES = {
    "tray": "sample tray",
    "shaft": "trilobe shaft",
    "bottom_tray": "bottom tray",
    "lid": "hinged lid",
    "die": "die / cutting plate",
    "punch": "punch",
    "collar": "shaft collar",
    "bracket": "solenoid bracket",
    "stepper_mount": "stepper mount",
    "solenoid": "solenoid (bought)",
    "stepper": "Nema 17 (bought)",
}


def bbox(shape):
    """Exact bounding box (cadquery BoundBox) of a Shape, from its geometry only.

    cadquery's ``Shape.BoundingBox()`` uses a triangulation when the shape carries one (after an STL
    export or a render), which inflates the box by the mesh's deflection; this never does.
    """
    import cadquery as cq
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape.wrapped, box, False, False)
    return cq.occ_impl.geom.BoundBox(box)


@functools.lru_cache(maxsize=128)
def _build_cached(name: str, params: EndEffector):
    return BUILDERS[name](params)


def build(name: str, params: EndEffector):
    """The part ``name`` (a key of :data:`BUILDERS`) for ``params``, cached."""
    if name not in BUILDERS:
        raise InvalidParameter(f"unknown part {name!r}; parts: {', '.join(BUILDERS)}")
    return _build_cached(name, params)


def solid(name: str, params: EndEffector):
    """The part as one cadquery Solid (a Compound only if a builder left several pieces)."""
    return _solid_cached(name, params)


@functools.lru_cache(maxsize=128)
def _solid_cached(name: str, params: EndEffector):
    cq = _cq()
    wp = build(name, params)
    solids = [s for v in wp.vals() for s in (v.Solids() if hasattr(v, "Solids") else [])]
    if len(solids) == 1:
        return solids[0]
    return cq.Compound.makeCompound(solids)
