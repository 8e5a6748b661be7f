"""Requirement checks measured on the geometry (thesis 2.1 a-h, Eq. 2.2).

Nothing here echoes a parameter back as a result: the hole count and diameter
come from the tray solid's cylindrical faces, the envelope from the located
solids' bounding box, the mass from each solid's volume and surface area.

Mass model of a printed part (documented in docs/cad.md): a solid skin of
``material.shell_mm`` over the surface (area x shell, capped at the volume) plus
the interior at ``material.infill``, times the filament density (PLA 1.24 g/cm^3):
``m = rho (min(V, A s) + infill max(0, V - A s))``.  Bought parts use their
catalogue masses; screws, nuts and the hinge pin are one allowance.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from leafkit.cad import assembly as _assembly
from leafkit.cad.params import EndEffector
from leafkit.cad.parts import BOUGHT, BUILDERS, PRINTABLE, bbox, solid
from leafkit.errors import InvalidParameter

THESIS_TRAY_RADIUS_MM = 100.0
THESIS_TRAY_SHAFT_MASS_KG = 0.71
ENVELOPE_LIMIT_MM = 200.0
MASS_LIMIT_KG = 2.0
LEAF_EDGE_LIMIT_MM = 25.0


# --------------------------------------------------------------------------- mass


def printed_mass_kg(volume_mm3: float, area_mm2: float, material) -> float:
    """Mass of a printed part, kg, from its volume and surface area (skin + infill model above)."""
    skin = min(volume_mm3, area_mm2 * material.shell_mm)
    effective = skin + material.infill * max(0.0, volume_mm3 - skin)
    return effective * 1e-3 * material.density_g_cm3 * 1e-3  # mm^3 -> cm^3 -> g -> kg


def part_report(name: str, p: EndEffector) -> dict[str, Any]:
    """Volume, area, mass and bounding box of one part, measured on its solid."""
    s = solid(name, p)
    bb = bbox(s)
    vol, area = float(s.Volume()), float(s.Area())
    printable = name in PRINTABLE
    if printable:
        mass = printed_mass_kg(vol, area, p.material)
    else:
        mass = p.solenoid.mass_kg if name == "solenoid" else p.stepper.mass_kg
    return {
        "printable": printable,
        "valid": bool(s.isValid()),
        "solids": len(s.Solids()),
        "volume_mm3": vol,
        "area_mm2": area,
        "mass_kg": float(mass),
        "bbox_mm": [bb.xlen, bb.ylen, bb.zlen],
        "bbox_min_mm": [bb.xmin, bb.ymin, bb.zmin],
        "bbox_max_mm": [bb.xmax, bb.ymax, bb.zmax],
    }


# --------------------------------------------------------------------------- measuring features


def cylinders(shape, with_span: bool = False) -> list[tuple]:
    """Every cylindrical face of ``shape`` as (radius, axis point (3,), unit direction (3,)), and with
    ``with_span`` the angle the face spans about its axis (rad; 2 pi for a whole round face) fourth."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepTools import BRepTools
    from OCP.GeomAbs import GeomAbs_Cylinder

    out = []
    for face in shape.Faces():
        surf = BRepAdaptor_Surface(face.wrapped)
        if surf.GetType() != GeomAbs_Cylinder:
            continue
        cyl = surf.Cylinder()
        loc, d = cyl.Axis().Location(), cyl.Axis().Direction()
        row = (cyl.Radius(), np.array([loc.X(), loc.Y(), loc.Z()]), np.array([d.X(), d.Y(), d.Z()]))
        if with_span:
            umin, umax, _, _ = BRepTools.UVBounds_s(face.wrapped)
            row = (*row, umax - umin)
        out.append(row)
    return out


