"""``leafkit samples``: read the sample log (export the lab's label sheet, list samples)."""

from __future__ import annotations

import sys

from leafkit.commands.device import _guard  # a database error under the command is one line


def register(sub) -> None:
    p = sub.add_parser("samples", help="the sample log: export the label sheet (CSV), list samples",
                       description=__doc__.splitlines()[0])
    ssub = p.add_subparsers(dest="samples_command", metavar="ACTION", required=True)
    e = ssub.add_parser("export", help="write the label sheet: one row per sample in a tray, by run and hole")
    e.add_argument("--log", required=True, help="sample log (SQLite) written by `leafkit device run`")
    e.add_argument("--csv", required=True, help="output CSV file (an earlier label sheet there is replaced; any other file only with --force)")
    e.add_argument("--force", action="store_true", help="replace --csv even if it is not an earlier label sheet")
    e.add_argument("--json", action="store_true", help="print a summary as JSON")
    e.set_defaults(func=_guard(_export))
    ls = ssub.add_parser("list", help="print every sample of the log, including interrupted and aborted ones")
    ls.add_argument("--log", required=True, help="sample log (SQLite)")
    ls.add_argument("--json", action="store_true", help="print as JSON")
    ls.set_defaults(func=_guard(_list))


def _export(args) -> int:
    from leafkit.cli import print_json
    from leafkit.device.samplelog import SampleLog

    with SampleLog(args.log, create=False) as log:
        rows = log.export_rows()
        n = log.export_csv(args.csv, force=args.force)
        in_flight = [(r["run"], r["hole"]) for r in log.samples(statuses=("intent",))]
    flagged = sum(1 for r in rows if r["status"] == "flagged")
    if in_flight:  # not on the sheet: nobody has asked the device yet whether these holes hold a disc
        where = ", ".join(f"run {run} hole {hole}" for run, hole in in_flight[:5]) + (" ..." if len(in_flight) > 5 else "")
        print(f"leafkit samples: warning: {len(in_flight)} sample(s) still in flight, not on the sheet ({where}): "
              "run `leafkit device run` (same --log, same device) or `leafkit device new-tray --log` to settle "
              "them, then export again", file=sys.stderr)
    if args.json:
        print_json({"csv": args.csv, "samples": n, "flagged": flagged, "runs": len({r["run"] for r in rows}),
                    "in_flight": len(in_flight)})
    else:
        print(f"wrote {n} sample label(s) ({flagged} flagged) to {args.csv}")
    return 0


def _list(args) -> int:
    from leafkit.cli import print_json
    from leafkit.device.samplelog import SampleLog

    with SampleLog(args.log, create=False) as log:
        rows = [dict(r) for r in log.samples()]
    if args.json:
        print_json(rows)
    else:
        for r in rows:
            where = f"{r['lat']:.7f},{r['lon']:.7f}" if r["lat"] is not None else "-"
            print(f"run {r['run']} hole {r['hole']:2d} {r['status']:8s} {r['utc']} gps {r['gps_state']:5s} {where}"
                  f"{'  ' + r['note'] if r['note'] else ''}")
    return 0
