"""Validated parameters of the end effector, one frozen dataclass per part, in millimetres.

The thesis (section 2.2) fixes the sample diameter (20 mm), the tray (20 holes of
21 mm, indexed by 18 deg), the trilobe shaft, the hinged lid carrying the punch
and the bought parts (a 12 V 59 W sealed linear solenoid, a Nema 17 stepper).
Everything else (clearances, wall thicknesses, fasteners, the solenoid's body)
is an engineering choice documented next to its field and in docs/cad.md.

Parameters live in ``cad/end_effector.yaml``; :func:`load` reads it, applies
``section.field=value`` overrides (the CLI's ``--set tray.holes=24``) and runs
:meth:`EndEffector.validate`, which refuses parameter sets that cannot be built
(overlapping holes, a tray too small for its holes, a stroke too short to push
the sample into the tray...) with a message naming the parameter and the
shortfall.

Frame of the assembly (all placements, z up): the origin is on the tray axis at
the top of the bottom tray's floor (where the sample tray rests); the punch
station is on the +x axis at the pitch radius; the lid's hinge is on the -x side.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Iterable

from leafkit.errors import FileFormatError, InvalidParameter, yaml_problem


def _f(default: Any, doc: str, *, lo: float | None = 0.0, lo_open: bool = True, hi: float | None = None) -> Any:
    """A dataclass field with a docstring and a valid range (lo exclusive by default)."""
    return field(default=default, metadata={"doc": doc, "lo": lo, "lo_open": lo_open, "hi": hi})


@dataclass(frozen=True)
class Material:
    """Printing material and the slicer settings that set a printed part's mass."""

    name: str = field(default="PLA", metadata={"doc": "material name (documentation only)"})
    density_g_cm3: float = _f(1.24, "density of the solid filament, g/cm^3 (PLA: 1.24)")
    infill: float = _f(0.30, "infill fraction of the interior, 0..1", hi=1.0)
    shell_mm: float = _f(1.2, "solid skin (perimeters, top/bottom layers), mm")


@dataclass(frozen=True)
class Sample:
    """The leaf disc (requirement b)."""

    diameter: float = _f(20.0, "leaf sample diameter, mm (requirement b: 20 mm); sets the punch diameter")


@dataclass(frozen=True)
class Tray:
    """Circular sample tray: ``holes`` pockets on a pitch circle, keyed to the trilobe shaft."""

    holes: int = field(default=20, metadata={"doc": "number of sample pockets (requirement c: 20)", "lo": 1, "lo_open": False})
    radius: Any = field(
        default=88.0,
        metadata={"doc": "outer radius, mm, or 'auto' for the smallest that fits the holes (thesis: 100 mm)", "lo": 0.0},
    )
    thickness: float = _f(12.0, "tray thickness, mm")
    hole_clearance: float = _f(1.0, "pocket diameter minus sample diameter, mm (thesis: 21 mm pockets for 20 mm samples)")
    rim: float = _f(2.5, "wall between a pocket and the tray's outer edge, mm")
    min_wall: float = _f(2.0, "thinnest wall allowed anywhere in the tray (between pockets, to the hub), mm")
    pocket_floor: float = _f(1.2, "floor under each pocket, mm")
    drain_diameter: float = _f(3.0, "push-out / drain hole through each pocket floor, mm", lo=0.0, lo_open=False)


@dataclass(frozen=True)
class Shaft:
    """Trilobe shaft: r(theta) = mean_radius + lobe_amplitude cos(lobes theta), D-bore for the stepper shaft."""

    lobes: int = field(default=3, metadata={"doc": "number of lobes (thesis: three-leaf shaft)", "lo": 2, "lo_open": False})
    mean_radius: float = _f(7.0, "mean radius of the lobed profile, mm")
    lobe_amplitude: float = _f(1.5, "lobe amplitude, mm (profile radius runs mean -/+ amplitude)")
    fit_clearance: float = _f(0.2, "radial clearance of the tray's keyed hole around the shaft, mm", lo=0.0, lo_open=False)
    bore_diameter: float = _f(5.1, "bore for the stepper shaft, mm (5 mm shaft + 0.1 mm)")
    bore_flat: float = _f(4.6, "bore size across its D-flat, mm (Nema 17 shaft: 4.5 mm across the flat)")
    end_gap: float = _f(0.5, "gap between the shaft's bottom and the stepper's boss, mm", lo=0.0, lo_open=False)
    top_cap: float = _f(1.0, "least material above the stepper shaft's end inside the bore, mm", lo=0.0, lo_open=False)
    index_rib: float = _f(
        2.0,
        "diameter of the index rib along lobe 0's tip (a matching groove in the tray), mm; it lets the tray onto the "
        "shaft one way only, with pocket 0 under the punch (0: none, the tray goes on in any of the lobes' turns)",
        lo=0.0, lo_open=False,
    )


@dataclass(frozen=True)
class BottomTray:
    """The dish the sample tray turns in; the lid is hinged to it, the stepper mount bolts under it."""

    floor: float = _f(3.0, "floor thickness, mm")
    wall: float = _f(2.5, "side wall thickness, mm")
    radial_clearance: float = _f(1.0, "gap between the sample tray and the wall, mm")
    top_gap: float = _f(0.5, "gap between the sample tray's top and the lid, mm")
    shaft_clearance: float = _f(0.5, "radial gap around the shaft in the floor, mm")
    bolt_circle: float = _f(56.0, "diameter of the circle through the 4 M3 bolts to the stepper mount (at 0/90/180/270 deg), mm")
    bolt_clearance: float = _f(3.4, "M3 clearance hole, mm")
    countersink: float = _f(6.5, "countersink diameter for flat-head M3 screws (flush with the floor), mm")


