"""Time `leafkit.cad.export` of every printable part against a plain cadquery export of the same solids.

Baseline: ``cadquery.exporters.export`` of each part to STL and STEP with cadquery's default settings
(0.1 mm linear / 0.1 rad angular deflection, no mesh check, no manifest, no atomic write).
Ours: STL at 0.05 mm chord tolerance with the trimesh checks, STEP, the assembly STEP and the manifest.
The parts' solids are built once beforehand (``build_seconds_once``; both sides start from the same
cached solids).  Each repetition hands the baseline fresh print-oriented copies of them, as ours
makes its own: OpenCASCADE keeps a shape's triangulation on the shape, so exporting the same objects
again would skip the meshing (a later STL export of a meshed shape is ~20x faster) and time work a
real export does.  The two sides alternate (baseline first on even repetitions), after one untimed
warm-up repetition of each.  Prints JSON with the median seconds of each, their spread and their ratio.

    .venv/bin/python benchmarks/bench_cad.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def fresh_shapes(p, names=None) -> dict:
    """Print-oriented copies of the printable parts, carrying no triangulation from an earlier export."""
    from leafkit import cad
    from leafkit.cad import export

    return {n: export.print_oriented(n, p) for n in (names or cad.PRINTABLE)}


def baseline_export(p, out: Path, names=None) -> None:
    """cadquery's own export of each part, STL and STEP, default settings."""
    import cadquery as cq

    for n, s in fresh_shapes(p, names).items():
        cq.exporters.export(s, str(out / f"{n}.stl"))
        cq.exporters.export(s, str(out / f"{n}.step"))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="JSON output (the only output: accepted so that every benchmark takes the same flags, as make bench passes it)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    from leafkit import cad
    from leafkit.cad import export

    p = cad.load()
    t0 = time.perf_counter()
    fresh_shapes(p)  # builds (and caches) every solid
    build_s = time.perf_counter() - t0

    def ours(out: Path) -> None:
        export.export(p, out, progress=False)

    sides = (("baseline_cadquery_export", lambda out: baseline_export(p, out)), ("leafkit_cad_export", ours))
    for _, fn in sides:  # warm-up: imports (trimesh), the assembly, first-call costs
        with tempfile.TemporaryDirectory() as tmp:
            fn(Path(tmp))
    times: dict[str, list[float]] = {"baseline_cadquery_export": [], "leafkit_cad_export": []}
    for r in range(args.repeat):
        for name, fn in sides if r % 2 == 0 else sides[::-1]:
            with tempfile.TemporaryDirectory() as tmp:
                t = time.perf_counter()
                fn(Path(tmp))
                times[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(json.dumps({
        "benchmark": "cad export, 9 printable parts (STL + STEP) + assembly STEP",
        "build_seconds_once": build_s,
        "median_seconds": med,
        "seconds": times,
        "ratio_leafkit_over_baseline": med["leafkit_cad_export"] / med["baseline_cadquery_export"],
        "repeat": args.repeat,
    }, indent=2))


if __name__ == "__main__":
    main()
