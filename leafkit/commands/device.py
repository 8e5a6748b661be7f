"""``leafkit device``: drive the end effector (run, status, new-tray).

Exit status: 0 done, 2 bad input or a device error (one line on stderr),
3 the tray is full ("tray full: fit a new tray"), 130 interrupted.
"""

from __future__ import annotations

import os
import sys

EXIT_TRAY_FULL = 3

_PORT_HELP = ("serial port or URL: /dev/ttyACM0, COM3, socket://host:port, loop://, or sim://?faults=...&seed=..."
              "&delay_ms=...&state=FILE for the simulated end effector")


def register(sub) -> None:
    p = sub.add_parser("device", help="drive the leaf-sampling end effector over serial (run, status, new-tray)",
                       description=__doc__.splitlines()[0] + " See docs/device.md for the protocol and wiring.")
    dsub = p.add_subparsers(dest="device_command", metavar="ACTION", required=True)

    r = dsub.add_parser("run", help="take samples into the current tray, labelling each with time and GPS",
                        description="Takes N samples: for each, the GPS fix and time are written to the log, "
                        "the punch fires, the tray turns one hole and the sample is confirmed. Restarting the "
                        "same command after a crash settles the interrupted sample and goes on at the right hole. "
                        f"Exits {EXIT_TRAY_FULL} with 'tray full: fit a new tray' when the tray fills first.")
    r.add_argument("--port", required=True, help=_PORT_HELP)
    r.add_argument("--gps", default=None, help="GPS receiver port or URL (NMEA; sim://gps?... simulates one); "
                   "without it every sample is logged with gps_state 'none'")
    r.add_argument("--log", required=True, help="sample log (SQLite), created when missing")
    r.add_argument("--samples", type=int, required=True, help="samples to take now (1..holes)")
    r.add_argument("--targets", default=None, help="JSON list of {\"leaf_angle_deg\": A, \"grasp\": [x, y, z]} "
                   "(metres, camera frame), or what 'leafkit fuse --json' printed (each leaf's best component; "
                   "empty leaves skipped): one per sample, in order, logged with it")
    r.add_argument("--timeout", type=float, default=0.5, help="seconds to wait for a reply (default 0.5)")
    r.add_argument("--retries", type=int, default=12, help="tries of a command with a lost reply (default 12)")
    r.add_argument("--gps-wait", type=float, default=1.5, help="seconds to wait for a fresh GPS fix (default 1.5)")
    r.add_argument("--json", action="store_true", help="print the run summary as JSON")
    r.set_defaults(func=_guard(_run))

    s = dsub.add_parser("status", help="show the device's tray, hole, switches and counters")
    s.add_argument("--port", required=True, help=_PORT_HELP)
    s.add_argument("--json", action="store_true", help="print as JSON")
    s.set_defaults(func=_guard(_status))

    n = dsub.add_parser("new-tray", help="after fitting an empty tray: turn to hole 1 and start a new run")
    n.add_argument("--port", required=True, help=_PORT_HELP)
    n.add_argument("--log", default=None, help="sample log whose open run is closed")
    n.add_argument("--json", action="store_true", help="print as JSON")
    n.set_defaults(func=_guard(_new_tray))


def _guard(handler):
    """Turn a failing disk or database under a command into one leafkit error line."""
    import functools

    @functools.wraps(handler)
    def wrapped(args) -> int:
        import sqlite3

        from leafkit.errors import DeviceError, FileFormatError, LeafkitError

        try:
            return handler(args)
        except LeafkitError:  # already one line (DataNotFound is also an OSError: keep its own words)
            raise
        except sqlite3.Error as exc:
            raise FileFormatError(f"sample log {getattr(args, 'log', None)}: {exc}") from None
        except OSError as exc:
            raise DeviceError(f"{exc.__class__.__name__}: {exc}") from None

    return wrapped


def _holes(mask: int) -> str:
    from leafkit.device.protocol import mask_to_holes

    holes = mask_to_holes(mask)
    return ",".join(map(str, holes)) if holes else "-"


def _load_targets(path):
    import json
    from pathlib import Path

    from leafkit.device.run import targets_from_fusion
    from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter

    p = Path(path)
    if p.is_dir():
        raise DataNotFound(f"targets file {p} is a folder; name the JSON file")
    if not p.is_file():
        raise DataNotFound(f"targets file {p} does not exist")
    raw = p.read_bytes()
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise FileFormatError(f"targets file {p}: not JSON ({str(exc)[:200]})") from None
    try:
        targets, skipped = targets_from_fusion(doc)
    except ValueError as exc:
        raise FileFormatError(f"targets file {p}: expected a JSON list of {{\"leaf_angle_deg\", \"grasp\"}} "
                              f"objects or the output of 'leafkit fuse --json' ({exc})") from None
    if skipped and not targets:
        raise InvalidParameter(f"targets file {p}: no leaf to sample, all {skipped} leaf estimate(s) are empty")
    if not targets:  # `fuse --json` of a frame without leaves, or []: punching would sample nothing known
        raise InvalidParameter(f"targets file {p}: no leaf to sample (it holds no leaf estimate); leave out "
                               "--targets to take samples without a leaf angle or grasp point")
    if skipped:
        print(f"leafkit device run: {p}: {skipped} empty leaf estimate(s) skipped, {len(targets)} target(s) left",
              file=sys.stderr)
    import hashlib

    # the targets' name in the log: the same file content is the same job (a rerun finishes it)
    return targets, hashlib.sha1(raw).hexdigest()[:16]


