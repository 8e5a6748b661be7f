"""The firmware core (C++, compiled with g++ on the host) and its Python mirror pass the same vectors.

firmware/end_effector/protocol_vectors.json lists steps (boot, send a line, wait, open the lid,
stall the motor, cut the power after N hardware calls) and the exact lines each step must produce.
"""

from __future__ import annotations

import binascii
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from leafkit.device import protocol as P
from leafkit.device.firmware_sim import Core, Faults, FirmwareConfig, NvState, Reboot, SimHardware, World
from leafkit.paths import repo_root

FW = repo_root() / "firmware" / "end_effector"
VECTORS = json.loads((FW / "protocol_vectors.json").read_text())
CASES = VECTORS["cases"]


def _frame(body: str) -> bytes:
    raw = body.encode("ascii")
    return b"$" + raw + b"*" + f"{binascii.crc_hqx(raw, 0):04X}".encode() + b"\n"


def _step_bytes(step: dict) -> bytes | None:
    if "send" in step:
        return _frame(step["send"])
    if "raw" in step:
        return step["raw"].encode("latin-1") + b"\n"
    if "hex" in step:
        return bytes.fromhex(step["hex"])
    return None


def _bodies(lines: list[str]) -> list[str]:
    """Check each reply line's CRC and return its body (world lines pass through)."""
    out = []
    for line in lines:
        if line.startswith("world "):
            out.append(line)
            continue
        assert line.startswith("$") and line[-5] == "*", line
        body = line[1:-5]
        assert f"{binascii.crc_hqx(body.encode(), 0):04X}" == line[-4:], f"bad CRC on {line!r}"
        P.decode_reply(line.encode())  # the Python codec reads every line the firmware writes
        out.append(body)
    return out


def _config(case: dict) -> FirmwareConfig:
    c = {**VECTORS["defaults"], **case.get("config", {})}
    cfg = FirmwareConfig(holes=c["holes"], pulse_ms=c["pulse_ms"], max_pulse_ms=c["max_pulse_ms"],
                         duty_pct=c["duty_pct"], step_ms=c["step_ms"], has_home=c["has_home"],
                         has_index=c["has_index"], has_lid=c["has_lid"]).validate()
    assert cfg.steps_per_hole == c["sph"], "steps per hole are derived from holes and step angle"
    return cfg


def run_python(case: dict) -> list[list[str]]:
    """Drive the Python core through the case's steps; the lines each step produced."""
    cfg = _config(case)
    world = World(phys=case.get("phys", 0))
    hw = SimHardware(cfg, world, rng=None, faults=Faults())
    if "nv" in case:
        nv = dict(case["nv"])
        for k in ("filled", "unc"):
            if k in nv:
                nv[k] = int(nv[k], 16)
        hw.flash = NvState(**nv)
    core = Core(hw, cfg)
    out = []
    for step in case["steps"]:
        lines: list[bytes] = []
        data = _step_bytes(step)
        if step.get("boot"):
            hw.reboot_in = -1
            lines.append(core.boot())
        elif data is not None:
            try:
                lines += core.receive(data)
            except Reboot:
                hw.reboot_in = -1
                lines.append(core.boot())
            hw.reboot_in = -1
        elif "wait" in step:
            hw.t += int(step["wait"])
        elif "lid" in step:
            world.lid_open_until = -1 if step["lid"] else 2**62
        elif "stall" in step:
            hw.stall_steps = int(step["stall"])
        elif "cut" in step:
            hw.reboot_in = int(step["cut"])
        elif step.get("world"):
            lines.append(f"world phys={world.phys} discs={','.join(map(str, world.discs))} "
                         f"misplaced={world.misplaced}".encode())
        out.append([x.decode("latin-1").rstrip("\r\n") for x in lines])
    return out


def _directives(case: dict) -> list[str]:
    c = {**VECTORS["defaults"], **case.get("config", {})}
    d = ["case " + case["name"].replace(" ", "_"),
         "config " + " ".join(f"{k}={int(v)}" for k, v in c.items())]
    if "nv" in case:
        d.append("nv " + " ".join(f"{k}={v}" for k, v in case["nv"].items()))
    if "phys" in case:
        d.append(f"phys {case['phys']}")
    for step in case["steps"]:
        data = _step_bytes(step)
        if step.get("boot"):
            d.append("boot")
        elif data is not None:
            d.append("send " + data.hex())
        elif "wait" in step:
            d.append(f"wait {step['wait']}")
        elif "lid" in step:
            d.append(f"lid {int(bool(step['lid']))}")
        elif "stall" in step:
            d.append(f"stall {step['stall']}")
        elif "cut" in step:
            d.append(f"cut {step['cut']}")
        elif step.get("world"):
            d.append("world")
    return d


