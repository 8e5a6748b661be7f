"""The end effector as a field team uses it: reruns after a crash, the log's safety, GPS sentences as they come."""

from __future__ import annotations

import csv
import json
import shutil
import sqlite3

import pytest

from leafkit.cli import main
from leafkit.device.gps import GpsReader
from leafkit.device.link import EndEffector
from leafkit.device.run import Target, run_samples, targets_from_fusion
from leafkit.device.samplelog import SampleLog
from leafkit.errors import FileFormatError, InvalidParameter


class Crash(Exception):
    pass


def _crash_at(k):
    """on_event that raises when the k-th sample is about to be punched (its intent is written)."""
    seen = []

    def on_event(ev):
        if ev["event"] == "sample":
            seen.append(ev)
            if len(seen) == k:
                raise Crash
    return on_event


def test_the_same_targets_after_a_crash_finish_the_job_without_sampling_a_leaf_twice(tmp_path):
    url, path = f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "log.sqlite"
    targets = [Target(10.0 * (i + 1), (0.0, 0.0, 0.4 + i / 100)) for i in range(5)]
    with SampleLog(path) as log, EndEffector(url) as ee, pytest.raises(Crash):
        run_samples(ee, log, 5, targets=targets, targets_key="abc", on_event=_crash_at(4))
    with SampleLog(path) as log, EndEffector(url) as ee:
        r = run_samples(ee, log, 5, targets=targets, targets_key="abc")
        rows = log.export_rows()
    assert r.already_logged == 3  # holes 1-3 stored; the 4th was written but never punched (aborted)
    assert len(r.taken) == 2
    assert [row["leaf_angle_deg"] for row in rows] == [10.0, 20.0, 30.0, 40.0, 50.0]  # each leaf once, in order
    assert [row["hole"] for row in rows] == [1, 2, 3, 4, 5]
    # another targets file is another job: its first target comes first
    with SampleLog(path) as log, EndEffector(url) as ee:
        r2 = run_samples(ee, log, 1, targets=[Target(77.0)], targets_key="other")
        assert r2.already_logged == 0 and log.export_rows()[-1]["leaf_angle_deg"] == 77.0


def test_cli_rerun_with_the_same_targets_file(tmp_path, capsys):
    url, log = f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "log.sqlite"
    tf = tmp_path / "leaves.json"
    tf.write_text(json.dumps([{"leaf_angle_deg": a} for a in (10, 20, 30)]))
    argv = ["device", "run", "--port", url, "--log", str(log), "--samples", "3", "--targets", str(tf), "--json"]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(argv) == 0  # the job is done: nothing more is taken
    out = capsys.readouterr()
    assert json.loads(out.out)["taken"] == [] and "3 of the 3 sample(s)" in out.err
    with SampleLog(log, create=False) as lg:
        assert [r["leaf_angle_deg"] for r in lg.export_rows()] == [10.0, 20.0, 30.0]


def test_export_never_replaces_a_log(tmp_path, capsys):
    url, log = f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "log.sqlite"
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "2", "--json"]) == 0
    shutil.copy(log, tmp_path / "other.sqlite")
    before = log.read_bytes()
    for out, needle in ((log, "would replace the sample log itself"), (tmp_path / "other.sqlite", "not overwritten")):
        assert main(["samples", "export", "--log", str(log), "--csv", str(out)]) == 2
        assert needle in capsys.readouterr().err
    assert log.read_bytes() == before
    with SampleLog(log, create=False) as lg:
        assert len(lg.export_rows()) == 2
    assert main(["samples", "export", "--log", str(log), "--csv", str(tmp_path / "labels.csv")]) == 0
    assert len(list(csv.DictReader(open(tmp_path / "labels.csv")))) == 2