def measure_holes(tray_shape, min_offset_mm: float = 1.0) -> dict[str, Any]:
    """Pockets of a tray measured from its vertical cylindrical faces off the axis.

    Faces sharing an axis (a pocket's wall and its drain hole) are one pocket, whose diameter
    is the largest.  Only whole round holes count: the faces of the largest radius must go all
    the way round (the index rib's groove, a part-circle cut into the keyed hole, is not a pocket).
    Returns count, diameters, centres (x, y), pitch radii and the thinnest wall between angular
    neighbours, all in mm.
    """
    found: list[list[float]] = []  # [radius, x, y, angle spanned at that radius] per axis
    for r, loc, d, span in cylinders(tray_shape, with_span=True):
        if abs(abs(d[2]) - 1.0) > 1e-6:
            continue  # not a vertical axis
        x, y = float(loc[0]), float(loc[1])
        # a vertical axis is fixed by its (x, y); faces of one pocket share it to well under 0.01 mm
        if math.hypot(x, y) < min_offset_mm:
            continue
        for g in found:
            if math.hypot(g[1] - x, g[2] - y) < 0.01:
                if r > g[0] + 1e-9:
                    g[0], g[3] = r, span
                elif abs(r - g[0]) <= 1e-9:
                    g[3] += span
                break
        else:
            found.append([r, x, y, span])
    groups = [g[:3] for g in found if g[3] >= 2 * math.pi - 1e-6]
    if not groups:
        return {"count": 0, "diameters_mm": [], "centres_mm": [], "pitch_radii_mm": [], "min_wall_mm": None}
    vals = np.array(groups)
    centres = vals[:, 1:]
    diam = 2 * vals[:, 0]
    order = np.argsort(np.arctan2(centres[:, 1], centres[:, 0]))
    centres, diam = centres[order], diam[order]
    if len(centres) > 1:
        nxt = np.roll(np.arange(len(centres)), -1)
        walls = np.linalg.norm(centres - centres[nxt], axis=1) - (diam + diam[nxt]) / 2
        min_wall = float(walls.min())
    else:
        min_wall = None
    return {
        "count": int(len(centres)),
        "diameters_mm": diam.tolist(),
        "centres_mm": centres.tolist(),
        "pitch_radii_mm": np.hypot(centres[:, 0], centres[:, 1]).tolist(),
        "min_wall_mm": min_wall,
    }


def punch_axis(p: EndEffector) -> tuple[float, np.ndarray]:
    """(diameter, axis (x, y)) of the punch's cutting body, measured on the located punch."""
    shape = _assembly.located(p, ["punch"])["punch"]
    r, loc, _ = max(cylinders(shape), key=lambda c: c[0])
    return 2 * r, loc[:2]


def _box(x0, x1, y0, y1, z0, z1):
    import cadquery as cq

    return cq.Solid.makeBox(x1 - x0, y1 - y0, z1 - z0, pnt=cq.Vector(x0, y0, z0))


def leaf_slot_clear(p: EndEffector) -> float:
    """Volume (mm^3) of solid in the leaf's path: the slot between die and punch, sample-wide,
    from the punch axis out past the envelope along +x.  Zero when a leaf can slide in from outside."""
    z = p.z
    P = p.pitch_radius
    half = p.sample.diameter / 2
    slot = _box(P, P + 300.0, -half, half, z["die_top"] + 0.05, z["punch_tip"] - 0.05)
    return float(sum(slot.intersect(s).Volume() for s in _assembly.located(p).values()))


def tray_lift_clear(p: EndEffector, steps: int = 3) -> float:
    """Largest overlap (mm^3) of the tray with the shaft and bottom tray while it is lifted straight
    up off the shaft (lid open).  Zero means the tray comes out without tools (requirement h)."""
    import cadquery as cq

    tray = _assembly.located(p, ["tray"])["tray"]
    others = [s for n, s in _assembly.located(p, ["shaft", "bottom_tray"]).items()]
    worst = 0.0
    lift = p.shaft_length + 1.0
    for k in range(1, steps + 1):
        moved = tray.moved(cq.Location(cq.Vector(0, 0, lift * k / steps)))
        bb = bbox(moved)
        for o in others:
            ob = bbox(o)
            if ob.zmax <= bb.zmin or bb.zmax <= ob.zmin:
                continue
            worst = max(worst, float(moved.intersect(o).Volume()))
    return worst


LID_GROUP = ("lid", "die", "bracket", "punch", "collar", "solenoid")  # what swings open with the lid


