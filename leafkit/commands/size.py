"""``leafkit size``: the chapter 2 sizing (Eq. 2.1, 2.2, indexing, component choice)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "size",
        help="punch force, tray torque, stepper indexing and component choice (thesis 2.2)",
        description="Size the end effector as thesis section 2.2 does; every input defaults to the thesis's value.",
    )
    p.add_argument("--sample-diameter-mm", type=float, default=20.0, help="leaf disc diameter (default 20)")
    p.add_argument("--leaf-thickness-um", type=float, default=127.82, help="leaf thickness (default 127.82, Table 2.1)")
    p.add_argument("--pss-mpa", type=float, default=5.35, help="punch-and-die shear strength (default 5.35, Table 2.2)")
    p.add_argument("--friction", type=float, default=0.492, help="PLA sliding friction coefficient (default 0.492)")
    p.add_argument("--tray-mass-kg", type=float, default=0.71, help="tray + trilobe shaft mass (default 0.71)")
    p.add_argument("--tray-radius-m", type=float, default=0.1, help="tray radius (default 0.1)")
    p.add_argument("--holes", type=int, default=20, help="sample holes in the tray (default 20)")
    p.add_argument("--step-angle-deg", type=float, default=1.8, help="stepper full-step angle (default 1.8)")
    p.add_argument("--solenoid-margin", type=float, default=None, help="minimum solenoid force margin, >= 1 (default 1.2)")
    p.add_argument("--stepper-margin", type=float, default=None, help="minimum stepper torque margin, >= 1 (default 2.0)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.epilog = "Exit status: 0 when both parts are found, 1 when the catalogue has no part with the margin, 2 on bad input."
    p.set_defaults(func=run)


def run(args) -> int:
    from leafkit import sizing
    from leafkit.cli import print_json

    inputs = sizing.SizingInputs(
        sample_diameter_m=sizing.positive("--sample-diameter-mm", args.sample_diameter_mm, "mm") * 1e-3,
        leaf_thickness_m=sizing.positive("--leaf-thickness-um", args.leaf_thickness_um, "um") * 1e-6,
        pss_pa=sizing.positive("--pss-mpa", args.pss_mpa, "MPa") * 1e6,
        friction=sizing.positive("--friction", args.friction),
        tray_mass_kg=sizing.positive("--tray-mass-kg", args.tray_mass_kg, "kg"),
        tray_radius_m=sizing.positive("--tray-radius-m", args.tray_radius_m, "m"),
        holes=_holes(args.holes),
        step_angle_deg=sizing.positive("--step-angle-deg", args.step_angle_deg, "deg"),
        solenoid_min_margin=sizing.SOLENOID_MIN_MARGIN
        if args.solenoid_margin is None
        else sizing.min_margin("--solenoid-margin", args.solenoid_margin),
        stepper_min_margin=sizing.STEPPER_MIN_MARGIN
        if args.stepper_margin is None
        else sizing.min_margin("--stepper-margin", args.stepper_margin),
    )
    result = sizing.size(inputs)
    if args.json:
        print_json(result.to_dict())
    else:
        print(format_table(result))
    return 0 if result.solenoid.component and result.stepper.component else 1


def _holes(value: int) -> int:
    from leafkit.errors import InvalidParameter

    if value < 1:
        raise InvalidParameter(f"--holes must be >= 1, got {value}")
    return value


def _num(value: float, decimals: int) -> str:
    """``value`` with ``decimals`` decimals, or in exponent form when it is too large or small for that."""
    if value != 0 and not (10.0 ** -decimals <= abs(value) < 1e6):
        return f"{value:.{decimals + 1}g}"
    return f"{value:.{decimals}f}"


def format_table(result) -> str:
    """The table of ``leafkit size``: leafkit's figures for the given inputs beside the thesis's own figures
    (for the thesis's inputs), then where the thesis's printed figures disagree with its inputs."""
    from leafkit import sizing

    d = result.to_dict()
    t = d["thesis"]
    steps = d["steps_per_sample"]
    rows = [
        ("punch force (Eq. 2.1)", f"{_num(d['punch_force_N'], 2)} N = {_num(d['punch_force_ozf'], 2)} ozf",
         f"{t['punch_force_N']:.2f} N = {t['punch_force_ozf']:.2f} ozf"),
        ("  with pi = 3.14", f"{_num(d['punch_force_N_thesis_pi'], 3)} N = {_num(d['punch_force_ozf_thesis_pi'], 2)} ozf",
         "(the thesis's pi)"),
        ("tray torque (Eq. 2.2)", f"{_num(d['tray_torque_Nm'], 3)} N m", f"{t['tray_torque_Nm']:.2f} N m"),
        ("tray advance", f"{d['degrees_per_sample']:g} deg = {steps} step{'s' if steps != 1 else ''}",
         f"18 deg = {t['steps_per_sample']} steps"),
    ]
    for key, unit, fmt in (("solenoid", "force_ozf", "{:.0f} ozf"), ("stepper", "torque_Nm", "{:.2f} N m")):
        c = d[key]
        if c["name"]:
            ours = f"{c['name']}: {fmt.format(c[unit])}, margin x{c['margin']:.2f}"
        else:
            ours = f"none in the catalogue reaches margin x{c['min_margin']:g}"
        thesis = fmt.format(t["solenoid_force_ozf"] if key == "solenoid" else t["stepper_torque_Nm"])
        rows.append((key, ours, thesis))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    w2 = max(len(r[2]) for r in rows)
    lines = [f"{'quantity':<{w0}}  {'leafkit (these inputs)':<{w1}}  thesis (its inputs)", "-" * (w0 + w1 + w2 + 4)]
    lines += [f"{a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
    lines += ["", "thesis figures that disagree with its own inputs:"]
    lines += [f"- {note}" for note in sizing.THESIS_NOTES]
    return "\n".join(lines)