@dataclass(frozen=True)
class Hinge:
    """Knuckle hinge between the bottom tray (two outer knuckles) and the lid (middle knuckle)."""

    pin_diameter: float = _f(3.0, "hinge pin, mm (3 mm steel pin or M3 screw)")
    pin_clearance: float = _f(0.2, "pin hole minus pin diameter, mm", lo=0.0, lo_open=False)
    knuckle_radius: float = _f(3.5, "knuckle outer radius, mm")
    knuckle_width: float = _f(10.0, "width of one knuckle along the pin, mm")
    gap: float = _f(0.4, "gap between neighbouring knuckles and to the wall, mm")


@dataclass(frozen=True)
class Lid:
    """Round lid over the tray; carries the die and the punch bracket over one pocket."""

    thickness: float = _f(4.0, "lid thickness, mm (holds thread-forming M3 screws)")
    screw_pilot: float = _f(2.5, "pilot hole for thread-forming M3 screws, mm")
    pilot_depth: float = _f(3.2, "pilot hole depth, mm; blind, so the pockets under them stay closed (requirement e)")


@dataclass(frozen=True)
class Die:
    """Cutting plate: the leaf lies on it; the punch shears the disc through its hole."""

    thickness: float = _f(4.0, "plate thickness, mm")
    margin: float = _f(3.85, "plate on each side of the die hole along the radius, mm (length = die hole + 2 margin)")
    clearance: float = _f(0.15, "radial clearance between punch and die hole, mm")
    screw_inset: float = _f(6.0, "screw hole distance from the plate's radial ends, mm")


@dataclass(frozen=True)
class Punch:
    """Punch: a cylinder of the sample's diameter with a relieved face (a sharp ring edge) and a stem."""

    length: float = _f(18.0, "length of the cutting body, mm")
    relief_depth: float = _f(1.5, "depth of the conical relief in the cutting face, mm", lo=0.0, lo_open=False)
    land: float = _f(1.0, "width of the flat cutting ring around the relief, mm")


@dataclass(frozen=True)
class Collar:
    """Shaft collar joining the solenoid's plunger to the punch's stem (set screws)."""

    outer_diameter: float = _f(20.0, "outer diameter, mm")
    length: float = _f(16.0, "length, mm; the plunger and the stem each enter half of it")
    bore_clearance: float = _f(0.2, "bore minus plunger diameter, mm", lo=0.0, lo_open=False)
    set_screw: float = _f(2.5, "radial set-screw hole (M3 tapping drill), mm")


@dataclass(frozen=True)
class Bracket:
    """Bridge bracket on the die: two uprights and a top plate that holds the solenoid's bushing."""

    window: float = _f(36.0, "clear width between the uprights (the leaf enters through it), mm")
    upright: float = _f(5.0, "upright thickness, mm")
    plate: float = _f(5.0, "top plate thickness, mm")
    foot: float = _f(10.0, "foot width outside each upright, mm")
    leaf_gap: float = _f(4.0, "gap between the die and the retracted punch (leaf slot), mm")
    screw_clearance: float = _f(3.4, "M3 clearance hole, mm")
    bushing_clearance: float = _f(0.4, "plate hole minus solenoid bushing diameter, mm")


@dataclass(frozen=True)
class Solenoid:
    """Bought part: the thesis's sealed linear solenoid (12 V, 59 W, 191 ozf at 10 % stroke).

    Figure 2.1's vendor drawing survives only as a caption, so the body is an
    assumed 1.5 in x 2 in tubular push solenoid with a 5/8 in threaded bushing;
    replace these with your solenoid's drawing.  Mass from data/components.yaml.
    """

    body_diameter: float = _f(38.1, "body diameter, mm (1.5 in, assumed)")
    body_length: float = _f(50.8, "body length, mm (2.0 in, assumed)")
    bushing_diameter: float = _f(15.9, "threaded mounting bushing, mm (5/8 in, assumed)")
    bushing_length: float = _f(9.5, "bushing length below the body, mm (assumed)")
    plunger_diameter: float = _f(9.5, "plunger diameter, mm (3/8 in, assumed)")
    plunger_extension: float = _f(14.0, "retracted plunger length below the bushing, mm (assumed)")
    stroke: float = _f(12.7, "stroke, mm (0.5 in, assumed)")
    nut_thickness: float = _f(3.0, "bushing nut thickness, mm")
    mass_kg: float = _f(0.45, "mass, kg (data/components.yaml, thesis solenoid)")


@dataclass(frozen=True)
class Stepper:
    """Bought part: Nema 17 stepper (NEMA ICS 16: 42.3 mm face, 31 mm M3 pattern, 5 mm shaft)."""

    face: float = _f(42.3, "square face, mm")
    body_length: float = _f(40.0, "body length, mm (0.46 N m class)")
    hole_spacing: float = _f(31.0, "M3 mounting hole pattern, mm")
    boss_diameter: float = _f(22.0, "pilot boss diameter, mm")
    boss_height: float = _f(2.0, "pilot boss height, mm")
    shaft_diameter: float = _f(5.0, "shaft diameter, mm")
    shaft_flat: float = _f(4.5, "shaft size across its D-flat, mm")
    shaft_length: float = _f(24.0, "shaft length above the face, mm")
    step_angle_deg: float = _f(1.8, "full-step angle, deg")
    mass_kg: float = _f(0.28, "mass, kg (typical 40 mm Nema 17)")