def test_reading_commands_never_write_into_a_database(tmp_path, capsys):
    foreign = tmp_path / "foreign.sqlite"
    db = sqlite3.connect(foreign)
    db.execute("create table t(x)")
    db.commit()
    db.close()
    before = foreign.read_bytes()
    assert main(["samples", "list", "--log", str(foreign)]) == 2
    assert "not a leafkit sample log" in capsys.readouterr().err
    assert main(["device", "run", "--port", "sim://", "--log", str(foreign), "--samples", "1"]) == 2
    assert foreign.read_bytes() == before and not (tmp_path / "foreign.sqlite-wal").exists()
    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")
    assert main(["samples", "list", "--log", str(empty)]) == 2 and empty.read_bytes() == b""
    capsys.readouterr()


def test_a_log_with_a_bad_schema_value_is_one_line(tmp_path, capsys):
    path = tmp_path / "log.sqlite"
    SampleLog(path).close()
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value='abc' WHERE key='schema'")
    db.commit()
    db.close()
    assert main(["samples", "list", "--log", str(path)]) == 2
    err = capsys.readouterr().err
    assert "has schema 'abc'" in err and "Traceback" not in err


def test_the_log_file_alone_holds_every_sample_written(tmp_path):
    # after a crash the records must not live only in log.sqlite-wal (a copy of the .sqlite alone lost them)
    url, path = f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "log.sqlite"
    log = SampleLog(path)
    with EndEffector(url) as ee:
        run_samples(ee, log, 3)
    shutil.copy(path, tmp_path / "copy.sqlite")  # the writer is still open, as in a crash
    with SampleLog(tmp_path / "copy.sqlite", create=False) as copy:
        assert [r["status"] for r in copy.samples()] == ["stored"] * 3
    log.close()


def test_one_writer_per_log(tmp_path):
    path = tmp_path / "log.sqlite"
    with SampleLog(path):
        with pytest.raises(FileFormatError, match="in use by another"):
            SampleLog(path)
        with SampleLog(path, create=False) as reader:  # reading while a run writes is fine
            assert reader.samples() == []
    SampleLog(path).close()  # released with the first


def test_a_full_tray_does_not_open_empty_runs(tmp_path, capsys):
    url, log = f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "log.sqlite"
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "20", "--json"]) == 0
    for _ in range(2):
        assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "1"]) == 3
    assert "tray full" in capsys.readouterr().err
    with SampleLog(log, create=False) as lg:
        assert len(lg.runs()) == 1


def test_targets_must_be_finite_and_well_formed(tmp_path, capsys):
    with pytest.raises(InvalidParameter, match="grasp point"):
        Target(grasp=(0.0, 0.0, float("inf")))
    with pytest.raises(ValueError, match="must be lists"):
        targets_from_fusion({"leaves": [{"status": "ok", "best_grasp_point": [1, 2, 3], "angles_deg": 5,
                                         "grasp_points": 7}]})
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    inf = tmp_path / "inf.json"
    inf.write_text('[{"leaf_angle_deg": 10, "grasp": [0, 0, Infinity]}]')
    missing = tmp_path / "nope.json"
    for f, needle in ((deep, "not JSON"), (inf, "grasp point"), (missing, "does not exist"), (tmp_path, "a folder")):
        rc = main(["device", "run", "--port", "sim://", "--log", str(tmp_path / "s.sqlite"), "--samples", "1",
                   "--targets", str(f)])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and needle in err and len(err.splitlines()) == 1 and "DataNotFound:" not in err, err


