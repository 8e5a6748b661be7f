"""The sample log: WAL, intent before the punch, one live sample per hole, settling, export."""

from __future__ import annotations

import csv
import sqlite3

import pytest

from leafkit.device.gps import Fix
from leafkit.device.link import Status
from leafkit.device.run import reconcile
from leafkit.device.samplelog import EXPORT_COLUMNS, SampleLog
from leafkit.errors import DataNotFound, DeviceError, FileFormatError, InvalidParameter

OK = Fix(state="ok", quality=4, lat=40.1, lon=-88.2, alt=220.0, age_s=0.0, gps_utc="2021-06-01T15:00:00+00:00")


def _st(filled=0, unc=0, hole=1):
    return Status(tray=1, hole=hole, filled=filled, unc=unc, homed=True, lid_closed=True, cool_ms=0, boots=1)


def test_wal_and_schema(tmp_path):
    log = SampleLog(tmp_path / "s.sqlite")
    assert log.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert log.db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    cols = {r[1] for r in log.db.execute("PRAGMA table_info(samples)")}
    assert {"run", "hole", "utc", "lat", "lon", "alt", "fix_quality", "leaf_angle_deg", "grasp_x", "status"} <= cols


def test_one_live_sample_per_hole(tmp_path):
    log = SampleLog(tmp_path / "s.sqlite")
    run = log.open_run("sim://", 1, 20)["id"]
    sid = log.intent(run, 3, OK)
    with pytest.raises(InvalidParameter, match="hole 3"):
        log.intent(run, 3, OK)
    log.abort(sid, "not punched")
    sid2 = log.intent(run, 3, OK)  # the hole may be sampled again once the first try is aborted
    log.confirm(sid2)
    with pytest.raises(InvalidParameter, match="stored"):
        log.confirm(sid2)
    with pytest.raises(InvalidParameter, match="hole must be an integer from 1 to 20"):
        log.intent(run, 21, OK)
    # the database itself refuses a duplicate, whoever writes it
    with pytest.raises(sqlite3.IntegrityError):
        log.db.execute("INSERT INTO samples(run, hole, utc, gps_state, status) VALUES (?, 3, 'x', 'none', 'stored')",
                       (run,))


@pytest.mark.parametrize("call, match", [
    (lambda log, run: log.open_run("sim://", 2, 40), "holes must be an integer from 1 to 32"),
    (lambda log, run: log.open_run("sim://", 2.5, 20), "tray must be an integer"),
    (lambda log, run: log.intent(run, 2.7, OK), "hole must be an integer"),  # int() made it hole 2
    (lambda log, run: log.intent(run, "x", OK), "hole must be an integer"),
    (lambda log, run: log.intent(run, 4, None), r"fix must be a leafkit\.device\.gps\.Fix"),
    (lambda log, run: log.intent(run, 4, Fix(state="bogus")), "fix state must be one of ok, stale, none"),
    (lambda log, run: log.intent(run, 4, OK, grasp=(120, -40, 650)), r"in metres.*millimetres / 1000"),
    (lambda log, run: log.intent(run, 4, OK, grasp=(0.1, "a", 0.3)), "grasp point must be"),
    (lambda log, run: log.intent(run, 4, OK, grasp=(10**400, 0, 0.3)), "grasp point must be"),  # past a float's range
    (lambda log, run: log.intent(run, 4, OK, leaf_angle_deg=400), r"leaf_angle_deg must be a number in \[0, 180\]"),
])
def test_what_the_log_would_store_wrongly_is_refused(tmp_path, call, match):
    log = SampleLog(tmp_path / "s.sqlite")
    run = log.open_run("sim://", 1, 20)["id"]
    with pytest.raises(InvalidParameter, match=match):
        call(log, run)
    # nothing was written, and the log still takes a good sample at that hole
    assert log.samples() == [] and [r["id"] for r in log.runs()] == [run]
    sid = log.intent(run, 4, OK, grasp=(0.12, -0.04, 0.65), leaf_angle_deg=12.5)
    row = log.samples()[0]
    assert row["id"] == sid and row["hole"] == 4 and (row["grasp_x"], row["leaf_angle_deg"]) == (0.12, 12.5)


def test_open_run_follows_the_device_tray(tmp_path):
    log = SampleLog(tmp_path / "s.sqlite")
    a = log.open_run("sim://", 1, 20)["id"]
    assert log.open_run("sim://", 1, 20)["id"] == a
    b = log.open_run("sim://", 2, 20)["id"]
    assert b != a and log.run(a)["ended_utc"] is not None and "tray 2" in log.run(a)["end_reason"]


