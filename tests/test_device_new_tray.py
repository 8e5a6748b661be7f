"""A sample in flight when the tray is swapped reaches the label sheet: settled from the device
while it still knows the old tray, or flagged when nobody can ask it any more."""

from __future__ import annotations

from leafkit.device.gps import Fix
from leafkit.device.link import EndEffector
from leafkit.device.run import new_tray, run_samples
from leafkit.device.samplelog import SampleLog


def _in_flight(ee, log, punch: bool) -> tuple[int, int]:
    """Take two samples, then leave a third as a crash would: intent written, punch sent (or not),
    nothing confirmed."""
    run_samples(ee, log, 2)
    st = ee.status()
    run = log.open_runs()[-1]
    sid = log.intent(run["id"], st.hole, Fix.missing())
    if punch:
        assert ee.sample(st.hole).ok
    return sid, st.hole


def _status(log, sid):
    return {r["id"]: r for r in log.samples()}[sid]["status"]


def test_new_tray_settles_a_punched_sample_from_the_old_tray(tmp_path):
    with EndEffector(f"sim://?state={tmp_path / 'dev.json'}") as ee, SampleLog(tmp_path / "s.sqlite") as log:
        sid, hole = _in_flight(ee, log, punch=True)
        assert hole == 3 and _status(log, sid) == "intent"
        new_tray(ee, log)
        assert _status(log, sid) == "stored"  # the device said hole 3 of the old tray is filled
        assert [r["hole"] for r in log.export_rows()] == [1, 2, 3]
        assert not log.open_runs() and not log.samples(statuses=("intent",))


def test_new_tray_aborts_a_sample_that_was_never_punched(tmp_path):
    with EndEffector(f"sim://?state={tmp_path / 'dev.json'}") as ee, SampleLog(tmp_path / "s.sqlite") as log:
        sid, _ = _in_flight(ee, log, punch=False)
        new_tray(ee, log)
        assert _status(log, sid) == "aborted"
        assert [r["hole"] for r in log.export_rows()] == [1, 2]


def test_new_tray_without_the_log_then_a_run_flags_the_old_trays_sample(tmp_path):
    with EndEffector(f"sim://?state={tmp_path / 'dev.json'}") as ee, SampleLog(tmp_path / "s.sqlite") as log:
        sid, _ = _in_flight(ee, log, punch=True)
        old_run = log.open_runs()[-1]["id"]
        new_tray(ee)  # the operator forgot --log: the device's old tray state is gone
        run_samples(ee, log, 1)  # the next run closes the old tray's run
        rows = {r["id"]: r for r in log.samples()}
        assert rows[sid]["status"] == "flagged" and "check this hole" in rows[sid]["note"]
        sheet = log.export_rows()
        assert [(r["run"], r["hole"], r["status"]) for r in sheet if r["run"] == old_run] == [
            (old_run, 1, "stored"), (old_run, 2, "stored"), (old_run, 3, "flagged")]
        assert not log.samples(statuses=("intent",))


def test_refusals_of_a_run_are_not_reported_as_an_earlier_runs_samples(tmp_path):
    with EndEffector(f"sim://?state={tmp_path / 'dev.json'}&faults=lid:0.3&seed=7") as ee, \
            SampleLog(tmp_path / "s.sqlite") as log:
        res = run_samples(ee, log, 10, lid_wait_s=600)
        aborted = [r for r in log.samples() if r["status"] == "aborted"]
        assert len(res.taken) == 10
        assert aborted, "the fault made the device refuse some punches"
        assert res.reconciled == []  # nothing of an earlier call was settled


def test_export_names_the_samples_still_in_flight(tmp_path, capsys):
    import json

    from leafkit.cli import main

    log_path = tmp_path / "s.sqlite"
    with EndEffector(f"sim://?state={tmp_path / 'dev.json'}") as ee, SampleLog(log_path) as log:
        _in_flight(ee, log, punch=True)
    assert main(["samples", "export", "--log", str(log_path), "--csv", str(tmp_path / "l.csv"), "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["samples"] == 2 and json.loads(out.out)["in_flight"] == 1
    assert "1 sample(s) still in flight, not on the sheet (run 1 hole 3)" in out.err
    # settled by a run on the same device: on the sheet, no warning
    with EndEffector(f"sim://?state={tmp_path / 'dev.json'}") as ee, SampleLog(log_path) as log:
        run_samples(ee, log, 1)
    assert main(["samples", "export", "--log", str(log_path), "--csv", str(tmp_path / "l.csv")]) == 0
    out = capsys.readouterr()
    assert out.err == "" and "wrote 4 sample label(s)" in out.out