@dataclass(frozen=True)
class StepperMount:
    """Plate between the stepper's face and the bottom tray's floor; its thickness spaces the shaft."""

    thickness: float = _f(11.0, "plate thickness, mm (sets how far the stepper shaft reaches up)")
    diameter: float = _f(68.0, "round plate diameter, mm")
    screw_clearance: float = _f(3.4, "M3 clearance for the stepper screws, mm")
    counterbore_diameter: float = _f(6.5, "counterbore for the M3 socket heads, mm")
    counterbore_depth: float = _f(3.5, "counterbore depth, mm")
    boss_clearance: float = _f(1.0, "radial clearance around the stepper's pilot boss, mm")


@dataclass(frozen=True)
class Hardware:
    """Screws, nuts and the hinge pin, as one mass allowance."""

    mass_kg: float = _f(0.03, "screws, nuts, hinge pin, kg", lo=0.0, lo_open=False)


SECTIONS: dict[str, type] = {
    "material": Material,
    "sample": Sample,
    "tray": Tray,
    "shaft": Shaft,
    "bottom_tray": BottomTray,
    "hinge": Hinge,
    "lid": Lid,
    "die": Die,
    "punch": Punch,
    "collar": Collar,
    "bracket": Bracket,
    "solenoid": Solenoid,
    "stepper": Stepper,
    "stepper_mount": StepperMount,
    "hardware": Hardware,
}


def _check_field(section: str, f: dataclasses.Field, value: Any) -> Any:
    """Coerce and range-check one field; returns the clean value."""
    name = f"{section}.{f.name}"
    if f.name == "name":
        return str(value)
    if section == "tray" and f.name == "radius" and isinstance(value, str) and value.strip().lower() == "auto":
        return "auto"
    is_int = f.type in ("int", int)
    if isinstance(value, str):  # YAML 1.1 reads 1e3 (no dot) as text: a number written so is still a number
        try:
            num = float(value)
        except ValueError:
            num = None
        if num is None or not math.isfinite(num):
            if section == "tray" and f.name == "radius":
                raise InvalidParameter(f"{name} must be a number of mm or 'auto', got {value!r}")
            raise InvalidParameter(f"{name} must be {'a whole number' if is_int else 'a number'}, got {value!r}")
        value = int(num) if is_int and num.is_integer() else num
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "a whole number" if is_int else "a number"
        raise InvalidParameter(f"{name} must be {kind}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):  # before int(): int(nan) raises
        raise InvalidParameter(f"{name} must be finite, got {value!r}")
    try:
        as_float = float(value)
    except OverflowError:  # an integer past a float's range
        raise InvalidParameter(f"{name} is far out of range, got a number of {len(str(value))} digits") from None
    if is_int:
        if as_float != int(value):
            raise InvalidParameter(f"{name} must be a whole number, got {value!r}")
        value = int(value)
    else:
        value = as_float
    lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
    if lo is not None:
        bad = value <= lo if f.metadata.get("lo_open", True) else value < lo
        if bad:
            op = ">" if f.metadata.get("lo_open", True) else ">="
            raise InvalidParameter(f"{name} must be {op} {lo:g}, got {value!r}")
    if hi is not None and value > hi:
        raise InvalidParameter(f"{name} must be <= {hi:g}, got {value!r}")
    return value


def _make_section(section: str, values: dict[str, Any]) -> Any:
    cls = SECTIONS[section]
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(values) - set(known), key=str)  # key=str: a YAML key may be a number
    if unknown:
        raise InvalidParameter(
            f"unknown parameter {section}.{unknown[0]}; {section} has: {', '.join(known)}"
        )
    clean = {k: _check_field(section, known[k], v) for k, v in values.items()}
    return cls(**clean)