@pytest.fixture(scope="module")
def runner(tmp_path_factory) -> Path:
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ is not installed: the C++ firmware core cannot be built on this host")
    exe = tmp_path_factory.mktemp("fw") / "ee_test_runner"
    cmd = [gxx, "-std=c++17", "-Wall", "-Wextra", "-Werror", "-O1", f"-I{FW}", str(FW / "host" / "test_runner.cpp"),
           str(FW / "ee_core.cpp"), "-o", str(exe)]
    # with the address and undefined-behaviour sanitizers where g++ has them: a write past a buffer
    # (the board has no memory protection) stops the runner instead of passing unnoticed
    res = subprocess.run(cmd[:1] + SANITIZE + cmd[1:], capture_output=True, text=True)
    if res.returncode != 0:
        res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, f"g++ failed:\n{res.stderr}"
    return exe


SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]


def run_cpp(exe: Path, directives: list[str]) -> list[list[str]]:
    env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0"}
    res = subprocess.run([str(exe)], input="\n".join(directives) + "\n", capture_output=True, text=True,
                         encoding="latin-1", timeout=30, env=env)
    assert res.returncode == 0, res.stderr
    chunks, cur = [], []
    for line in res.stdout.splitlines():
        if line == "~":
            chunks.append(cur)
            cur = []
        else:
            cur.append(line)
    return chunks


def _expected(case):
    return [step.get("expect", []) for step in case["steps"]]


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_python_core_passes_vectors(case):
    got = run_python(case)
    for step, want, lines in zip(case["steps"], _expected(case), got, strict=True):
        assert _bodies(lines) == want, f"step {step}"


def test_cpp_core_passes_vectors(runner):
    directives, spans = [], []
    for case in CASES:
        d = _directives(case)
        spans.append((case, len(directives) + 2 + ("nv" in case) + ("phys" in case), len(d)))
        directives += d
    chunks = run_cpp(runner, directives)
    assert len(chunks) == len(directives)
    failures = []
    for case, first, _n in spans:
        steps = chunks[first - 0: first + len(case["steps"])]
        for step, want, lines in zip(case["steps"], _expected(case), steps, strict=True):
            if _bodies(lines) != want:
                failures.append(f"{case['name']}: {step} -> {lines}, expected {want}")
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("item", VECTORS["crc"], ids=[c["text"] or "empty" for c in VECTORS["crc"]])
def test_crc_check_values(item, runner):
    assert f"{P.crc16(item['text'].encode()):04X}" == item["crc"]
    out = run_cpp(runner, ["crc " + item["text"].encode().hex()])
    assert out == [[f"crc {item['crc']}"]]


def test_cpp_and_python_agree_on_random_lines(runner):
    """Random printable and corrupted lines: both cores answer byte for byte the same."""
    import numpy as np

    rng = np.random.default_rng(7)
    words = ["HELLO", "STATUS", "HOME", "PUNCH", "ADVANCE", "SAMPLE", "NEWTRAY", "STOP", "1", "20", "21", "x", ""]
    steps = [{"boot": True}]
    for _ in range(300):
        body = " ".join([str(int(rng.integers(0, 70000)))] + [str(rng.choice(words)) for _ in range(rng.integers(1, 4))])
        line = bytearray(_frame(body))
        if rng.random() < 0.3:
            line[int(rng.integers(0, len(line) - 1))] ^= int(rng.integers(1, 128))
        steps.append({"hex": bytes(line).hex()})
        if rng.random() < 0.2:
            steps.append({"wait": int(rng.integers(0, 500))})
    case = {"name": "random", "steps": steps}
    py = run_python(case)
    cpp = run_cpp(runner, _directives(case))[2:]
    assert len(cpp) == len(py)
    assert cpp == py
    assert sum(len(x) for x in py) >= 300  # every line was answered


def test_cpp_and_python_agree_on_random_typed_lines(runner):
    """Random unframed lines (what a serial monitor or line noise sends): both cores answer the same."""
    import numpy as np

    rng = np.random.default_rng(11)
    words = [b"status", b"hello", b"home", b"stop", b"punch", b"3", b"", b" ", b"\x00", b"x\x00", b"\xff", b"A", b"\r"]
    steps = [{"boot": True}]
    for _ in range(300):
        line = b"".join(words[int(i)] + (b" " if rng.random() < 0.5 else b"") for i in rng.integers(0, len(words), 3))
        if rng.random() < 0.1:
            line = b" " * int(rng.integers(40, 100))
        steps.append({"hex": (line.replace(b"\n", b"") + b"\n").hex()})
    case = {"name": "random typed", "steps": steps}
    py = run_python(case)
    cpp = run_cpp(runner, _directives(case))[2:]
    assert cpp == py
