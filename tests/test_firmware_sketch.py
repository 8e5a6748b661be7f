"""The Arduino sketch itself, compiled with g++ against a minimal Arduino stub and run on the host:
pins, EEPROM records (two slots with CRC) and the serial loop around the tested core."""

from __future__ import annotations

import binascii
import shutil
import subprocess

import pytest

from leafkit.device import protocol as P
from leafkit.paths import repo_root

FW = repo_root() / "firmware" / "end_effector"


def _frame(body: str) -> str:
    return f"${body}*{binascii.crc_hqx(body.encode(), 0):04X}"


@pytest.fixture(scope="module")
def sketch(tmp_path_factory):
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ is not installed: the sketch cannot be built on this host")
    exe = tmp_path_factory.mktemp("sketch") / "sketch"
    cmd = [gxx, "-std=c++17", "-Wall", "-Wextra", "-Werror", f"-I{FW / 'host' / 'arduino_stub'}", f"-I{FW}",
           "-x", "c++", str(FW / "end_effector.ino"), "-x", "none", str(FW / "host" / "sketch_main.cpp"),
           str(FW / "ee_core.cpp"), "-o", str(exe)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return exe


def _run(exe, eeprom, lines):
    res = subprocess.run([str(exe), str(eeprom)], input="\n".join(lines) + "\n", capture_output=True, text=True,
                         timeout=30)
    assert res.returncode == 0, res.stderr
    return [P.decode_reply(x.encode()) for x in res.stdout.splitlines()], res.stderr


def test_sketch_runs_and_keeps_its_state_across_resets(sketch, tmp_path):
    ee = tmp_path / "eeprom.bin"
    replies, _ = _run(sketch, ee, [_frame("1 HOME"), "!wait 500", _frame("2 SAMPLE 1"), "!wait 500",
                                   _frame("3 SAMPLE 2"), _frame("3 SAMPLE 2")])
    assert [r.name for r in replies] == ["BOOT", "HOME", "SAMPLE", "SAMPLE", "SAMPLE"]
    assert replies[0].int("boots") == 1
    assert replies[3].fields == {"punched": "2", "hole": "3"} and replies[4] == replies[3]  # replayed, not re-run
    replies, err = _run(sketch, ee, ["status", _frame("4 PUNCH 3")])  # a new process = a power cycle
    boot, status, punch = replies
    assert boot.int("boots") == 2 and boot.int("hole") == 3
    assert status.int("filled") == 0b11 and not status.int("homed") and status.seq == 0
    assert not punch.ok and punch.name == "NOT_HOMED"
    assert "steps=20" in err  # two holes of 10 steps each, on the STEP pin


def test_sketch_lid_switch(sketch, tmp_path):
    replies, _ = _run(sketch, tmp_path / "e.bin", ["!lid 0", _frame("1 HOME"), "!lid 1", _frame("2 HOME")])
    assert [r.name for r in replies] == ["BOOT", "LID_OPEN", "HOME"]


def _stats(err: str) -> dict[str, int]:
    return {k: int(v) for k, v in (w.split("=") for w in err.split() if "=" in w)}


def test_sketch_coil_runs_under_a_short_watchdog(sketch, tmp_path):
    """While the coil is on, a hang must reset the board within 250 ms, not the idle 2 s."""
    replies, err = _run(sketch, tmp_path / "e.bin", [_frame("1 HOME"), "!wait 500", _frame("2 SAMPLE 1"), "!wait 500",
                                                     _frame("3 PUNCH 2")])
    assert [r.name for r in replies] == ["BOOT", "HOME", "SAMPLE", "PUNCH"]
    st = _stats(err)
    assert st["coil_unguarded"] == 0
    assert 0 < st["coil_max_ms"] <= 150


def test_sketch_switch_spike_is_not_taken_for_home(sketch, tmp_path):
    """One spike on the home switch wire while HOME seeks must not home the tray in the wrong place."""
    ee = tmp_path / "e.bin"
    replies, err = _run(sketch, ee, [_frame("1 HOME"), "!wait 500", _frame("2 SAMPLE 1")])
    assert replies[-1].fields == {"punched": "1", "hole": "2"} and "steps=10" in err
    # power cycle: the tray is at hole 2 (step 10); HOME seeks home (step 200), then one hole on
    replies, err = _run(sketch, ee, ["!glitch 6 1", _frame("3 HOME")])
    assert replies[-1].name == "HOME" and replies[-1].int("hole") == 2
    assert _stats(err)["steps"] % 200 == 10  # physically at hole 2, where the firmware believes it is
