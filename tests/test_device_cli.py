"""`leafkit device ...` and `leafkit samples ...` in-process: outputs, exit codes, one-line errors."""

from __future__ import annotations

import csv
import json

import pytest

from leafkit.cli import main
from leafkit.commands.device import EXIT_TRAY_FULL


@pytest.fixture
def dev(tmp_path):
    return f"sim://?state={tmp_path / 'dev.json'}", tmp_path / "samples.sqlite"


def _json(capsys):
    return json.loads(capsys.readouterr().out)


def test_status_run_export_new_tray(dev, tmp_path, capsys):
    url, log = dev
    assert main(["device", "status", "--port", url, "--json"]) == 0
    s = _json(capsys)
    assert (s["holes"], s["steps_per_hole"], s["tray"], s["hole"], s["used"]) == (20, 10, 1, 1, 0)

    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([{"leaf_angle_deg": 12.5, "grasp": [0.0, 0.1, 0.4]}]))
    assert main(["device", "run", "--port", url, "--gps", "sim://gps?seed=2", "--log", str(log), "--samples", "5",
                 "--targets", str(targets), "--json"]) == 0
    r = _json(capsys)
    assert [t["hole"] for t in r["taken"]] == [1, 2, 3, 4, 5] and r["exit"] == 0

    # 15 holes left: asking for 16 fills the tray and stops with the documented code
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "16"]) == EXIT_TRAY_FULL
    err = capsys.readouterr().err
    assert "tray full: fit a new tray" in err and "took 15 of 16" in err and "Traceback" not in err

    assert main(["samples", "export", "--log", str(log), "--csv", str(tmp_path / "labels.csv")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "labels.csv", newline="")))
    assert [int(r["hole"]) for r in rows] == list(range(1, 21))
    assert rows[0]["leaf_angle_deg"] == "12.5" and rows[0]["gps_state"] == "ok"
    assert rows[5]["gps_state"] == "none"  # the second run had no GPS: recorded as such
    capsys.readouterr()

    assert main(["device", "new-tray", "--port", url, "--log", str(log), "--json"]) == 0
    assert _json(capsys)["tray"] == 2
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "2", "--json"]) == 0
    r = _json(capsys)
    assert r["tray"] == 2 and [t["hole"] for t in r["taken"]] == [1, 2] and r["run"] == 2
    assert main(["samples", "list", "--log", str(log)]) == 0
    assert "run 2 hole  2 stored" in capsys.readouterr().out


@pytest.mark.parametrize("argv, needle", [
    (["device", "run", "--port", "sim://", "--log", "{log}", "--samples", "21"], "samples must be 1..20"),
    (["device", "run", "--port", "bogus://x", "--log", "{log}", "--samples", "2"], "bogus://x"),
    (["device", "run", "--port", "sim://?x=1", "--log", "{log}", "--samples", "2"], "option(s) x unknown"),
    (["device", "run", "--port", "sim://", "--log", "{log}", "--samples", "2", "--targets", "{tmp}/none.json"],
     "none.json"),
    (["device", "run", "--port", "sim://", "--log", "{log}", "--samples", "2", "--timeout", "0"], "--timeout"),
    (["device", "run", "--port", "sim://", "--log", "{log}", "--samples", "0"], "--samples"),
    (["device", "run", "--port", "/dev/ttyNOPE", "--log", "{log}", "--samples", "2"], "/dev/ttyNOPE"),
    (["device", "run", "--port", "sim://", "--gps", "garbage://", "--log", "{log}", "--samples", "2"], "garbage://"),
    (["device", "new-tray", "--port", "/dev/ttyNOPE", "--log", "{log}"], "/dev/ttyNOPE"),
    (["device", "status", "--port", "/dev/ttyNOPE"], "/dev/ttyNOPE"),
    (["samples", "export", "--log", "{tmp}/missing.sqlite", "--csv", "{tmp}/x.csv"], "missing.sqlite"),
])
def test_errors_are_one_line(argv, needle, tmp_path, capsys):
    argv = [a.format(log=tmp_path / "s.sqlite", tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    # a command that fails before its first run leaves no new, empty sample log behind
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("s.sqlite")) == []


def test_failing_run_keeps_an_existing_log(dev, tmp_path, capsys):
    url, log = dev
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "2", "--json"]) == 0
    capsys.readouterr()
    # a wrong port, a bad GPS and too many samples on the log that holds the first run: it stays as it was
    for argv in (["--port", "/dev/ttyNOPE", "--samples", "1"], ["--port", url, "--gps", "garbage://", "--samples", "1"],
                 ["--port", url, "--samples", "21"]):
        assert main(["device", "run", "--log", str(log), *argv]) == 2
    capsys.readouterr()
    assert main(["samples", "list", "--log", str(log), "--json"]) == 0
    assert [r["hole"] for r in _json(capsys)] == [1, 2]


def test_export_replaces_a_label_sheet_but_not_another_file(dev, tmp_path, capsys):
    url, log = dev
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "1"]) == 0
    sheet = tmp_path / "labels.csv"
    assert main(["samples", "export", "--log", str(log), "--csv", str(sheet)]) == 0
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "1"]) == 0
    assert main(["samples", "export", "--log", str(log), "--csv", str(sheet)]) == 0  # an earlier sheet: replaced
    assert [r["hole"] for r in csv.DictReader(open(sheet, newline=""))] == ["1", "2"]
    capsys.readouterr()
    mine = tmp_path / "mine.csv"
    mine.write_text("plot,row\n1,2\n")
    assert main(["samples", "export", "--log", str(log), "--csv", str(mine)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err and mine.read_text() == "plot,row\n1,2\n"
    assert main(["samples", "export", "--log", str(log), "--csv", str(mine), "--force"]) == 0
    assert len(list(csv.DictReader(open(mine, newline="")))) == 2


def test_full_tray_at_start(dev, capsys):
    url, log = dev
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "20", "--json"]) == 0
    capsys.readouterr()
    assert main(["device", "run", "--port", url, "--log", str(log), "--samples", "1", "--json"]) == EXIT_TRAY_FULL
    out = capsys.readouterr()
    assert json.loads(out.out)["taken"] == [] and "tray full: fit a new tray" in out.err


def test_unwritable_state_file_is_one_line(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "dev.json").mkdir()  # a folder where the state file should be: cannot be written
    rc = main(["device", "run", "--port", f"sim://?state={ro / 'dev.json'}", "--log", str(tmp_path / "s.sqlite"),
               "--samples", "1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("text", ["[]", '{"nv": {"bogus": 1}}', '{"world": 3}'])
def test_a_state_file_that_is_not_a_simulators_is_one_line(tmp_path, capsys, text):
    state = tmp_path / "dev.json"
    state.write_text(text)
    assert main(["device", "status", "--port", f"sim://?state={state}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a leafkit simulator state" in err and "Traceback" not in err
    assert state.read_text() == text  # not replaced