def _run(args) -> int:
    from leafkit.cli import print_json
    from leafkit.device.gps import GpsReader
    from leafkit.device.link import EndEffector
    from leafkit.device.run import TrayFull, run_samples
    from leafkit.device.samplelog import SampleLog
    from leafkit.errors import number, positive

    positive("--timeout", args.timeout, "s")
    positive("--gps-wait", args.gps_wait, "s")
    number("--retries", args.retries, 0, 1000, integer=True)
    number("--samples", args.samples, 1, integer=True)
    targets, key = _load_targets(args.targets) if args.targets else (None, None)
    if targets is not None and len(targets) < args.samples:
        print(f"leafkit device run: {len(targets)} target(s) for {args.samples} samples: the last "
              f"{args.samples - len(targets)} are logged without a leaf angle or grasp point", file=sys.stderr)
    if targets is not None and len(targets) > args.samples:
        print(f"leafkit device run: {len(targets)} target(s) in {args.targets}; --samples {args.samples} takes "
              f"targets 1-{args.samples} (the others need a targets file of their own)", file=sys.stderr)
    # the log is opened (and locked) before the port, so that a second run on the same log never
    # touches a device the first one is driving; a log this command created is removed again when
    # it fails before a run starts (a wrong port, GPS or --samples), so that no empty log is left
    created = not os.path.lexists(args.log)
    log = SampleLog(args.log)
    ee = gps = None
    try:
        ee = EndEffector(args.port, timeout=args.timeout, retries=args.retries)
        gps = GpsReader(args.gps, wait_s=args.gps_wait) if args.gps else None
        try:
            result = run_samples(ee, log, args.samples, gps=gps, targets=targets, progress=not args.json,
                                 targets_key=key)
            code = 0
        except TrayFull as exc:
            result = exc.result
            print(f"leafkit device run: {exc}", file=sys.stderr)
            code = EXIT_TRAY_FULL
        if result.already_logged:
            print(f"leafkit device run: {result.already_logged} of the {args.samples} sample(s) for {args.targets} "
                  "were already in the log (an earlier run of this command): they were not taken again",
                  file=sys.stderr)
        summary = result.as_dict()
        summary["log"] = str(log.path)
        summary["exit"] = code
        states = {r["id"]: r["gps_state"] for r in log.samples(result.run_id)}
        gps_counts = {k: sum(1 for t in result.taken if states.get(t["id"]) == k) for k in ("ok", "stale", "none")}
        summary["gps_states"] = gps_counts
        if gps is not None:
            summary["gps_port_failures"] = gps.port_failures
        if args.json:
            print_json(summary)
        else:
            stored = sum(1 for t in result.taken if t["status"] == "stored")
            flagged = [t["hole"] for t in result.taken if t["status"] == "flagged"]
            holes = ",".join(str(t["hole"]) for t in result.taken) or "-"
            print(f"run {result.run_id} (tray {result.tray}): took {len(result.taken)} sample(s) at hole(s) {holes}: "
                  f"{stored} stored, {len(flagged)} flagged{' ' + str(flagged) if flagged else ''}; "
                  f"{result.holes_used} of {ee.holes} holes used; log {log.path}")
            if result.taken and gps_counts["ok"] < len(result.taken):
                why = " (no --gps given)" if gps is None else (
                    f" (the GPS port failed {gps.port_failures} time(s))" if gps.port_failures else "")
                print(f"  GPS: {gps_counts['ok']} ok, {gps_counts['stale']} stale (last fix), {gps_counts['none']} "
                      f"without a position{why}")
            for ch in result.reconciled:
                print(f"  settled from the device state: hole {ch['hole']} {ch['status']}")
        return code
    finally:
        if gps is not None:
            gps.close()
        if ee is not None:
            ee.close()
        log.close(remove_if_empty=created)


def _status(args) -> int:
    from leafkit.cli import print_json
    from leafkit.device.link import EndEffector

    with EndEffector(args.port) as ee:
        st = ee.status()
        info = ee.info
    doc = {"port": args.port, "firmware": info.get("fw"), "protocol": int(info.get("proto", 0)),
           "holes": int(info["holes"]), "steps_per_hole": int(info["sph"]), "tray": st.tray, "hole": st.hole,
           "filled": _holes(st.filled), "uncertain": _holes(st.unc),
           "used": bin(st.filled | st.unc).count("1"), "homed": st.homed, "lid_closed": st.lid_closed,
           "coil_cooling_ms": st.cool_ms, "boots": st.boots}
    if args.json:
        print_json(doc)
    else:
        print(f"end effector at {args.port}: firmware {doc['firmware']}, protocol {doc['protocol']}, {doc['holes']} "
              f"holes, {doc['steps_per_hole']} steps per hole")
        print(f"tray {st.tray}: hole {st.hole} under the punch; {doc['used']} of {doc['holes']} used "
              f"(filled {doc['filled']}; uncertain {doc['uncertain']})")
        print(f"homed {'yes' if st.homed else 'no'}, lid {'closed' if st.lid_closed else 'OPEN'}, "
              f"coil cooling {st.cool_ms} ms, {st.boots} boot(s)")
    return 0


def _new_tray(args) -> int:
    from leafkit.cli import print_json
    from leafkit.device.link import EndEffector
    from leafkit.device.run import new_tray
    from leafkit.device.samplelog import SampleLog

    created = bool(args.log) and not os.path.lexists(args.log)
    log = SampleLog(args.log) if args.log else None
    try:
        with EndEffector(args.port) as ee:
            tray = new_tray(ee, log)
    finally:
        if log is not None:
            log.close(remove_if_empty=created)  # a wrong port leaves no new, empty log
    if args.json:
        print_json({"port": args.port, "tray": tray, "hole": 1})
    else:
        print(f"new tray {tray} at hole 1; ready to sample")
    return 0
