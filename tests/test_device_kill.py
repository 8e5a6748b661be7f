"""Must show: a real `leafkit device run` killed with SIGKILL mid-run, restarted on the same log
and device state, keeps every finished sample once, settles the in-flight one, and goes on at
the right hole.  The simulated device keeps EEPROM and tray in its state file, as a real one keeps
them across a host crash; the kill also cuts the simulated device (it runs inside the host
process), i.e. a power loss of both.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")


def _console_script() -> str:
    exe = Path(sys.executable).parent / "leafkit"
    return str(exe) if exe.exists() else None


def _count(log: Path, statuses=("stored", "flagged")) -> int:
    if not log.exists():
        return 0
    try:
        con = sqlite3.connect(f"file:{log}?mode=ro", uri=True, timeout=5)
        try:
            q = f"SELECT COUNT(*) FROM samples WHERE status IN ({','.join('?' * len(statuses))})"
            return con.execute(q, statuses).fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def _rows(log: Path):
    con = sqlite3.connect(f"file:{log}?mode=ro", uri=True)
    con.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in con.execute("SELECT * FROM samples ORDER BY id")]
    finally:
        con.close()


def test_sigkill_mid_run_then_restart(tmp_path):
    script = _console_script()
    cmd0 = [script] if script else [sys.executable, "-m", "leafkit"]
    state, log = tmp_path / "device.json", tmp_path / "samples.sqlite"
    url = f"sim://?state={state}&delay_ms=20&seed=3"
    cmd = cmd0 + ["device", "run", "--port", url, "--gps", "sim://gps?seed=3", "--log", str(log),
                  "--samples", "20", "--json"]
    env = {**os.environ, "TQDM_DISABLE": "1"}
    rng = np.random.default_rng(42)
    kills = []
    for target in (4, 11):  # kill twice, after about 4 and 11 samples
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        deadline = time.monotonic() + 60
        while _count(log) < target and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert p.poll() is None, f"the run ended before it could be killed: {p.communicate()}"
        time.sleep(float(rng.uniform(0.0, 0.08)))  # land anywhere in the next command
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        assert p.returncode == -signal.SIGKILL
        rows = _rows(log)
        kills.append({"finished": sorted(r["hole"] for r in rows if r["status"] in ("stored", "flagged")),
                      "in_flight": [r["hole"] for r in rows if r["status"] == "intent"],
                      "last_id": max(r["id"] for r in rows)})
    # the restart goes on to the end of the tray and stops with the documented exit code
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 3, done.stderr
    assert "tray full: fit a new tray" in done.stderr and "Traceback" not in done.stderr
    summary = json.loads(done.stdout)

    rows = _rows(log)
    live = [r for r in rows if r["status"] in ("stored", "flagged")]
    assert not [r for r in rows if r["status"] == "intent"], "every in-flight sample was settled"
    # every hole of the tray once, in order: the run went on at the right hole each time
    assert [r["hole"] for r in live] == list(range(1, 21))
    for k in kills:  # what was finished before a kill is still there, once
        assert all(sum(r["hole"] == h for r in live) == 1 for h in k["finished"])
    # ground truth of the simulated device: one disc per hole, none between holes
    world = json.loads(state.read_text())["world"]
    assert world["misplaced"] == 0
    assert max(world["discs"]) <= 1
    for r in live:
        if r["status"] == "stored":
            assert world["discs"][r["hole"] - 1] == 1, r
    assert sum(world["discs"]) >= sum(r["status"] == "stored" for r in live)
    assert len([r for r in live if r["status"] == "flagged"]) <= len(kills)
    assert all(r["utc"] and r["gps_state"] in ("ok", "stale", "none") for r in live)
    for k in kills:  # each restart's first new sample is at the hole after the last one in the tray
        before = [r["hole"] for r in live if r["id"] <= k["last_id"]]
        after = [r["hole"] for r in live if r["id"] > k["last_id"]]
        assert after[0] == max(before) + 1
    assert summary["taken"][0]["hole"] == max(r["hole"] for r in live if r["id"] <= kills[-1]["last_id"]) + 1
    print({"kills": kills, "flagged": [r["hole"] for r in live if r["status"] == "flagged"],
           "reconciled": summary["reconciled"]})
