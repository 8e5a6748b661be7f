"""The end effector assembled: where each part sits, the cadquery Assembly, an exploded layout, clashes.

Frame: z up, origin on the tray axis at the top of the bottom tray's floor;
the punch is over pocket 0 on +x; the hinge on -x (see :mod:`leafkit.cad.params`).
"""

from __future__ import annotations

import functools
import itertools

from leafkit.cad.params import EndEffector
from leafkit.cad.parts import BUILDERS, bbox, solid

# Colours (r, g, b) for the assembly and renders.
COLORS: dict[str, tuple[float, float, float]] = {
    "tray": (0.96, 0.80, 0.26),
    "shaft": (0.85, 0.33, 0.10),
    "bottom_tray": (0.35, 0.55, 0.80),
    "lid": (0.60, 0.78, 0.92),
    "die": (0.62, 0.45, 0.30),  # every part a colour of its own: the figures' legends tell them apart
    "punch": (0.75, 0.75, 0.78),
    "collar": (0.10, 0.62, 0.68),
    "bracket": (0.45, 0.70, 0.45),
    "stepper_mount": (0.50, 0.42, 0.70),
    "solenoid": (0.25, 0.25, 0.28),
    "stepper": (0.18, 0.18, 0.20),
}

# Exploded view: each part moved along z by (its stack level x the step).
EXPLODE_LEVEL = {
    "stepper": -2.0,
    "stepper_mount": -1.0,
    "bottom_tray": 0.0,
    "shaft": 1.0,
    "tray": 1.8,
    "lid": 2.8,
    "die": 3.4,
    "bracket": 4.0,
    "punch": 4.0,
    "collar": 4.0,
    "solenoid": 4.8,
}

STORAGE = ("stepper", "stepper_mount", "bottom_tray", "shaft", "tray", "lid")  # Fig 2.3
PUNCH_MECHANISM = ("die", "bracket", "punch", "collar", "solenoid")  # Fig 2.2


def placements(p: EndEffector) -> dict[str, tuple[float, float, float]]:
    """Translation (x, y, z) in mm that takes each part from its own frame into the assembly."""
    z = p.z
    P = p.pitch_radius
    return {
        "stepper": (0.0, 0.0, z["stepper_face"]),
        "stepper_mount": (0.0, 0.0, z["stepper_face"]),
        "bottom_tray": (0.0, 0.0, 0.0),
        "shaft": (0.0, 0.0, z["shaft_bottom"]),
        "tray": (0.0, 0.0, 0.0),
        "lid": (0.0, 0.0, z["lid_bottom"]),
        "die": (P, 0.0, z["lid_top"]),
        "bracket": (P, 0.0, z["die_top"]),
        "punch": (P, 0.0, z["punch_tip"]),
        "collar": (P, 0.0, z["collar_bottom"]),
        "solenoid": (P, 0.0, z["solenoid_bottom"]),
    }


def located(p: EndEffector, names=None, explode: float = 0.0) -> dict:
    """Each part's Solid moved into the assembly (``explode`` mm per stack level, 0 = assembled)."""
    return {n: _located(n, p, explode) for n in (names or BUILDERS)}


@functools.lru_cache(maxsize=256)
def _located(name: str, p: EndEffector, explode: float):
    import cadquery as cq

    x, y, z = placements(p)[name]
    z += explode * EXPLODE_LEVEL[name]
    return solid(name, p).moved(cq.Location(cq.Vector(x, y, z)))


def assembly(p: EndEffector, explode: float = 0.0):
    """A ``cadquery.Assembly`` named "end_effector" with every part located and coloured."""
    import cadquery as cq

    assy = cq.Assembly(name="end_effector")
    for name in BUILDERS:
        x, y, z = placements(p)[name]
        z += explode * EXPLODE_LEVEL[name]
        assy.add(solid(name, p), name=name, loc=cq.Location(cq.Vector(x, y, z)), color=cq.Color(*COLORS[name]))
    return assy


def bounding_box(p: EndEffector, names=None) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """((xmin, ymin, zmin), (xmax, ymax, zmax)) of the located parts, mm, measured on the solids."""
    import cadquery as cq

    comp = cq.Compound.makeCompound(list(located(p, names).values()))
    bb = bbox(comp)
    return (bb.xmin, bb.ymin, bb.zmin), (bb.xmax, bb.ymax, bb.zmax)


def interferences(p: EndEffector, tolerance_mm3: float = 1.0) -> list[tuple[str, str, float]]:
    """Pairs of parts whose solids overlap by more than ``tolerance_mm3``: [(a, b, volume_mm3), ...].

    Parts that only touch (the tray on the floor, the die on the lid) share faces, whose common
    volume is zero.  Bounding boxes are compared first so that only nearby pairs are intersected.
    """
    solids = located(p)
    return overlaps(solids, solids, tolerance_mm3)


def overlaps(first: dict, second: dict, tolerance_mm3: float) -> list[tuple[str, str, float]]:
    """(a, b, volume_mm3) for each pair of a solid of ``first`` and one of ``second`` (name -> solid)
    that overlap by more than ``tolerance_mm3``; each pair once, a solid never with itself.
    Bounding boxes are compared first, so that only nearby pairs are intersected."""
    boxes = {id(s): bbox(s) for s in (*first.values(), *second.values())}
    out, seen = [], set()
    for (a, sa), (b, sb) in itertools.product(first.items(), second.items()):
        if sa is sb or frozenset((a, b)) in seen:
            continue
        seen.add(frozenset((a, b)))
        ba, bb = boxes[id(sa)], boxes[id(sb)]
        if ba.xmax <= bb.xmin or bb.xmax <= ba.xmin or ba.ymax <= bb.ymin or bb.ymax <= ba.ymin:
            continue
        if ba.zmax <= bb.zmin or bb.zmax <= ba.zmin:
            continue
        vol = sa.intersect(sb).Volume()
        if vol > tolerance_mm3:
            out.append((a, b, float(vol)))
    return out