@dataclass(frozen=True)
class EndEffector:
    """Every parameter of the end effector, grouped by part.  Immutable and hashable.

    Derived geometry (pitch radius, hole diameter, where each part sits) is
    computed by the properties below, so one change (sample diameter, hole
    count, tray radius) regenerates a consistent set.
    """

    material: Material = field(default_factory=Material)
    sample: Sample = field(default_factory=Sample)
    tray: Tray = field(default_factory=Tray)
    shaft: Shaft = field(default_factory=Shaft)
    bottom_tray: BottomTray = field(default_factory=BottomTray)
    hinge: Hinge = field(default_factory=Hinge)
    lid: Lid = field(default_factory=Lid)
    die: Die = field(default_factory=Die)
    punch: Punch = field(default_factory=Punch)
    collar: Collar = field(default_factory=Collar)
    bracket: Bracket = field(default_factory=Bracket)
    solenoid: Solenoid = field(default_factory=Solenoid)
    stepper: Stepper = field(default_factory=Stepper)
    stepper_mount: StepperMount = field(default_factory=StepperMount)
    hardware: Hardware = field(default_factory=Hardware)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(cls, data: dict[str, Any] | None, *, validate: bool = True) -> EndEffector:
        """Build from a nested mapping ``{section: {field: value}}``; missing fields take defaults."""
        data = dict(data or {})
        units = data.pop("units", "mm")
        if units not in ("mm", None):
            # every length is built as millimetres: a file in other units would print at the wrong size
            raise InvalidParameter(f"units must be mm (every length is in millimetres), got {units!r}; "
                                   "convert the file's lengths to mm")
        unknown = sorted(set(data) - set(SECTIONS), key=str)  # key=str: a YAML key may be a number
        if unknown:
            raise InvalidParameter(f"unknown parameter section {unknown[0]!r}; sections: {', '.join(SECTIONS)}")
        kwargs = {}
        for section, values in data.items():
            if values is None:
                values = {}
            if not isinstance(values, dict):
                raise InvalidParameter(f"parameter section {section} must be a mapping, got {values!r}")
            kwargs[section] = _make_section(section, values)
        out = cls(**kwargs)
        if validate:
            out.validate()
        return out

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def with_overrides(self, overrides: Iterable[str] | dict[str, Any], *, validate: bool = True) -> EndEffector:
        """A copy with ``"section.field=value"`` overrides applied (values parsed as YAML scalars)."""
        data = self.to_dict()
        for key, value in _parse_overrides(overrides):
            if "." not in key:
                raise InvalidParameter(f"override {key!r} must look like section.field=value, e.g. tray.holes=24")
            section, name = key.split(".", 1)
            if section not in SECTIONS:
                raise InvalidParameter(f"unknown parameter section {section!r} in override {key}; sections: {', '.join(SECTIONS)}")
            if name not in data[section]:
                raise InvalidParameter(
                    f"unknown parameter {key}; {section} has: {', '.join(data[section])}"
                )
            data[section][name] = value
        return EndEffector.from_dict(data, validate=validate)

    def digest(self) -> str:
        """A short hash of every parameter (recorded in export manifests)."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    # ------------------------------------------------------------------ derived geometry
    @property
    def hole_diameter(self) -> float:
        """Sample pocket diameter, mm (thesis: 21)."""
        return self.sample.diameter + self.tray.hole_clearance

    @property
    def punch_diameter(self) -> float:
        return self.sample.diameter

    @property
    def die_hole_diameter(self) -> float:
        return self.punch_diameter + 2 * self.die.clearance

    @property
    def die_length(self) -> float:
        """Die plate (and bracket) length along the radius, mm: it grows with the die hole."""
        return self.die_hole_diameter + 2 * self.die.margin

    @property
    def shaft_max_radius(self) -> float:
        return self.shaft.mean_radius + self.shaft.lobe_amplitude

    @property
    def shaft_min_radius(self) -> float:
        return self.shaft.mean_radius - self.shaft.lobe_amplitude

    @property
    def shaft_outer_radius(self) -> float:
        """Largest radius of the shaft's section, the index rib included, mm."""
        return self.shaft_max_radius + self.shaft.index_rib / 2

    @property
    def keyed_hole_max_radius(self) -> float:
        return self.shaft_outer_radius + self.shaft.fit_clearance

    def lobe_concave_radius(self) -> float:
        """Smallest radius of curvature (mm) of the lobed profile's hollows (inf where it is convex).

        The tray's keyed hole is the profile offset outward by ``shaft.fit_clearance``; the offset
        is only a clean curve while it is smaller than this radius.
        """
        import numpy as np

        s = self.shaft
        t = np.linspace(0.0, 2 * np.pi / s.lobes, 20001)
        r = s.mean_radius + s.lobe_amplitude * np.cos(s.lobes * t)
        dr = -s.lobe_amplitude * s.lobes * np.sin(s.lobes * t)
        ddr = -s.lobe_amplitude * s.lobes**2 * np.cos(s.lobes * t)
        kappa = (r**2 + 2 * dr**2 - r * ddr) / (r**2 + dr**2) ** 1.5
        worst = float(kappa.min())
        return math.inf if worst >= 0 else -1.0 / worst

    def smallest_tray_radius(self) -> float:
        """Smallest tray radius, mm, whose pockets keep ``tray.min_wall`` between neighbours and to the hub.

        The pockets sit as far out as the rim allows (pitch = R - rim - d/2); two neighbours on
        a pitch circle r are 2 r sin(pi/N) apart, so they need r >= (d + wall) / (2 sin(pi/N)).
        """
        d, t = self.hole_diameter, self.tray
        n = t.holes
        pitch_neighbours = (d + t.min_wall) / (2 * math.sin(math.pi / n)) if n > 1 else 0.0
        pitch_hub = self.keyed_hole_max_radius + t.min_wall + d / 2
        return max(pitch_neighbours, pitch_hub) + d / 2 + t.rim

    def _die_screw_excess(self, radius: float) -> float:
        """How far (mm) the die screws' pilot holes, min_wall included, reach past the lid's edge
        for a tray of ``radius`` (<= 0: they fit)."""
        pitch = radius - self.tray.rim - self.hole_diameter / 2
        lid_r = radius + self.bottom_tray.radial_clearance + self.bottom_tray.wall
        worst = max(math.hypot(pitch + x, y) for x, y in self.die_screw_points())
        return worst + self.lid.screw_pilot / 2 + self.tray.min_wall - lid_r

    def smallest_buildable_radius(self) -> float:
        """Smallest tray radius, mm, that also leaves the lid room for the die's screws (what 'auto' uses)."""
        lo = self.smallest_tray_radius()
        if self._die_screw_excess(lo) <= 0:
            return lo
        hi = lo
        for _ in range(60):  # the excess falls as the radius grows; bracket it, then bisect
            hi *= 2
            if self._die_screw_excess(hi) <= 0:
                break
        else:
            return math.inf
        for _ in range(80):
            mid = (lo + hi) / 2
            lo, hi = (lo, mid) if self._die_screw_excess(mid) <= 0 else (mid, hi)
        return hi

    @property
    def tray_radius(self) -> float:
        """Resolved tray radius, mm ('auto' -> the smallest buildable one, rounded up to 0.5 mm)."""
        if self.tray.radius == "auto":
            r = self.smallest_buildable_radius()
            if not math.isfinite(r):
                raise InvalidParameter(
                    "tray.radius=auto: no tray radius leaves the lid room for the die's screws; shorten die.margin "
                    "or narrow bracket.window"
                )
            return math.ceil(r * 2 - 1e-9) / 2
        return float(self.tray.radius)

    @property
    def pitch_radius(self) -> float:
        """Radius of the circle through the pocket centres, mm."""
        return self.tray_radius - self.tray.rim - self.hole_diameter / 2

    @property
    def hole_gap(self) -> float:
        """Wall between neighbouring pockets, mm."""
        n = self.tray.holes
        if n == 1:
            return math.inf
        return 2 * self.pitch_radius * math.sin(math.pi / n) - self.hole_diameter

    @property
    def hub_wall(self) -> float:
        """Wall between the pockets and the keyed hole, mm."""
        return self.pitch_radius - self.hole_diameter / 2 - self.keyed_hole_max_radius

    def hole_centres(self) -> list[tuple[float, float]]:
        """Pocket centres (x, y) in mm; pocket 0 is on +x, under the punch."""
        n, r = self.tray.holes, self.pitch_radius
        return [(r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n)) for i in range(n)]

    @property
    def index_angle_deg(self) -> float:
        return 360.0 / self.tray.holes

    @property
    def bottom_outer_radius(self) -> float:
        """Outer radius of the bottom tray's wall (and of the lid), mm."""
        b = self.bottom_tray
        return self.tray_radius + b.radial_clearance + b.wall

    @property
    def hinge_axis_x(self) -> float:
        """x of the hinge pin axis (negative: the hinge is on the -x side), mm."""
        h = self.hinge
        return -(self.bottom_outer_radius + h.gap + h.knuckle_radius)

    @property
    def bracket_half_width(self) -> float:
        b = self.bracket
        return b.window / 2 + b.upright + b.foot

    def die_screw_points(self) -> list[tuple[float, float]]:
        """Die / bracket screw positions relative to the punch axis (x radial, y tangential), mm."""
        dx = self.die_length / 2 - self.die.screw_inset
        dy = self.bracket.window / 2 + self.bracket.upright + self.bracket.foot / 2
        return [(sx * dx, sy * dy) for sx in (-1, 1) for sy in (-1, 1)]

    @property
    def z(self) -> dict[str, float]:
        """Heights in the assembly frame (mm; 0 = floor top, where the tray rests)."""
        b, st, sm, so = self.bottom_tray, self.stepper, self.stepper_mount, self.solenoid
        z: dict[str, float] = {}
        z["floor_bottom"] = -b.floor
        z["stepper_face"] = -b.floor - sm.thickness
        z["stepper_bottom"] = z["stepper_face"] - st.body_length
        z["stepper_shaft_top"] = z["stepper_face"] + st.shaft_length
        z["shaft_bottom"] = z["stepper_face"] + st.boss_height + self.shaft.end_gap
        z["tray_top"] = self.tray.thickness
        z["shaft_top"] = z["tray_top"]
        z["lid_bottom"] = self.tray.thickness + b.top_gap
        z["lid_top"] = z["lid_bottom"] + self.lid.thickness
        z["die_top"] = z["lid_top"] + self.die.thickness
        z["punch_tip"] = z["die_top"] + self.bracket.leaf_gap
        z["collar_bottom"] = z["punch_tip"] + self.punch.length
        z["collar_top"] = z["collar_bottom"] + self.collar.length
        z["plunger_bottom"] = z["collar_bottom"] + self.collar.length / 2
        z["bushing_bottom"] = z["plunger_bottom"] + so.plunger_extension
        z["solenoid_bottom"] = z["bushing_bottom"] + so.bushing_length
        z["solenoid_top"] = z["solenoid_bottom"] + so.body_length
        return z

    @property
    def bracket_height(self) -> float:
        """From the die's top to the top plate's top (where the solenoid body sits), mm."""
        return self.z["solenoid_bottom"] - self.z["die_top"]

    @property
    def shaft_length(self) -> float:
        return self.z["shaft_top"] - self.z["shaft_bottom"]

    @property
    def shaft_bore_depth(self) -> float:
        return self.z["stepper_shaft_top"] - self.z["shaft_bottom"] + 0.5

    def envelope_estimate(self) -> tuple[float, float, float]:
        """Overall size (x, y, z) in mm from the parameters alone; checks.py measures it on the geometry."""
        p = self
        h = self.hinge
        x_min = p.hinge_axis_x - h.knuckle_radius
        x_max = max(
            p.bottom_outer_radius,
            p.pitch_radius + p.die_length / 2,
            p.pitch_radius + p.solenoid.body_diameter / 2,
        )
        y_half = max(p.bottom_outer_radius, p.stepper_mount.diameter / 2, p.stepper.face / 2)
        z = p.z
        return (x_max - x_min, 2 * y_half, z["solenoid_top"] - z["stepper_bottom"])

    # ------------------------------------------------------------------ validation
    def validate(self) -> EndEffector:
        """Refuse parameter sets that cannot be built; returns self when they can."""
        d, t, n = self.hole_diameter, self.tray, self.tray.holes
        R = self.tray_radius
        need = self.smallest_tray_radius()
        if self.pitch_radius <= 0:
            raise InvalidParameter(
                f"tray.radius {R:g} mm is too small for pockets of {d:g} mm with a {t.rim:g} mm rim: "
                f"needs >= {need:.2f} mm (short by {need - R:.2f} mm)"
            )
        if t.rim < t.min_wall:
            raise InvalidParameter(
                f"tray.rim {t.rim:g} mm is thinner than tray.min_wall {t.min_wall:g} mm (short by {t.min_wall - t.rim:.2f} mm)"
            )
        gap = self.hole_gap
        if gap < t.min_wall - 1e-9:
            what = "overlap" if gap < 0 else "leave too thin a wall"
            raise InvalidParameter(
                f"tray.holes: {n} pockets of {d:g} mm on a {self.pitch_radius:.2f} mm pitch circle {what} "
                f"({gap:.2f} mm between neighbours, tray.min_wall is {t.min_wall:g} mm: short by {t.min_wall - gap:.2f} mm); "
                f"raise tray.radius to >= {need:.2f} mm (now {R:g} mm), lower tray.holes or sample.diameter"
            )
        if self.hub_wall < t.min_wall - 1e-9:
            raise InvalidParameter(
                f"tray.radius {R:g} mm is too small for its pockets around the shaft: {self.hub_wall:.2f} mm between "
                f"the pockets and the keyed hole, tray.min_wall is {t.min_wall:g} mm (short by "
                f"{t.min_wall - self.hub_wall:.2f} mm); raise tray.radius to >= {need:.2f} mm"
            )
        if t.pocket_floor >= t.thickness:
            raise InvalidParameter(
                f"tray.pocket_floor {t.pocket_floor:g} mm leaves no pocket in a {t.thickness:g} mm tray"
            )
        if t.drain_diameter >= d - 2 * t.min_wall:
            raise InvalidParameter(
                f"tray.drain_diameter {t.drain_diameter:g} mm must be < pocket diameter - 2 min_wall = {d - 2 * t.min_wall:.2f} mm"
            )
        s = self.shaft
        bore_r = s.bore_diameter / 2
        if s.lobe_amplitude >= s.mean_radius:
            raise InvalidParameter(
                f"shaft.lobe_amplitude {s.lobe_amplitude:g} mm must be < shaft.mean_radius {s.mean_radius:g} mm"
            )
        if self.shaft_min_radius - bore_r < t.min_wall:
            short = t.min_wall - (self.shaft_min_radius - bore_r)
            raise InvalidParameter(
                f"shaft.mean_radius {s.mean_radius:g} mm leaves {self.shaft_min_radius - bore_r:.2f} mm of wall around "
                f"the {s.bore_diameter:g} mm bore, need >= {t.min_wall:g} mm (short by {short:.2f} mm)"
            )
        concave = self.lobe_concave_radius()
        if s.fit_clearance >= concave:
            raise InvalidParameter(
                f"shaft.fit_clearance {s.fit_clearance:g} mm is wider than the hollows of the lobed profile allow "
                f"(their radius of curvature is {concave:.2f} mm): the keyed hole's outline would cross itself; "
                f"lower shaft.fit_clearance or shaft.lobe_amplitude"
            )
        if s.index_rib >= s.mean_radius:
            raise InvalidParameter(
                f"shaft.index_rib {s.index_rib:g} mm must be < shaft.mean_radius {s.mean_radius:g} mm (0: no rib)"
            )
        if s.index_rib > 0 and s.index_rib / 2 - s.fit_clearance < 0.5:
            raise InvalidParameter(
                f"shaft.index_rib {s.index_rib:g} mm stands {s.index_rib / 2 - s.fit_clearance:.2f} mm proud of the keyed "
                f"hole's {s.fit_clearance:g} mm clearance, need >= 0.5 mm or the tray still goes on turned by a lobe; "
                f"raise shaft.index_rib to >= {2 * (s.fit_clearance + 0.5):.2f} mm (or 0 for none)"
            )
        if not (self.stepper.shaft_diameter < s.bore_diameter and s.bore_flat < s.bore_diameter
                and s.bore_flat >= self.stepper.shaft_flat):
            raise InvalidParameter(
                f"shaft.bore_diameter {s.bore_diameter:g} / bore_flat {s.bore_flat:g} mm must clear the stepper shaft "
                f"({self.stepper.shaft_diameter:g} mm, {self.stepper.shaft_flat:g} mm across its flat)"
            )
        cap = self.shaft_length - self.shaft_bore_depth
        if cap < s.top_cap:
            raise InvalidParameter(
                f"stepper.shaft_length {self.stepper.shaft_length:g} mm leaves {cap:.2f} mm of the trilobe shaft above "
                f"the bore, shaft.top_cap needs {s.top_cap:g} mm (short by {s.top_cap - cap:.2f} mm); raise "
                f"stepper_mount.thickness or tray.thickness"
            )
        b = self.bottom_tray
        sm, st = self.stepper_mount, self.stepper
        nut = 3.2  # M3 nut, half its width across corners
        if b.bolt_circle / 2 + b.countersink / 2 + t.min_wall > self.tray_radius:
            raise InvalidParameter(
                f"bottom_tray.bolt_circle {b.bolt_circle:g} mm puts the bolts outside the tray's footprint "
                f"(radius {self.tray_radius:g} mm)"
            )
        if b.bolt_circle / 2 - nut < st.face / 2:
            raise InvalidParameter(
                f"bottom_tray.bolt_circle {b.bolt_circle:g} mm puts the mount bolts' nuts against the stepper's "
                f"{st.face:g} mm face; use >= {st.face + 2 * nut:.1f} mm"
            )
        if sm.diameter < b.bolt_circle + b.bolt_clearance + 2 * t.min_wall:
            raise InvalidParameter(
                f"stepper_mount.diameter {sm.diameter:g} mm is too small for bolts on a {b.bolt_circle:g} mm circle "
                f"(needs >= {b.bolt_circle + b.bolt_clearance + 2 * t.min_wall:.1f} mm)"
            )
        if sm.counterbore_depth >= sm.thickness:
            raise InvalidParameter("stepper_mount.counterbore_depth must be < stepper_mount.thickness")
        if st.boss_height >= sm.thickness:
            raise InvalidParameter("stepper.boss_height must be < stepper_mount.thickness")
        so, c, br = self.solenoid, self.collar, self.bracket
        if self.die_hole_diameter >= d:
            raise InvalidParameter(
                f"die.clearance {self.die.clearance:g} mm makes the die hole ({self.die_hole_diameter:.2f} mm) as wide "
                f"as the pocket ({d:g} mm); the disc would not be guided into the tray"
            )
        travel = br.leaf_gap + self.die.thickness + self.lid.thickness + b.top_gap
        if so.stroke < travel:
            raise InvalidParameter(
                f"solenoid.stroke {so.stroke:g} mm cannot push the disc through the die and lid into the tray: needs "
                f">= {travel:.2f} mm (bracket.leaf_gap + die.thickness + lid.thickness + bottom_tray.top_gap), "
                f"short by {travel - so.stroke:.2f} mm"
            )
        depth = t.thickness - t.pocket_floor
        if so.stroke - travel >= depth:
            raise InvalidParameter(
                f"solenoid.stroke {so.stroke:g} mm drives the punch {so.stroke - travel:.2f} mm into the pocket, which is "
                f"only {depth:.2f} mm deep (tray.thickness - tray.pocket_floor): it would strike the pocket's floor; "
                f"needs < {travel + depth:.2f} mm"
            )
        need_ext = c.length / 2 + so.nut_thickness + 1.0
        if so.plunger_extension < need_ext:
            raise InvalidParameter(
                f"solenoid.plunger_extension {so.plunger_extension:g} mm leaves the collar touching the bushing nut: "
                f"needs >= {need_ext:.2f} mm (collar.length/2 + solenoid.nut_thickness + 1), short by "
                f"{need_ext - so.plunger_extension:.2f} mm"
            )
        if so.bushing_length - self.bracket.plate < so.nut_thickness:
            raise InvalidParameter(
                f"solenoid.bushing_length {so.bushing_length:g} mm leaves no room for the nut under a "
                f"{self.bracket.plate:g} mm bracket.plate"
            )
        bore = so.plunger_diameter + c.bore_clearance
        need_len = 2 * c.set_screw + 4.0
        if c.length < need_len:
            raise InvalidParameter(
                f"collar.length {c.length:g} mm is too short: the punch's stem (collar.length/2 - 0.5 mm) must reach past "
                f"the lower set screw (at collar.length/4, {c.set_screw:g} mm) with 0.5 mm to spare; needs >= "
                f"{need_len:.2f} mm (2 collar.set_screw + 4), short by {need_len - c.length:.2f} mm"
            )
        if br.leaf_gap + self.punch.length <= so.stroke:
            raise InvalidParameter(
                f"punch.length {self.punch.length:g} mm: at the end of its {so.stroke:g} mm stroke the collar would come "
                f"down onto the die; bracket.leaf_gap + punch.length must exceed solenoid.stroke (short by "
                f"{so.stroke - br.leaf_gap - self.punch.length:.2f} mm)"
            )
        if self.punch.relief_depth >= self.punch.length:
            raise InvalidParameter(
                f"punch.relief_depth {self.punch.relief_depth:g} mm must be < punch.length {self.punch.length:g} mm"
            )
        if c.outer_diameter - bore < 2 * t.min_wall:
            raise InvalidParameter(
                f"collar.outer_diameter {c.outer_diameter:g} mm leaves {(c.outer_diameter - bore) / 2:.2f} mm around "
                f"the {bore:.2f} mm bore, need >= {t.min_wall:g} mm"
            )
        if self.punch.relief_depth > 0 and self.punch_diameter / 2 - self.punch.land <= 1.0:
            raise InvalidParameter(
                f"punch.land {self.punch.land:g} mm is too wide for a {self.punch_diameter:g} mm punch with a relief: the "
                f"relief's cone needs more than 1 mm radius inside the land (use land < {self.punch_diameter / 2 - 1:.2f} mm, "
                f"or punch.relief_depth=0)"
            )
        if self.punch_diameter - 2 * self.punch.land <= 0:
            raise InvalidParameter(f"punch.land {self.punch.land:g} mm is too wide for a {self.punch_diameter:g} mm punch")
        if self.punch_diameter <= so.plunger_diameter:
            raise InvalidParameter(
                f"sample.diameter {self.punch_diameter:g} mm must exceed the punch stem (solenoid.plunger_diameter "
                f"{so.plunger_diameter:g} mm)"
            )
        widest = max(self.punch_diameter, c.outer_diameter, so.bushing_diameter * 1.6)
        if br.window < widest + 2:
            raise InvalidParameter(
                f"bracket.window {br.window:g} mm is too narrow for the punch, collar and bushing nut "
                f"(needs >= {widest + 2:.1f} mm, short by {widest + 2 - br.window:.2f} mm)"
            )
        if self.die.screw_inset + self.bracket.screw_clearance / 2 + 1.0 > self.die_length / 2:
            raise InvalidParameter(
                f"die.screw_inset {self.die.screw_inset:g} mm puts the screws past the middle of a "
                f"{self.die_length:.2f} mm die plate; lower it or raise die.margin"
            )
        # every die / bracket screw must land inside the lid, min_wall from its edge
        over = self._die_screw_excess(R)
        if over > 1e-9:
            reach = over + self.bottom_outer_radius
            raise InvalidParameter(
                f"die.margin / bracket.window: the die screws reach {reach:.2f} mm from the axis but the lid's radius "
                f"is {self.bottom_outer_radius:.2f} mm (over by {over:.2f} mm); shorten die.margin, narrow "
                f"bracket.window or raise tray.radius to >= {self.smallest_buildable_radius():.2f} mm"
            )
        if self.lid.pilot_depth >= self.lid.thickness:
            raise InvalidParameter(
                f"lid.pilot_depth {self.lid.pilot_depth:g} mm must be < lid.thickness {self.lid.thickness:g} mm: "
                "through holes would open the pockets under the die screws"
            )
        h = self.hinge
        if h.pin_diameter + h.pin_clearance + 2 * 1.0 > 2 * h.knuckle_radius:
            raise InvalidParameter(
                f"hinge.knuckle_radius {h.knuckle_radius:g} mm is too small for a {h.pin_diameter:g} mm pin"
            )
        if 2 * h.knuckle_radius > self.lid.thickness + self.tray.thickness + b.top_gap:
            raise InvalidParameter("hinge.knuckle_radius is too large for the bottom tray's wall height")
        span = 1.5 * h.knuckle_width + h.gap  # the outer knuckles' far edge from the middle, along the pin
        inner = self.bottom_outer_radius - b.wall
        if span > 0.5 * inner:
            raise InvalidParameter(
                f"hinge.knuckle_width {h.knuckle_width:g} mm: the three knuckles span {2 * span:.1f} mm along the pin, "
                f"more than the bottom tray's wall can carry (at most {inner:.1f} mm, its inner radius); "
                f"narrow hinge.knuckle_width"
            )
        return self


