"""The line protocol codec, on bytes, fuzzed with hypothesis."""

from __future__ import annotations

import binascii

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from leafkit.device import protocol as P
from leafkit.device.firmware_sim import Core, Faults, FirmwareConfig, SimHardware, World

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

seqs = st.integers(1, P.MAX_SEQ)
names = st.sampled_from(P.COMMANDS)
holes = st.lists(st.integers(1, 20), max_size=1)


def test_known_frame_bytes():
    # CRC-16/XMODEM of "1 HELLO" by the textbook bitwise algorithm, independent of binascii
    crc = 0
    for b in b"1 HELLO":
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    assert P.encode_command(1, "HELLO") == b"$1 HELLO*" + f"{crc:04X}".encode() + b"\n"
    assert P.crc16(b"123456789") == 0x31C3  # the CRC catalogue's check value


@SETTINGS
@given(seqs, names, holes)
def test_command_round_trip(seq, name, args):
    line = P.encode_command(seq, name, *args)
    assert line.endswith(b"\n") and line.count(b"\n") == 1 and len(line) <= P.MAX_LINE + 1
    assert P.decode_command(line) == P.Command(seq, name, tuple(map(str, args)))
    assert P.decode_command(line.rstrip(b"\n") + b"\r\n") == P.Command(seq, name, tuple(map(str, args)))


keys = st.text(alphabet="abcdefghijklmnopqrstuvwxyz", min_size=1, max_size=6)
vals = st.text(alphabet="0123456789ABCDEF", min_size=1, max_size=6)


@SETTINGS
@given(st.integers(0, P.MAX_SEQ), st.booleans(), st.sampled_from(P.COMMANDS + ("BOOT",)),
       st.dictionaries(keys, vals, max_size=4), st.sampled_from(list(P.ErrorCode)))
def test_reply_round_trip(seq, ok, name, fields, code):
    name = name if ok else code.name
    r = P.decode_reply(P.encode_reply(seq, ok, name, fields, code=int(code)))
    assert (r.seq, r.ok, r.name, r.fields) == (seq, ok, name, fields)
    assert r.code == (0 if ok else int(code))


@SETTINGS
@given(seqs, names, holes, st.data())
def test_any_single_byte_fault_is_caught(seq, name, args, data):
    """A substituted, dropped or inserted byte never turns a frame into a different command."""
    line = bytearray(P.encode_command(seq, name, *args)[:-1])
    orig = P.Command(seq, name, tuple(map(str, args)))
    kind = data.draw(st.sampled_from(["sub", "del", "ins"]))
    i = data.draw(st.integers(0, len(line) - (0 if kind == "ins" else 1)))
    if kind == "sub":
        line[i] ^= data.draw(st.integers(1, 255))
    elif kind == "del":
        del line[i]
    else:
        line.insert(i, data.draw(st.integers(0, 255)))
    try:
        got = P.decode_command(bytes(line))
    except P.ProtocolError:
        return
    assert got == orig  # only harmless changes pass (e.g. a trailing '\r')


@SETTINGS
@given(st.binary(max_size=300))
def test_firmware_core_survives_any_bytes(blob):
    """Arbitrary bytes never crash the core, and everything it answers is a valid frame."""
    cfg = FirmwareConfig()
    hw = SimHardware(cfg, World(), rng=None, faults=Faults())
    core = Core(hw, cfg)
    P.decode_reply(core.boot())
    for line in core.receive(blob + b"\n"):
        r = P.decode_reply(line)
        assert r.ok or r.code in set(P.ErrorCode)
    assert hw.world.misplaced == 0


def test_decode_errors_have_codes_and_name_the_input():
    with pytest.raises(P.ProtocolError) as e:
        P.decode_command(b"$1 HELLO*0000")
    assert e.value.code == P.ErrorCode.BAD_CHECKSUM and "1 HELLO" in str(e.value)
    with pytest.raises(P.ProtocolError) as e:
        P.decode_command(P.encode_command(5, "HELLO").replace(b"HELLO", b"HELLP").replace(
            P.encode_command(5, "HELLO")[-5:-1], f"{binascii.crc_hqx(b'5 HELLP', 0):04X}".encode()))
    assert e.value.code == P.ErrorCode.UNKNOWN_CMD and e.value.seq == 5 and "HELLP" in str(e.value)
    with pytest.raises(P.ProtocolError) as e:
        P.decode_command(b"STATUS")
    assert e.value.code == P.ErrorCode.BAD_FRAME and "STATUS" in str(e.value)
    with pytest.raises(P.ProtocolError) as e:
        P.encode_command(0, "HELLO")
    assert "sequence number" in str(e.value)
    with pytest.raises(P.ProtocolError, match="FLY"):
        P.encode_command(1, "FLY")
    with pytest.raises(P.ProtocolError, match="'a b'"):
        P.encode_command(1, "PUNCH", "a b")


def test_typed_commands():
    assert P.decode_command(b"status") == P.Command(0, "STATUS")
    assert P.decode_command(b"punch 3\r\n") == P.Command(0, "PUNCH", ("3",))


def test_mask_to_holes():
    assert P.mask_to_holes(0b1011) == [1, 2, 4]
    assert P.mask_to_holes(0) == []
