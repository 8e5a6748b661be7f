"""Timing of a simulated 20-sample run: pulses, moves and the coil's duty-cycle guard."""

from __future__ import annotations

from leafkit.device import EndEffector
from leafkit.device.run import run_samples
from leafkit.device.samplelog import SampleLog
from leafkit.device.timing import coil_violations, segments


def test_twenty_sample_run_timeline():
    ee = EndEffector("sim://?trace=1")
    log = SampleLog(":memory:", durable=False)
    try:
        run_samples(ee, log, 20)
    except Exception as exc:  # the tray is full after 20: that is the expected end
        assert "tray full" in str(exc)
    sim = ee.port.sim
    segs = segments(sim.trace, step_ms=sim.cfg.step_ms)
    punches = [s for s in segs if s["kind"] == "punch"]
    moves = [s for s in segs if s["kind"] == "move"]
    assert [p["hole"] for p in punches] == list(range(1, 21))
    assert all(p["end_ms"] - p["start_ms"] == sim.cfg.pulse_ms for p in punches)
    # one move of 10 steps (18 deg) after each of the first 19 punches; none after the last
    after = [m for m in moves if m["start_ms"] >= punches[0]["end_ms"]]
    assert [m["steps"] for m in after] == [10] * 19
    assert all(m["end_ms"] - m["start_ms"] == 10 * sim.cfg.step_ms for m in after)
    # the duty-cycle guard: >= 3 x 60 ms of rest between pulses at 25 %
    gaps = [b["start_ms"] - a["end_ms"] for a, b in zip(punches, punches[1:], strict=False)]
    assert min(gaps) >= 180
    assert coil_violations(sim.world.pulses, sim.cfg.max_pulse_ms, sim.cfg.duty_pct) == []
    # on-time over whole cycles (pulse start to pulse start) never exceeds 25 %
    duty = sum(p["end_ms"] - p["start_ms"] for p in punches[:-1]) / (punches[-1]["start_ms"] - punches[0]["start_ms"])
    assert 0.2 < duty <= 0.25


def test_coil_violations_are_found():
    assert coil_violations([(0, 60), (300, 360)], 150, 25) == []
    bad = coil_violations([(0, 60), (100, 160), (400, 600)], 150, 25)
    assert len(bad) == 2 and "40 ms after" in bad[0] and "200 ms > 150 ms" in bad[1]
