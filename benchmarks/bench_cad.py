"""Time `leafkit.cad.export` of every printable part against a plain cadquery export of the same solids.

Baseline: ``cadquery.exporters.export`` of each part to STL and STEP with cadquery's default settings
(0.1 mm linear / 0.1 rad angular deflection, no mesh check, no manifest, no atomic write).
Ours: STL at 0.05 mm chord tolerance with the trimesh checks, STEP, the assembly STEP and the manifest.
Parts are built once beforehand (both sides export the same cached solids).  Prints JSON with the
median seconds of each and their ratio.

    .venv/bin/python benchmarks/bench_cad.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="JSON output (the only output: accepted so that every benchmark takes the same flags, as make bench passes it)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    import cadquery as cq

    from leafkit import cad
    from leafkit.cad import export

    p = cad.load()
    t0 = time.perf_counter()
    shapes = {n: export.print_oriented(n, p) for n in cad.PRINTABLE}
    build_s = time.perf_counter() - t0

    def baseline(out: Path) -> None:
        for n, s in shapes.items():
            cq.exporters.export(s, str(out / f"{n}.stl"))
            cq.exporters.export(s, str(out / f"{n}.step"))

    def ours(out: Path) -> None:
        export.export(p, out, progress=False)

    times: dict[str, list[float]] = {"baseline_cadquery_export": [], "leafkit_cad_export": []}
    for _ in range(args.repeat):
        for name, fn in (("baseline_cadquery_export", baseline), ("leafkit_cad_export", ours)):
            with tempfile.TemporaryDirectory() as tmp:
                t = time.perf_counter()
                fn(Path(tmp))
                times[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(json.dumps({
        "benchmark": "cad export, 9 printable parts (STL + STEP) + assembly STEP",
        "build_seconds_once": build_s,
        "median_seconds": med,
        "ratio_leafkit_over_baseline": med["leafkit_cad_export"] / med["baseline_cadquery_export"],
        "repeat": args.repeat,
    }, indent=2))


if __name__ == "__main__":
    main()
