"""``leafkit cad export|check|params``: printable parts and requirement checks of the end effector."""

from __future__ import annotations

import sys


def _common(p) -> None:
    p.add_argument("--params", metavar="YAML", help="parameter file (default: cad/end_effector.yaml)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override one parameter, e.g. --set tray.holes=24 --set tray.radius=auto (repeatable)",
    )


def register(sub) -> None:
    parser = sub.add_parser("cad", help="export printable STL/STEP parts and check the end effector's requirements")
    cad_sub = parser.add_subparsers(dest="cad_command", metavar="ACTION")

    ex = cad_sub.add_parser("export", help="write one binary STL and one STEP per printable part and a STEP of the assembly")
    _common(ex)
    ex.add_argument("--out", metavar="DIR", help="output folder (default: cad/out, or $LEAFKIT_CAD_OUT)")
    ex.add_argument("--format", default="stl,step", help="comma-separated formats: stl, step (default: stl,step)")
    ex.add_argument("--parts", default=None, help="comma-separated printable parts (default: all)")
    ex.add_argument("--tolerance", type=float, default=0.05, help="STL chord tolerance in mm, <= 0.05 (default 0.05)")
    ex.add_argument("--no-assembly", action="store_true", help="skip the assembly STEP")
    ex.add_argument("--json", action="store_true", help="print the manifest as JSON")
    ex.set_defaults(func=run_export)

    ck = cad_sub.add_parser("check", help="measure every part and check requirements b, c, e-h and Eq. 2.2 on the geometry")
    _common(ck)
    ck.add_argument("--json", action="store_true", help="print the report as JSON")
    ck.add_argument("--no-interference", action="store_true", help="skip the pairwise clash test (faster)")
    ck.set_defaults(func=run_check)

    pa = cad_sub.add_parser("params", help="print (or save) the parameters with the --set overrides applied (tray.radius: auto stays auto; cad check prints the radius it gives)")
    _common(pa)
    pa.add_argument("--save", metavar="YAML", help="write them to this YAML file (an existing one is kept unless --force)")
    pa.add_argument("--force", action="store_true", help="replace --save's file if it exists")
    pa.set_defaults(func=run_params)

    parser.set_defaults(func=lambda args: _usage(parser))


def _usage(parser) -> int:
    parser.print_help()
    return 2


def _load(args):
    from leafkit.cad import params

    return params.load(args.params, args.overrides)


def _warn_indexing(p) -> None:
    """Say so before exporting a tray the stepper cannot turn by one hole in whole steps (parts still written)."""
    from leafkit import sizing
    from leafkit.cad.checks import firmware_limit_note, firmware_max_holes
    from leafkit.errors import InvalidParameter

    try:
        sizing.stepper_indexing(p.tray.holes, p.stepper.step_angle_deg)
    except InvalidParameter as exc:
        print(f"leafkit cad export: warning: {exc}; the firmware refuses such a tray (see 'leafkit cad check')",
              file=sys.stderr)
    if p.tray.holes > firmware_max_holes():
        print(f"leafkit cad export: warning: {firmware_limit_note(p.tray.holes)}: `leafkit device` cannot drive "
              "this tray (parts still written)", file=sys.stderr)


def run_export(args) -> int:
    from pathlib import Path

    from leafkit import paths
    from leafkit.cad import export
    from leafkit.cli import print_json

    p = _load(args)
    _warn_indexing(p)
    out = Path(args.out) if args.out else paths.cad_out_dir()
    manifest = export.export(
        p, out, args.format, args.parts, assembly=not args.no_assembly, tolerance=args.tolerance, progress=not args.json
    )
    if args.json:
        print_json(manifest)
    else:
        for f in manifest["files"]:
            mesh = f.get("mesh")
            note = f"  {mesh['triangles']} triangles, closed, consistent" if mesh else ""
            print(f"{out / f['file']}  ({f['bytes'] / 1024:.0f} KiB){note}")
        print(f"{len(manifest['files'])} files in {manifest['seconds']:.1f} s; manifest: {out / 'manifest.json'}")
        if manifest.get("removed"):
            print(f"removed {len(manifest['removed'])} file(s) of an earlier export of other parameters: "
                  f"{', '.join(manifest['removed'])}")
    return 0


def run_check(args) -> int:
    from leafkit.cad import checks
    from leafkit.cli import print_json

    p = _load(args)
    rep = checks.check(p, interference=not args.no_interference)
    if args.json:
        print_json(rep)
    else:
        print(checks.format_report(rep))
    return 0 if rep["ok"] else 1


def run_params(args) -> int:
    import yaml

    from leafkit.cad import params

    if args.save:  # an existing file is most likely one's own, with comments a rewrite would drop
        from leafkit.fsutil import check_out_file

        check_out_file(args.save, "my_effector.yaml", force=args.force, option="--save")
    p = _load(args)
    if args.save:
        params.save(p, args.save)
        print(f"wrote {args.save}")
    else:
        print(yaml.safe_dump(p.to_dict(), sort_keys=False), end="")
    return 0