def _parse_overrides(overrides: Iterable[str] | dict[str, Any]) -> list[tuple[str, Any]]:
    import yaml

    if isinstance(overrides, dict):
        return list(overrides.items())
    out = []
    for item in overrides:
        if "=" not in item:
            raise InvalidParameter(f"override {item!r} must look like section.field=value, e.g. tray.holes=24")
        key, text = item.split("=", 1)
        try:
            value = yaml.safe_load(text)
        except (yaml.YAMLError, RecursionError):  # then it is the text itself, checked as such
            value = text
        out.append((key.strip(), value))
    return out


def default_path() -> Path:
    """cad/end_effector.yaml in the checkout."""
    from leafkit.paths import cad_dir

    return cad_dir() / "end_effector.yaml"


def load(path: str | Path | None = None, overrides: Iterable[str] | dict[str, Any] = ()) -> EndEffector:
    """Read parameters from YAML (default cad/end_effector.yaml), apply overrides, validate.

    A missing default file falls back to the built-in defaults (the same values).
    """
    import yaml

    from leafkit.errors import DataNotFound

    if path is None:
        path = default_path()
        data = yaml.safe_load(path.read_text()) if path.exists() else {}
    else:
        path = Path(path)
        if path.is_dir():
            raise DataNotFound(f"parameter file {path} is a folder; name the YAML file")
        if not path.exists():
            raise DataNotFound(f"parameter file {path} does not exist")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise FileFormatError(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise FileFormatError(f"{path}: cannot be read as a YAML text ({exc})") from None
        except RecursionError:  # PyYAML builds nested lists recursively: "[[[[..." thousands deep
            raise FileFormatError(f"{path}: not a parameter file (YAML nested too deeply)") from None
    if data is not None and not isinstance(data, dict):
        raise FileFormatError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
    base = EndEffector.from_dict(data, validate=False)
    return base.with_overrides(overrides, validate=True)


def save(params: EndEffector, path: str | Path) -> Path:
    """Write parameters as YAML atomically (every field, grouped by section, in mm)."""
    import yaml

    from leafkit.fsutil import atomic_write

    text = "# leafkit end-effector parameters (millimetres unless the name says otherwise)\nunits: mm\n"
    text += yaml.safe_dump(params.to_dict(), sort_keys=False)
    with atomic_write(path) as fh:
        fh.write(text)
    return Path(path)
