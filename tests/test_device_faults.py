"""Must show: 1,000 randomized simulated runs with faults lose, double and mislabel nothing.

The audit compares the sample log with the simulator's ground truth (leaf discs per hole),
which the host software never sees.
"""

from __future__ import annotations

import pytest

from leafkit.device.campaign import audit_run, simulate_campaign
from leafkit.device.firmware_sim import Faults
from leafkit.errors import InvalidParameter


def _assert_clean(report):
    t = report["totals"]
    runs, per = report["runs"], report["samples_per_run"]
    assert t["lost"] == 0, [a for a in report["audits"] if a["lost"]][:3]
    assert t["phantom"] == 0, [a for a in report["audits"] if a["phantom"]][:3]
    assert t["duplicated"] == 0
    assert t["double_punches"] == 0 and t["misplaced"] == 0
    assert t["unlabelled"] == 0
    assert t["coil_violations"] == 0, [a["coil_violations"] for a in report["audits"] if a["coil_violations"]][:3]
    assert t["open_intents"] == 0
    assert t["samples"] == runs * per  # every tray filled, every sample labelled once
    assert t["gps_ok"] + t.get("gps_stale", 0) + t.get("gps_none", 0) == t["samples"]


def test_thousand_randomized_runs_with_faults(tmp_path):
    report = simulate_campaign(runs=1000, faults="default", seed=2021)
    _assert_clean(report)
    f = report["faults_injected"]
    # the faults really happened, in the hundreds to thousands
    for name in Faults.NAMES:
        assert f[name] >= 300, (name, f)
    # ... and the GPS was sometimes stale or missing, and recorded so
    assert report["totals"]["gps_stale"] > 0 and report["totals"]["gps_none"] > 0
    assert report["totals"]["restarts"] == 0, "the link rode out every fault without an operator restart"
    print({"seconds": report["seconds"], "totals": report["totals"], "faults_injected": f})


@pytest.mark.parametrize("spec", ["lost:0.005", "garble:0.005", "delay:0.3", "disconnect:0.2", "reboot:0.3",
                                  "stall:0.4", "lid:0.3"])
def test_each_fault_alone_at_a_high_rate(spec, tmp_path):
    report = simulate_campaign(runs=8, faults=spec, seed=5, log_path=tmp_path / "log.sqlite")
    _assert_clean(report)
    name = spec.split(":")[0]
    assert report["faults_injected"][name] > 0


def test_reboots_mid_command_leave_flagged_or_confirmed_samples(tmp_path):
    report = simulate_campaign(runs=30, faults="reboot:0.5", seed=11, log_path=tmp_path / "log.sqlite")
    _assert_clean(report)
    t = report["totals"]
    assert report["link"]["boots_seen"] > 30  # resets really happened mid-run
    assert t["flagged"] > 0  # some punches were cut by a reset: flagged for the lab, not lost, not doubled


def test_audit_catches_a_lost_and_a_doubled_sample(tmp_path):
    """The audit itself must be able to fail (else the campaign proves nothing)."""
    from leafkit.device.gps import Fix
    from leafkit.device.samplelog import SampleLog

    log = SampleLog(tmp_path / "a.sqlite", durable=False)
    run = log.open_run("sim://", 1, 4)["id"]
    for h in (1, 2):
        log.confirm(log.intent(run, h, Fix(state="ok", quality=4, lat=1.0, lon=2.0)))
    a = audit_run(log, run, discs=[1, 2, 1, 0])
    assert a["lost"] == [3] and a["double_punches"] == [2] and a["phantom"] == []
    b = audit_run(log, run, discs=[1, 0, 0, 0])
    assert b["phantom"] == [2]


def test_fault_spec_is_checked():
    assert Faults.parse("lost:0.1,stall:0.2").stall == 0.2
    with pytest.raises(InvalidParameter, match="nonsense"):
        Faults.parse("nonsense:0.1")
    with pytest.raises(InvalidParameter, match="lost:2"):
        Faults.parse("lost:2")
    with pytest.raises(InvalidParameter, match="runs"):
        simulate_campaign(runs=0)
