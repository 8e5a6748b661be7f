"""Speed of the simulated end effector: runs per second with every fault vs. without faults.

Prints JSON: the median seconds (CPU process time and wall) of ``repeats`` campaigns of ``runs``
20-sample runs, for the baseline (faults=none) and for faults=default, and their ratio; and the CPU
seconds that 1,000 faulty runs (the acceptance test) take at this speed.

    .venv/bin/python benchmarks/bench_device.py [--runs 100] [--repeats 3]

The two settings alternate (baseline first on even repeats, faults first on odd ones), after an
untimed warm-up campaign of each (imports, first calls); ``*_range`` give the fastest and slowest
campaign's CPU seconds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from leafkit.device.campaign import simulate_campaign


def _one(runs: int, faults: str, seed: int) -> tuple[float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    simulate_campaign(runs=runs, faults=faults, seed=seed)
    return time.process_time() - c0, time.perf_counter() - w0


def _time_both(runs: int, repeats: int) -> dict[str, tuple[float, float, float, float]]:
    """Median (CPU, wall) seconds and (min, max) CPU seconds of each setting, the two alternating (so that load from other
    programs on a shared machine falls on both)."""
    got: dict[str, list[tuple[float, float]]] = {"none": [], "default": []}
    for faults in got:  # warm-up, not timed
        simulate_campaign(runs=min(runs, 5), faults=faults, seed=10_000)
    for r in range(repeats):
        for faults in ("none", "default") if r % 2 == 0 else ("default", "none"):
            got[faults].append(_one(runs, faults, r))
    return {k: (statistics.median(c for c, _ in v), statistics.median(w for _, w in v),
                min(c for c, _ in v), max(c for c, _ in v)) for k, v in got.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="JSON output (the only output: accepted so that every benchmark takes the same flags, as make bench passes it)")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    t = _time_both(a.runs, a.repeats)
    (base_cpu, base_wall, *base_range), (cpu, wall, *rng) = t["none"], t["default"]
    print(json.dumps({
        "synthetic": True, "runs": a.runs, "samples_per_run": 20, "repeats": a.repeats,
        "baseline": {"name": "simulated runs without faults", "cpu_s": round(base_cpu, 3), "wall_s": round(base_wall, 3),
                     "cpu_s_range": [round(x, 3) for x in base_range]},
        "faults_default": {"cpu_s": round(cpu, 3), "wall_s": round(wall, 3), "cpu_s_range": [round(x, 3) for x in rng]},
        "ratio_cpu_faults_vs_baseline": round(cpu / base_cpu, 3),
        "cpu_s_per_1000_faulty_runs": round(cpu / a.runs * 1000, 2),
    }, indent=2))


if __name__ == "__main__":
    main()