def test_reconcile_settles_intents_from_the_device_state(tmp_path):
    log = SampleLog(tmp_path / "s.sqlite")
    run = log.open_run("sim://", 1, 20)["id"]
    ids = {h: log.intent(run, h, OK) for h in (1, 2, 3)}
    changes = reconcile(log, run, _st(filled=0b001, unc=0b010, hole=3), 20)
    assert {c["hole"]: c["status"] for c in changes} == {1: "stored", 2: "flagged", 3: "aborted"}
    rows = {r["id"]: r for r in log.samples(run)}
    assert rows[ids[1]]["status"] == "stored" and "device state" in rows[ids[1]]["note"]
    assert rows[ids[2]]["status"] == "flagged" and "check this hole" in rows[ids[2]]["note"]
    # a log that claims a sample the device does not have is not silently accepted
    with pytest.raises(DeviceError, match=r"hole\(s\) \[1\]"):
        reconcile(log, run, _st(filled=0, unc=0b010), 20)


def test_export_label_sheet(tmp_path):
    log = SampleLog(tmp_path / "s.sqlite")
    run = log.open_run("sim://", 7, 20, synthetic=True)["id"]
    log.confirm(log.intent(run, 1, OK, leaf_angle_deg=36.0, grasp=(0.01, -0.02, 0.35)))
    log.flag(log.intent(run, 2, Fix(state="stale", quality=0, lat=40.1, lon=-88.2, age_s=4.0)), "check")
    log.abort(log.intent(run, 3, Fix.missing()), "not punched")
    n = log.export_csv(tmp_path / "labels.csv")
    assert n == 2
    with open(tmp_path / "labels.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == EXPORT_COLUMNS
    assert [r["label"] for r in rows] == ["R0001-T0007-H01", "R0001-T0007-H02"]
    assert rows[0]["leaf_angle_deg"] == "36.0" and rows[0]["grasp_z_m"] == "0.35" and rows[0]["gps_state"] == "ok"
    assert rows[1]["status"] == "flagged" and rows[1]["gps_state"] == "stale" and rows[1]["gps_age_s"] == "4.0"
    assert all(r["synthetic"] == "True" for r in rows)


def test_bad_files(tmp_path):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database" * 100)
    with pytest.raises(FileFormatError, match="junk.sqlite"):
        SampleLog(junk)
    with pytest.raises(DataNotFound, match="missing.sqlite"):
        SampleLog(tmp_path / "missing.sqlite", create=False)


def _log_of(path, n):
    log = SampleLog(path)
    run = log.open_run("sim://", 1, 20, synthetic=True)["id"]
    for hole in range(1, n + 1):
        log.confirm(log.intent(run, hole, OK, leaf_angle_deg=30.0 + hole))
    log.close()
    return path.read_bytes()


@pytest.mark.parametrize("create", [False, True])
def test_a_damaged_copy_is_refused_not_read_short(tmp_path, create):
    """A copy cut short by one byte opens, and SQLite's quick_check passes, but the samples indexed in
    the lost page drop out of every query. It is refused (also for writing) and the file is left as it is."""
    good = _log_of(tmp_path / "good.sqlite", 15)
    cut = tmp_path / "cut.sqlite"
    cut.write_bytes(good[:-1])
    with pytest.raises(FileFormatError, match="cut short"):
        SampleLog(cut, create=create)
    assert cut.read_bytes() == good[:-1]
    # a page overwritten in place (the same size): SQLite's integrity check names what is wrong
    page = int.from_bytes(good[16:18], "big")
    bad = bytearray(good)
    bad[-page + 8:-page + 40] = b"\xff" * 32  # the last page's cell pointers
    garbled = tmp_path / "garbled.sqlite"
    garbled.write_bytes(bytes(bad))
    with pytest.raises(FileFormatError, match="garbled.sqlite"):
        SampleLog(garbled, create=create)
    assert garbled.read_bytes() == bytes(bad)
    # the original reads whole
    with SampleLog(tmp_path / "good.sqlite", create=False) as log:
        assert len(log.export_rows()) == 15


def test_a_database_error_under_samples_is_one_line_and_writes_nothing(tmp_path, capsys):
    """Text that is not UTF-8 in a column (another tool, a damaged page that passes the integrity
    check): `leafkit samples` says so in one line and leaves no label sheet."""
    from leafkit.cli import main

    path = tmp_path / "log.sqlite"
    _log_of(path, 2)
    con = sqlite3.connect(path)
    con.execute("UPDATE samples SET note=CAST(x'fffe' AS TEXT) WHERE id=1")
    con.commit()
    con.close()
    for argv in (["samples", "list", "--log", str(path)], ["samples", "export", "--log", str(path), "--csv",
                                                           str(tmp_path / "o.csv")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "log.sqlite" in err[0] and "UTF-8" in err[0]
    assert not (tmp_path / "o.csv").exists()


def test_a_sample_whose_run_is_gone_is_refused_not_left_off_the_sheet(tmp_path):
    path = tmp_path / "log.sqlite"
    _log_of(path, 3)
    con = sqlite3.connect(path)  # another tool, without foreign keys on
    con.execute("UPDATE samples SET run = 99 WHERE hole = 2")
    con.commit()
    con.close()
    with pytest.raises(FileFormatError, match="1 sample.* name a run the log does not hold"):
        SampleLog(path, create=False)


_WRITER = """
import sys, time
from leafkit.device.samplelog import SampleLog
log = SampleLog(sys.argv[1], durable=False)
t, end = 1, time.time() + float(sys.argv[2])
while time.time() < end:  # every commit is followed by a checkpoint (open_run, as a run does)
    log.open_run("d" * 20000, t, 32)
    t += 1
log.close()
print(t - 1)
"""


def test_a_log_being_written_is_read_while_its_writer_works(tmp_path):
    """The damage checks must not refuse a live log, nor disturb its writer: `leafkit samples list`
    beside a running `leafkit device run` in another process, checkpoints under way. (Reading the
    header through a descriptor opened and closed while a connection existed dropped SQLite's locks:
    readers then saw the live log as malformed.)"""
    import subprocess
    import sys
    import time

    path = tmp_path / "live.sqlite"
    SampleLog(path, durable=False).close()
    writer = subprocess.Popen([sys.executable, "-c", _WRITER, str(path), "4"], stdout=subprocess.PIPE, text=True)
    seen, errors = [], []
    try:
        end = time.time() + 3.5
        while time.time() < end and writer.poll() is None:
            try:
                with SampleLog(path, create=False) as reader:
                    seen.append(len(reader.runs()))
            except FileFormatError as exc:
                errors.append(str(exc))
    finally:
        out, _ = writer.communicate(timeout=60)
    assert writer.returncode == 0 and not errors, errors[:3]
    assert len(seen) >= 3 and seen == sorted(seen)  # each reader saw a whole, growing log
    with SampleLog(path, create=False) as reader:
        assert len(reader.runs()) == int(out)


def test_a_power_cut_in_the_middle_of_a_checkpoint_is_not_a_cut_copy(tmp_path):
    """SQLite copies the WAL's pages in ascending order: page 1, with the new page count, lands first.
    A power cut then leaves a file shorter than its header says, whole with its -wal file beside it."""
    import shutil
    import struct

    path = tmp_path / "log.sqlite"
    _log_of(path, 2)
    con = sqlite3.connect(path, isolation_level=None)
    con.execute("PRAGMA wal_autocheckpoint=0")
    for t in range(2, 40):
        con.execute("INSERT INTO runs(device, tray, holes, started_utc, synthetic) VALUES (?, ?, 32, 'x', 1)",
                    ("dev" * 300, t))
    cut = tmp_path / "cut"
    cut.mkdir()
    shutil.copy(path, cut / "log.sqlite")
    shutil.copy(str(path) + "-wal", cut / "log.sqlite-wal")
    con.close()
    wal = (cut / "log.sqlite-wal").read_bytes()
    size = struct.unpack(">I", wal[8:12])[0]
    frames = [wal[o + 24:o + 24 + size] for o in range(32, len(wal) - 24 - size + 1, 24 + size)
              if struct.unpack(">I", wal[o:o + 4])[0] == 1]
    with open(cut / "log.sqlite", "r+b") as fh:
        fh.write(frames[-1])  # the last page 1 of the WAL, and nothing after it
    assert (cut / "log.sqlite").stat().st_size < struct.unpack(">I", frames[-1][28:32])[0] * size
    with SampleLog(cut / "log.sqlite") as log:  # the writer starting again after the power cut
        assert len(log.runs()) == 39
