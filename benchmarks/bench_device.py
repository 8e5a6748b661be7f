"""Speed of the simulated end effector: runs per second with every fault vs. without faults.

Prints JSON: the median seconds (CPU process time and wall) of ``repeats`` campaigns of ``runs``
20-sample runs, for the baseline (faults=none) and for faults=default, and their ratio; and the CPU
seconds that 1,000 faulty runs (the acceptance test) take at this speed.

    .venv/bin/python benchmarks/bench_device.py [--runs 100] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from leafkit.device.campaign import simulate_campaign


def _time(runs: int, faults: str, repeats: int) -> tuple[float, float]:
    cpu, wall = [], []
    for r in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        simulate_campaign(runs=runs, faults=faults, seed=r)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    base_cpu, base_wall = _time(a.runs, "none", a.repeats)
    cpu, wall = _time(a.runs, "default", a.repeats)
    print(json.dumps({
        "synthetic": True, "runs": a.runs, "samples_per_run": 20, "repeats": a.repeats,
        "baseline": {"name": "simulated runs without faults", "cpu_s": round(base_cpu, 3), "wall_s": round(base_wall, 3)},
        "faults_default": {"cpu_s": round(cpu, 3), "wall_s": round(wall, 3)},
        "ratio_cpu_faults_vs_baseline": round(cpu / base_cpu, 3),
        "cpu_s_per_1000_faulty_runs": round(cpu / a.runs * 1000, 2),
    }, indent=2))


if __name__ == "__main__":
    main()