def test_retries(tmp_path, capsys):
    assert main(["device", "run", "--port", "sim://", "--log", str(tmp_path / "s.sqlite"), "--samples", "1",
                 "--retries", "-1"]) == 2
    assert "--retries" in capsys.readouterr().err
    # a board that resets when the port opens (the simulator's DTR reset) still answers with no retry
    assert main(["device", "run", "--port", "sim://", "--log", str(tmp_path / "s.sqlite"), "--samples", "1",
                 "--retries", "0", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["taken"]) == 1


def _nmea(body: str) -> bytes:
    cs = 0
    for ch in body.encode():
        cs ^= ch
    return f"${body}*{cs:02X}".encode()


@pytest.mark.parametrize("body", [
    "GPGGA,123519,,,,,1,08,0.9,545.4,M,46.9,M,,",                    # a fix without a position
    "GPGGA,123519,9107.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # latitude 91 deg
    "GPGGA,123519,4807.038,N,01131.000,E,1,1x,0.9,545.4,M,46.9,M,,",  # satellites not a number
    "GPGGA,123519,4807.038,N,01131.000,E,1,08,abc,545.4,M,46.9,M,,",  # HDOP not a number
    "GPGGA,123519,4807.038,N,01131.000,E,q,08,0.9,545.4,M,46.9,M,,",  # quality not a number
    "GPGGA,123519,4807.038,X,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # no N or S
    "GPGGA,123519,4899.999,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # 99 minutes
    # proprietary sentences cut short: pynmea2 indexes their fields without checking the count
    "PUBX", "PASH", "PSXN", "PTNL", "PVTX",
])
def test_checksum_valid_sentences_with_bad_fields_are_counted_and_skipped(body):
    g = GpsReader("loop://")
    try:
        assert g._feed(_nmea(body)) is None and g.bad_sentences == 1
        good = g._feed(_nmea("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"))
        assert good["lat"] == pytest.approx(48.1173) and good["lon"] == pytest.approx(11.516667) and good["sats"] == 8
    finally:
        g.close()


def test_a_bad_rmc_date_is_skipped_and_keeps_the_last_good_one():
    g = GpsReader("loop://")
    try:
        assert g._feed(_nmea("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W")) is None
        day = g._date
        assert day is not None and (day.year, day.month, day.day) == (1994, 3, 23)
        g._feed(_nmea("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,000000,003.1,W"))
        assert g._date == day and g.bad_sentences == 1
    finally:
        g.close()


def test_simulated_receiver_and_device_check_their_options(tmp_path, capsys):
    for gps in ("sim://gps?lat=nan", "sim://gps?lat=200"):
        rc = main(["device", "run", "--port", "sim://", "--gps", gps, "--log", str(tmp_path / "s.sqlite"),
                   "--samples", "1"])
        err = capsys.readouterr().err
        assert rc == 2 and "sim://gps position" in err and "Traceback" not in err
    for port in ("sim://?delay_ms=nan", "sim://?delay_ms=-1"):
        assert main(["device", "run", "--port", port, "--log", str(tmp_path / "s.sqlite"), "--samples", "1"]) == 2
        assert "delay_ms" in capsys.readouterr().err


def test_a_finished_job_is_not_taken_again_nor_its_untargeted_tail(tmp_path):
    url, path = f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "log.sqlite"
    three = [Target(10.0), Target(20.0), Target(30.0)]
    for _ in range(2):  # 3 targets for 5 samples, run twice: 5 samples in all
        with SampleLog(path) as log, EndEffector(url) as ee:
            r = run_samples(ee, log, 5, targets=three, targets_key="k")
    assert r.already_logged == 5 and r.taken == []
    with SampleLog(path, create=False) as log:
        assert [row["leaf_angle_deg"] for row in log.export_rows()] == [10.0, 20.0, 30.0, None, None]
    with SampleLog(path) as log, EndEffector(url) as ee:  # fewer samples asked than logged: none taken
        assert run_samples(ee, log, 2, targets=three, targets_key="k").already_logged == 2


def test_rerunning_a_job_that_filled_the_tray_is_done_not_tray_full(tmp_path, capsys):
    url, log = f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "log.sqlite"
    tf = tmp_path / "t.json"
    tf.write_text(json.dumps([{"leaf_angle_deg": a} for a in range(20)]))
    argv = ["device", "run", "--port", url, "--log", str(log), "--samples", "20", "--targets", str(tf)]
    assert main(argv) == 0
    assert main(argv) == 0
    assert "20 of the 20 sample(s)" in capsys.readouterr().err


def test_a_refused_log_keeps_nothing_open(tmp_path):
    foreign = tmp_path / "f.sqlite"
    db = sqlite3.connect(foreign)
    db.execute("create table x(y)")
    db.commit()
    db.close()
    for _ in range(3):  # the same refusal each time, not "in use by another run"
        with pytest.raises(FileFormatError, match="not a leafkit sample log"):
            SampleLog(foreign)