def lid_open_clear(p: EndEffector, degrees: float = 95.0) -> float:
    """Largest overlap (mm^3) of the lid and everything it carries with the rest, once swung open by
    ``degrees`` about the hinge pin.  Zero means the lid opens clear and the tray can come out."""
    import cadquery as cq

    axis_pt = cq.Vector(p.hinge_axis_x, 0.0, p.z["lid_bottom"])
    moving = [s.rotate(axis_pt, axis_pt + cq.Vector(0, -1, 0), degrees) for s in _assembly.located(p, LID_GROUP).values()]
    static = [s for n, s in _assembly.located(p).items() if n not in LID_GROUP]
    worst = 0.0
    for m in moving:
        mb = bbox(m)
        for s in static:
            sb = bbox(s)
            if mb.xmax <= sb.xmin or sb.xmax <= mb.xmin or mb.zmax <= sb.zmin or sb.zmax <= mb.zmin:
                continue
            worst = max(worst, float(m.intersect(s).Volume()))
    return worst


def hinge_offset(p: EndEffector) -> float:
    """Distance (mm) between the lid's and the bottom tray's pin-hole axes (0 = one hinge line)."""
    r_pin = (p.hinge.pin_diameter + p.hinge.pin_clearance) / 2

    def axes(name):
        shape = _assembly.located(p, [name])[name]
        return [(loc, d) for r, loc, d in cylinders(shape) if abs(r - r_pin) < 1e-6 and abs(abs(d[1]) - 1) < 1e-6]

    lid, bottom = axes("lid"), axes("bottom_tray")
    if not lid or not bottom:
        return math.inf
    # both axes run along y: compare their (x, z)
    return float(min(np.hypot(a[0] - b[0], a[2] - b[2]) for a, _ in lid for b, _ in bottom))


def pockets_covered(p: EndEffector, holes: dict[str, Any]) -> int:
    """How many pockets the lid's underside closes completely (all but the one under the punch, when
    isolated): the pocket's disc, 0.5 mm thick, at the lid's underside must lie wholly in the lid."""
    import cadquery as cq

    lid = _assembly.located(p, ["lid"])["lid"]
    z0 = p.z["lid_bottom"]
    z1 = z0 + min(0.5, p.lid.thickness - p.lid.pilot_depth)
    covered = 0
    for (x, y), d in zip(holes["centres_mm"], holes["diameters_mm"]):
        cyl = cq.Solid.makeCylinder(d / 2, z1 - z0, pnt=cq.Vector(x, y, z0))
        if lid.intersect(cyl).Volume() >= 0.999 * cyl.Volume():
            covered += 1
    return covered


