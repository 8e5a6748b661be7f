"""Many simulated runs with faults, audited against the simulator's ground truth.

:func:`simulate_campaign` drives :func:`leafkit.device.run.run_samples` on a
fresh simulated end effector per run (``sim://?faults=...&seed=...``) and a
simulated GPS, fills each tray, and audits the log against what the
simulator knows physically happened (leaf discs per hole), which the host
software never sees:

* lost: a hole holds a disc but the log has no stored or flagged sample for it
* phantom: the log says "stored" for a hole that holds no disc
* duplicated: more than one live sample for a (run, hole)
* double punches: a hole that received more than one disc; misplaced: a punch between holes
* unlabelled: a sample without its time, or whose GPS state is not recorded
  (an "ok" fix without a position counts too)
* coil violations: a solenoid pulse over its limit, or too short a rest before one

An operator restart (a run that stopped with a DeviceError and is started
again, as a field team would) is counted, not hidden.  Everything is synthetic.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from leafkit.device.samplelog import SampleLog
from leafkit.device.timing import coil_violations
from leafkit.errors import DeviceError, InvalidParameter


def audit_run(log: SampleLog, run_id: int, discs: list[int], misplaced: int = 0, coil: list[str] | None = None) -> dict:
    """Compare one run's log with the physical tray ``discs`` (discs per hole, index 0 = hole 1).

    ``coil`` lists violations of the solenoid's pulse limit or duty-cycle guard
    (:func:`leafkit.device.timing.coil_violations`).
    """
    rows = log.samples(run_id, statuses=("stored", "flagged"))
    intents = log.samples(run_id, statuses=("intent",))
    per_hole = Counter(r["hole"] for r in rows)
    lost = [h for h, d in enumerate(discs, start=1) if d > 0 and per_hole[h] == 0]
    phantom = [r["hole"] for r in rows if r["status"] == "stored" and discs[r["hole"] - 1] == 0]
    dup = [h for h, c in per_hole.items() if c > 1]
    unlabelled = [r["hole"] for r in rows if not r["utc"] or r["gps_state"] not in ("ok", "stale", "none")
                  or (r["gps_state"] == "ok" and (r["lat"] is None or r["lon"] is None or not r["fix_quality"]))]
    return {"samples": len(rows), "stored": sum(r["status"] == "stored" for r in rows),
            "flagged": sum(r["status"] == "flagged" for r in rows), "open_intents": len(intents),
            "lost": lost, "phantom": phantom, "duplicated": dup, "double_punches": [h for h, d in
                                                                                    enumerate(discs, 1) if d > 1],
            "misplaced": misplaced, "unlabelled": unlabelled, "coil_violations": list(coil or []),
            "gps": dict(Counter(r["gps_state"] for r in rows))}


def simulate_campaign(runs: int = 100, faults: str = "default", seed: int = 0, log_path: str | Path | None = None,
                      gps: str = "outage=0.05&silent=0.05", samples: int = 20, max_restarts: int = 5,
                      progress: bool = False) -> dict:
    """Simulate ``runs`` runs of ``samples`` samples with ``faults``; return totals and per-run audits.

    ``log_path`` defaults to an SQLite database in memory (the log on disk is tested elsewhere;
    here only speed matters).
    """
    from leafkit.device.gps import GpsReader
    from leafkit.device.link import EndEffector
    from leafkit.device.run import TrayFull, run_samples

    if int(runs) < 1:
        raise InvalidParameter(f"runs must be >= 1, got {runs!r}")
    log = SampleLog(":memory:" if log_path is None else log_path, durable=False)
    totals: Counter = Counter()
    fault_counts: Counter = Counter()
    link: Counter = Counter()
    refusals: Counter = Counter()
    audits = []
    t0 = time.perf_counter()
    it = range(int(runs))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="simulated runs", unit="run")
    try:
        for i in it:
            s = int(seed) * 100_003 + i
            ee = EndEffector(f"sim://?faults={faults}&seed={s}")
            reader = GpsReader(f"sim://gps?seed={s}&{gps}" if gps else "sim://gps")
            restarts = 0
            while True:
                try:
                    run_samples(ee, log, samples, gps=reader)
                    break
                except TrayFull:
                    break
                except DeviceError:
                    restarts += 1
                    if restarts > max_restarts:
                        raise
            run_id = log.runs()[-1]["id"]
            world, cfg = ee.port.sim.world, ee.port.sim.cfg
            coil = coil_violations(world.pulses, cfg.max_pulse_ms, cfg.duty_pct)
            a = audit_run(log, run_id, world.discs, world.misplaced, coil)
            a.update(run=run_id, seed=s, restarts=restarts)
            audits.append(a)
            for k in ("samples", "stored", "flagged", "open_intents", "restarts", "misplaced"):
                totals[k] += a[k]
            for k in ("lost", "phantom", "duplicated", "double_punches", "unlabelled", "coil_violations"):
                totals[k] += len(a[k])
            for k, v in a["gps"].items():
                totals["gps_" + k] += v
            fault_counts.update(ee.port.sim.counts)
            link.update({k: v for k, v in ee.stats.items()})
            link["boots_seen"] += ee.boots_seen
            refusals.update(ee.refusals)
            log.close_run(run_id, "campaign")
            reader.close()
            ee.close()
    finally:
        log.close()
    return {"synthetic": True, "runs": int(runs), "samples_per_run": samples, "faults": faults,
            "seconds": round(time.perf_counter() - t0, 3), "totals": dict(totals), "faults_injected": dict(fault_counts),
            "link": dict(link), "refusals": dict(refusals), "audits": audits}