def tray_keying(p: EndEffector, holes: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ways the tray goes onto the shaft, and whether each puts a pocket under the punch.

    The tray is turned about the axis by every symmetry of the lobed profile (360/lobes); a turn
    where it still slides over the located shaft (overlap < 0.001 mm^3) is a way it can be put on.
    With ``tray.holes`` not a multiple of ``shaft.lobes`` (20 and 3) only one of those turns lines a
    pocket up with the punch; the index rib leaves that one alone.  Pockets and the punch axis are
    measured on the solids.
    """
    import cadquery as cq

    loc = _assembly.located(p, ["tray", "shaft"])
    tray, shaft = loc["tray"], loc["shaft"]
    if holes is None:  # the tray's assembly place is on the axis, as it is built: the same pockets
        holes = measure_holes(tray)
    _, punch_xy = punch_axis(p)
    centres = np.array(holes["centres_mm"]) if holes["count"] else np.zeros((0, 2))
    k = p.shaft.lobes
    ways = []
    for j in range(k):
        deg = 360.0 * j / k
        turned = tray.rotate(cq.Vector(0, 0, 0), cq.Vector(0, 0, 1), deg) if j else tray
        if float(turned.intersect(shaft).Volume()) >= 1e-3:
            continue
        a = math.radians(deg)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        off = float(np.min(np.linalg.norm(centres @ rot.T - punch_xy, axis=1))) if len(centres) else math.inf
        ways.append({"turn_deg": deg, "pocket_offset_mm": off, "aligned": off < 1e-6})
    if not ways:
        note = "the tray does not go onto the shaft"
    elif not all(w["aligned"] for w in ways):
        note = "turned some ways no pocket is under the punch"
    elif len(ways) > 1:
        note = "more than one way: which pocket is first depends on how the tray went on"
    else:
        note = ""
    return {"ways": len(ways), "turns": ways, "ok": not note, "note": note}


PLUNGING = ("punch", "collar")  # what the solenoid's stroke moves
STRUCK = ("die", "lid", "tray", "bracket", "bottom_tray", "shaft")


def stroke_report(p: EndEffector) -> dict[str, Any]:
    """The punch and collar at the end of the solenoid's stroke: overlaps with the fixed parts (mm^3)
    and how far the punch's tip reaches below the tray's top (mm; > 0: the disc is pushed into the pocket)."""
    import cadquery as cq

    down = cq.Location(cq.Vector(0, 0, -p.solenoid.stroke))
    moved = {n: s.moved(down) for n, s in _assembly.located(p, PLUNGING).items()}
    fixed = _assembly.located(p, STRUCK)
    clashes = [{"a": a, "b": b, "volume_mm3": v} for a, b, v in _assembly.overlaps(moved, fixed, 1e-3)]
    reach = bbox(fixed["tray"]).zmax - bbox(moved["punch"]).zmin
    return {"interferences": clashes, "punch_reach_mm": float(reach), "ok": not clashes and reach > 0}


# --------------------------------------------------------------------------- the tray-radius tension


def tray_radius_study(p: EndEffector, radii_mm=None) -> list[dict[str, Any]]:
    """For each tray radius: can the holes fit (and why not), the wall between holes, the envelope
    estimated from the parameters and whether it meets requirement f."""
    if radii_mm is None:
        lo = math.floor(p.smallest_tray_radius()) - 4
        radii_mm = np.arange(lo, 106.0, 1.0)
    out = []
    for r in radii_mm:
        q = p.with_overrides({"tray.radius": float(r)}, validate=False)
        try:
            q.validate()
            reason = ""
        except InvalidParameter as exc:
            reason = str(exc)
        env = q.envelope_estimate()
        out.append(
            {
                "radius_mm": float(r),
                "feasible": not reason,
                "reason": reason,
                "pitch_radius_mm": q.pitch_radius,
                "hole_gap_mm": q.hole_gap,
                "envelope_mm": list(env),
                "f_ok": max(env) < ENVELOPE_LIMIT_MM,
            }
        )
    return out


# --------------------------------------------------------------------------- the report


#: the thesis's requirement b, a 20 mm sample
THESIS_SAMPLE_DIAMETER_MM = 20.0


def firmware_max_holes() -> int:
    """The most holes the firmware and the sample log drive (a 32-bit mask of used holes)."""
    from leafkit.device.samplelog import MAX_HOLES

    return MAX_HOLES


def firmware_limit_note(holes: int) -> str:
    return (f"{holes} holes: the firmware and the sample log drive at most {firmware_max_holes()} "
            "(a 32-bit mask of used holes; firmware/end_effector/ee_config.h)")


def _requirement_texts() -> dict[str, str]:
    try:
        from leafkit import sizing

        df = sizing.load_requirements()
        return {str(k): str(v) for k, v in df["text"].items()}
    except Exception:  # noqa: BLE001 - the texts are decoration; the checks stand without them
        return {}


def check(p: EndEffector, *, interference: bool = True) -> dict[str, Any]:
    """Measure every part and the assembly; check requirements b, c, e-h (a and d as far as the
    geometry shows them) and the Eq. 2.2 torque.  Returns a JSON-ready dict (mm, kg, N m)."""
    from leafkit import sizing

    parts = {n: part_report(n, p) for n in BUILDERS}
    lo, hi = _assembly.bounding_box(p)
    envelope = [h - lo_ for lo_, h in zip(lo, hi)]
    printed = sum(r["mass_kg"] for n, r in parts.items() if r["printable"])
    bought = sum(parts[n]["mass_kg"] for n in BOUGHT)
    total = printed + bought + p.hardware.mass_kg

    holes = measure_holes(solid("tray", p))
    hole_d = float(np.mean(holes["diameters_mm"])) if holes["count"] else 0.0
    punch_d, punch_xy = punch_axis(p)
    centres = np.array(holes["centres_mm"]) if holes["count"] else np.zeros((0, 2))
    coax = float(np.min(np.linalg.norm(centres - punch_xy, axis=1))) if len(centres) else math.inf
    slot = leaf_slot_clear(p)
    lift = tray_lift_clear(p)
    hinge = hinge_offset(p)
    lid_open = lid_open_clear(p)
    covered = pockets_covered(p, holes) if holes["count"] else 0
    clashes = _assembly.interferences(p) if interference else None
    keying = tray_keying(p, holes)
    stroke = stroke_report(p)
    broken = [n for n, r in parts.items() if r["solids"] != 1 or not r["valid"]]

    # Eq. 2.2 with the modelled tray + shaft, beside the thesis's own figures
    mat_full = type(p.material)(**{**p.material.__dict__, "infill": 1.0})
    ts_mass = parts["tray"]["mass_kg"] + parts["shaft"]["mass_kg"]
    ts_mass_solid = sum(printed_mass_kg(parts[n]["volume_mm3"], parts[n]["area_mm2"], mat_full) for n in ("tray", "shaft"))
    radius_m = p.tray_radius * 1e-3
    torque = {
        "friction": sizing.FRICTION_PLA,
        "tray_shaft_mass_kg": ts_mass,
        "tray_shaft_mass_solid_kg": ts_mass_solid,
        "thesis_mass_kg": THESIS_TRAY_SHAFT_MASS_KG,
        "radius_m": radius_m,
        "torque_Nm": sizing.tray_torque(sizing.FRICTION_PLA, ts_mass, radius_m),
        "torque_solid_Nm": sizing.tray_torque(sizing.FRICTION_PLA, ts_mass_solid, radius_m),
        "thesis_torque_Nm": sizing.tray_torque(sizing.FRICTION_PLA, THESIS_TRAY_SHAFT_MASS_KG, THESIS_TRAY_RADIUS_MM * 1e-3),
        "thesis_reported_torque_Nm": sizing.THESIS["tray_torque_Nm"],
        "stepper_torque_Nm": sizing.THESIS["stepper_torque_Nm"],
    }
    torque["stepper_margin"] = torque["stepper_torque_Nm"] / max(torque["torque_solid_Nm"], 1e-12)
    try:
        idx = sizing.stepper_indexing(holes["count"], p.stepper.step_angle_deg)
        indexing = {"ok": True, "degrees_per_sample": idx.degrees_per_sample, "steps_per_sample": idx.steps_per_sample, "note": ""}
    except InvalidParameter as exc:
        indexing = {"ok": False, "degrees_per_sample": 360.0 / max(holes["count"], 1), "steps_per_sample": None, "note": str(exc)}
    if holes["count"] > firmware_max_holes():
        indexing["ok"] = False
        indexing["note"] = "; ".join(filter(None, [indexing["note"], firmware_limit_note(holes["count"])]))

    thesis_r = p.with_overrides({"tray.radius": THESIS_TRAY_RADIUS_MM}, validate=False)
    thesis_env = thesis_r.envelope_estimate()
    radius = {
        "radius_mm": p.tray_radius,
        "smallest_mm": p.smallest_tray_radius(),
        "pitch_radius_mm": p.pitch_radius,
        "thesis_radius_mm": THESIS_TRAY_RADIUS_MM,
        "thesis_envelope_mm": list(thesis_env),
        "thesis_f_ok": max(thesis_env) < ENVELOPE_LIMIT_MM,
    }

    texts = _requirement_texts()
    slot_ok = slot < 1e-6
    reqs = {
        "a": {
            "ok": slot_ok,
            "figure": p.sample.diameter / 2 if slot_ok else None,
            "limit": f"< {LEAF_EDGE_LIMIT_MM:g} mm",
            "how": "leaf slot between die and punch is open to the outside (solid in the slot: "
            f"{slot:.2f} mm^3), so the sample centre can be one sample radius from the leaf's edge; "
            "where on the leaf the punch lands is the grasp point of notebook 05 (fusion), not geometry",
        },
        "b": {
            # against the design's own sample diameter: 20 mm is the thesis's, another is a maker's choice
            "ok": abs(punch_d - p.sample.diameter) < 1e-6 and hole_d > punch_d,
            "figure": punch_d,
            "limit": f"== {p.sample.diameter:g} mm" + ("" if p.sample.diameter == THESIS_SAMPLE_DIAMETER_MM
                                                      else f" (sample.diameter; the thesis asks {THESIS_SAMPLE_DIAMETER_MM:g} mm)"),
            "how": f"punch diameter measured on the punch; pockets measured {hole_d:.2f} mm",
        },
        "c": {"ok": holes["count"] >= 20, "figure": holes["count"], "limit": ">= 20 samples", "how": "pockets counted on the tray solid"},
        "d": {
            "ok": None,
            "figure": None,
            "limit": "<= 90 deg",
            "how": "not a geometric property: the solenoid mounts in any orientation (thesis 2.2.1); the angle to turn "
                   "to is the leaf's rolling angle (notebook 05, fusion)",
        },
        "e": {
            "ok": bool(holes["count"] and holes["min_wall_mm"] is not None and holes["min_wall_mm"] >= p.tray.min_wall - 1e-6
                       and covered == holes["count"] - 1),
            "figure": holes["min_wall_mm"],
            "limit": f">= {p.tray.min_wall:g} mm wall, lid over every pocket but the punch's",
            "how": f"thinnest wall between pockets, measured; lid covers {covered} of {holes['count']} pockets; "
            "time + GPS labels: 07_end_effector_control",
        },
        "f": {
            "ok": max(envelope) < ENVELOPE_LIMIT_MM,
            "figure": envelope,
            "limit": f"< {ENVELOPE_LIMIT_MM:g} mm each way",
            "how": "bounding box of every located part, bought parts included",
        },
        "g": {
            "ok": total < MASS_LIMIT_KG,
            "figure": total,
            "limit": f"< {MASS_LIMIT_KG:g} kg",
            "how": f"printed {printed:.3f} kg (infill {p.material.infill:g}) + bought {bought:.3f} kg + hardware "
            f"{p.hardware.mass_kg:.3f} kg",
        },
        "h": {
            "ok": lift < 1e-6 and hinge < 1e-6 and lid_open < 1e-6,
            "figure": lift + lid_open,
            "limit": "lid opens, tray lifts out",
            "how": f"lid and bottom-tray pin axes {hinge:.3f} mm apart; overlap with the lid (and the punch on it) "
            f"swung open 95 deg {lid_open:.3f} mm^3; overlap while lifting the tray off the shaft {lift:.3f} mm^3",
        },
    }
    for k, r in reqs.items():
        r["text"] = texts.get(k, "")
    return {
        "units": {"length": "mm", "volume": "mm^3", "mass": "kg", "torque": "N m"},
        "params_digest": p.digest(),
        "parts": parts,
        "envelope_mm": envelope,
        "envelope_estimate_mm": list(p.envelope_estimate()),
        "mass_kg": total,
        "mass_breakdown_kg": {"printed": printed, "bought": bought, "hardware": p.hardware.mass_kg},
        "tray_holes": holes["count"],
        "hole_diameter_mm": hole_d,
        "hole_min_wall_mm": holes["min_wall_mm"],
        "hole_pitch_radius_mm": float(np.mean(holes["pitch_radii_mm"])) if holes["count"] else None,
        "punch_diameter_mm": punch_d,
        "punch_to_hole_offset_mm": coax,
        "tray_radius": radius,
        "torque": torque,
        "indexing": indexing,
        "interferences": None if clashes is None else [{"a": a, "b": b, "volume_mm3": v} for a, b, v in clashes],
        "tray_keying": keying,
        "stroke": stroke,
        "broken_parts": broken,
        "requirements": reqs,
        "ok": all(r["ok"] for r in reqs.values() if r["ok"] is not None)
        and (not clashes)
        and coax < 1e-6
        and keying["ok"]
        and stroke["ok"]
        and not broken,
    }


def _mm(v) -> str:
    return "-" if v is None else f"{v:.2f} mm"


def format_report(rep: dict[str, Any]) -> str:
    """A human-readable table of :func:`check`'s report."""
    lines = [f"{'part':<14}{'volume cm3':>11}{'mass kg':>9}  bbox mm (x y z)"]
    for n, r in rep["parts"].items():
        bb = " x ".join(f"{v:.1f}" for v in r["bbox_mm"])
        tag = "" if r["printable"] else " (bought)"
        lines.append(f"{n:<14}{r['volume_mm3'] / 1e3:>11.1f}{r['mass_kg']:>9.3f}  {bb}{tag}")
    env = " x ".join(f"{v:.1f}" for v in rep["envelope_mm"])
    lines += [
        "",
        f"envelope: {env} mm   mass: {rep['mass_kg']:.3f} kg",
        f"tray: {rep['tray_holes']} pockets of {rep['hole_diameter_mm']:.2f} mm measured, thinnest wall "
        f"{_mm(rep['hole_min_wall_mm'])}; punch {rep['punch_diameter_mm']:.2f} mm, {rep['punch_to_hole_offset_mm']:.3f} mm off pocket 0",
    ]
    t = rep["torque"]
    lines.append(
        f"Eq 2.2: tray+shaft {t['tray_shaft_mass_kg']:.3f} kg (solid {t['tray_shaft_mass_solid_kg']:.3f}, thesis "
        f"{t['thesis_mass_kg']:.2f}) at r = {t['radius_m']:.3f} m -> {t['torque_Nm']:.4f} N m (solid {t['torque_solid_Nm']:.4f}; "
        f"thesis inputs {t['thesis_torque_Nm']:.3f}); stepper {t['stepper_torque_Nm']:.2f} N m"
    )
    tr = rep["tray_radius"]
    tenv = " x ".join(f"{v:.1f}" for v in tr["thesis_envelope_mm"])
    lines.append(
        f"tray radius {tr['radius_mm']:.1f} mm (smallest that fits: {tr['smallest_mm']:.2f} mm); the thesis's "
        f"{tr['thesis_radius_mm']:.0f} mm gives {tenv} mm -> f {'ok' if tr['thesis_f_ok'] else 'FAILS'}"
    )
    ix = rep["indexing"]
    lines.append(
        f"indexing: {ix['degrees_per_sample']:.2f} deg per sample = "
        + (f"{ix['steps_per_sample']} full steps" if ix["ok"] else f"not whole steps ({ix['note']})")
    )
    kw = rep["tray_keying"]
    turns = ", ".join(f"{w['turn_deg']:.0f} deg ({'pocket under the punch' if w['aligned'] else 'no pocket under the punch'})"
                      for w in kw["turns"])
    lines.append(f"tray keying: goes onto the shaft {kw['ways']} way(s): {turns or 'none'} -> "
                 + ("ok" if kw["ok"] else f"NOT ok ({kw['note']})"))
    st = rep["stroke"]
    hits = ", ".join(f"{c['a']}/{c['b']} {c['volume_mm3']:.1f} mm3" for c in st["interferences"]) or "no clash"
    lines.append(f"full stroke: punch tip {st['punch_reach_mm']:.2f} mm into the pocket, {hits} -> {'ok' if st['ok'] else 'NOT ok'}")
    if rep["broken_parts"]:
        lines.append("parts not one valid solid: " + ", ".join(rep["broken_parts"]))
    if rep["interferences"] is not None:
        lines.append("interferences: " + (", ".join(f"{c['a']}/{c['b']} {c['volume_mm3']:.1f} mm3" for c in rep["interferences"]) or "none"))
    lines += ["", "requirement  ok    figure"]
    for k, r in rep["requirements"].items():
        ok = {True: "yes", False: "NO", None: "-"}[r["ok"]]
        fig = r["figure"]
        if isinstance(fig, list):
            fig = " x ".join(f"{v:.1f}" for v in fig)
        elif isinstance(fig, float):
            fig = f"{fig:.3f}"
        lines.append(f"  {k}          {ok:<5} {fig}  ({r['limit']}; {r['how']})")
    lines.append(f"\nall checks: {'ok' if rep['ok'] else 'NOT ok'}")
    return "\n".join(lines)
