"""The end-effector line protocol: a pure codec, tested on bytes.

One command or reply per line, ASCII, so that a person can also talk to the
device from a serial monitor.  A framed line is::

    $<seq> <WORD> [<arg> ...]*<CRC>\\n

``seq`` is a decimal sequence number (1..65535; 0 is reserved for lines the
device sends on its own, such as the boot banner, and for replies to typed
commands), ``CRC`` four upper-case hex digits of CRC-16/XMODEM
(:func:`binascii.crc_hqx` with start value 0) over the bytes between ``$`` and
``*``.  Replies are framed the same way::

    $7 OK SAMPLE punched=6 hole=7*1A2B
    $8 ERR 6 NOT_HOMED hole=7*C0DE

A person may type an unframed command in lower case (``status``, ``home``,
``punch``...); the device answers it with sequence number 0.  Typed commands
have no replay protection; the host software always frames its commands.

This module has no I/O: :func:`encode_command` / :func:`decode_command` and
:func:`encode_reply` / :func:`decode_reply` turn values into bytes and back,
and raise :class:`ProtocolError` (with an :class:`ErrorCode`) on anything
malformed.  The firmware core (``firmware/end_effector/ee_core.cpp``) and
:mod:`leafkit.device.firmware_sim` implement the same grammar; both are checked
against ``firmware/end_effector/protocol_vectors.json``.
"""

from __future__ import annotations

import binascii
import enum
import re
from dataclasses import dataclass, field

from leafkit.errors import DeviceError

PROTOCOL_VERSION = 1
MAX_LINE = 96  # bytes, without the line end; longer lines are rejected as BAD_FRAME
MAX_SEQ = 65535

COMMANDS = ("HELLO", "STATUS", "HOME", "PUNCH", "ADVANCE", "SAMPLE", "NEWTRAY", "STOP")
#: commands that change the device state: their replies are cached for replay
EFFECTFUL = frozenset({"HOME", "PUNCH", "ADVANCE", "SAMPLE", "NEWTRAY", "STOP"})
#: commands that take one optional hole argument (the hole the host believes is under the punch)
HOLE_ARG = frozenset({"PUNCH", "ADVANCE", "SAMPLE"})


class ErrorCode(enum.IntEnum):
    """Error codes the device replies with (``ERR <code> <NAME>``)."""

    BAD_CHECKSUM = 1  # the CRC of a framed line did not match
    BAD_FRAME = 2  # malformed line: no '*CRC', bad sequence number, too long, bad characters
    UNKNOWN_CMD = 3
    BAD_ARG = 4  # wrong number of arguments or a hole outside 1..holes
    BUSY = 5  # the solenoid is cooling down (duty-cycle guard); field wait=<ms>
    NOT_HOMED = 6  # tray position not known (after power-up, STOP or a stall): send HOME
    LID_OPEN = 7
    TRAY_FULL = 8  # every hole is used: fit a new tray (NEWTRAY)
    STALL = 9  # the index/home switch was not seen where the tray should be
    HOLE_FILLED = 10  # the hole under the punch already holds a sample: ADVANCE first
    WRONG_HOLE = 11  # the command named a hole other than the one under the punch


class ProtocolError(DeviceError):
    """A line that does not follow the protocol; ``code`` says why."""

    def __init__(self, code: ErrorCode, message: str, seq: int = 0):
        super().__init__(message)
        self.code = code
        self.seq = seq  # the sequence number when the frame itself was sound, else 0


def crc16(data: bytes) -> int:
    """CRC-16/XMODEM of ``data`` (polynomial 0x1021, start 0), as the firmware computes it."""
    return binascii.crc_hqx(data, 0)


def _frame(body: str) -> bytes:
    raw = body.encode("ascii")
    return b"$" + raw + b"*" + f"{crc16(raw):04X}".encode("ascii") + b"\n"


def _check_token(tok: str, what: str) -> None:
    if not tok or any(not (0x21 <= ord(c) <= 0x7E) or c in "$*" for c in tok):
        raise ProtocolError(ErrorCode.BAD_FRAME, f"{what} {tok!r} must be printable ASCII without spaces, '$' or '*'")


@dataclass(frozen=True)
class Command:
    """A command as sent by the host: ``seq`` 0 means a typed (unframed) command."""

    seq: int
    name: str
    args: tuple[str, ...] = ()

    @property
    def text(self) -> str:
        """The command words without the sequence number (what the replay cache compares)."""
        return " ".join((self.name, *self.args))


@dataclass(frozen=True)
class Reply:
    """A reply: ``ok`` with ``name`` the command answered, or an error ``code``."""

    seq: int
    ok: bool
    name: str  # command name for OK replies ("BOOT" for the banner), error name for ERR
    code: int = 0
    fields: dict[str, str] = field(default_factory=dict)

    def int(self, key: str, default: int | None = None) -> int:
        if key not in self.fields:
            if default is None:
                raise ProtocolError(ErrorCode.BAD_FRAME, f"reply {self.name} has no field {key!r} (fields: {sorted(self.fields)})")
            return default
        return int(self.fields[key], 16) if key in HEX_FIELDS else int(self.fields[key])


#: reply fields written as upper-case hex bit masks (bit 0 = hole 1)
HEX_FIELDS = frozenset({"filled", "unc"})


def encode_command(seq: int, name: str, *args: object) -> bytes:
    """``$seq NAME args*CRC\\n`` for a host command."""
    if not 1 <= int(seq) <= MAX_SEQ:
        raise ProtocolError(ErrorCode.BAD_FRAME, f"sequence number must be 1..{MAX_SEQ}, got {seq!r}")
    if name not in COMMANDS:
        raise ProtocolError(ErrorCode.UNKNOWN_CMD, f"command must be one of {', '.join(COMMANDS)}, got {name!r}")
    words = [str(a) for a in args]
    for w in words:
        _check_token(w, "argument")
    line = _frame(" ".join([str(int(seq)), name, *words]))
    if len(line) - 1 > MAX_LINE:
        raise ProtocolError(ErrorCode.BAD_FRAME, f"command line is {len(line) - 1} bytes, at most {MAX_LINE} allowed")
    return line


def _strip(line: bytes) -> bytes:
    if line.endswith(b"\n"):
        line = line[:-1]
    if line.endswith(b"\r"):
        line = line[:-1]
    return line


# a well-formed body: digits, then one or more space-separated printable words without '$' or '*'
_BODY = re.compile(rb"[0-9]{1,5}( [\x21-\x23\x25-\x29\x2B-\x7E]+)+")


def _unframe(line: bytes) -> tuple[int, list[str]]:
    """Check the frame and CRC; return (seq, words after seq)."""
    if len(line) > MAX_LINE:
        raise ProtocolError(ErrorCode.BAD_FRAME, f"line is {len(line)} bytes, at most {MAX_LINE} allowed")
    star = line.rfind(b"*")
    crc_txt = line[star + 1 :] if star >= 0 else b""
    if star < 1 or len(crc_txt) != 4 or any(c not in b"0123456789ABCDEF" for c in crc_txt):
        raise ProtocolError(ErrorCode.BAD_FRAME, f"line {line!r} does not end in '*' and four upper-case hex digits")
    body = line[1:star]
    if crc16(body) != int(crc_txt, 16):
        raise ProtocolError(ErrorCode.BAD_CHECKSUM, f"line {line!r}: CRC {crc_txt.decode()} does not match {crc16(body):04X}")
    if _BODY.fullmatch(body) is None:
        if any(not (0x20 <= c <= 0x7E) for c in body):
            raise ProtocolError(ErrorCode.BAD_FRAME, f"line {line!r} holds non-printable bytes")
    words = body.decode("ascii").split(" ")
    seq_txt = words[0]
    if not seq_txt.isdigit() or len(seq_txt) > 5 or int(seq_txt) > MAX_SEQ:
        raise ProtocolError(ErrorCode.BAD_FRAME, f"line {line!r}: sequence number {seq_txt!r} is not 0..{MAX_SEQ}")
    rest = words[1:]
    if _BODY.fullmatch(body) is None:
        if any(not w for w in rest) or not rest:
            raise ProtocolError(ErrorCode.BAD_FRAME, f"line {line!r}: words must be separated by single spaces")
        for w in rest:
            _check_token(w, "word")
    return int(seq_txt), rest


def decode_command(line: bytes) -> Command:
    """Parse one received line (with or without its line end) into a :class:`Command`.

    Typed lines (no leading ``$``) must be lower-case words; they get ``seq`` 0.
    Raises :class:`ProtocolError` with the code the device answers with.
    """
    line = _strip(bytes(line))
    if line.startswith(b"$"):
        seq, words = _unframe(line)
        if seq == 0:
            raise ProtocolError(ErrorCode.BAD_FRAME, "sequence number 0 is reserved for the device")
        name, args = words[0], tuple(words[1:])
    else:
        if len(line) > MAX_LINE:
            raise ProtocolError(ErrorCode.BAD_FRAME, f"line is {len(line)} bytes, at most {MAX_LINE} allowed")
        text = line.decode("ascii", errors="replace")
        words = text.split(" ")
        if not text or any(not w or not all(c.islower() or c.isdigit() for c in w) for w in words) or not words[0].isalpha():
            raise ProtocolError(ErrorCode.BAD_FRAME, f"typed line {line!r} must be lower-case words, e.g. 'status'")
        seq, name, args = 0, words[0].upper(), tuple(words[1:])
    if name not in COMMANDS:
        raise ProtocolError(ErrorCode.UNKNOWN_CMD, f"command must be one of {', '.join(COMMANDS)}, got {name!r}", seq)
    return Command(seq, name, args)


def encode_reply(seq: int, ok: bool, name: str, fields: dict[str, object] | None = None, code: int = 0) -> bytes:
    """``$seq OK NAME k=v...*CRC\\n`` or ``$seq ERR code NAME k=v...*CRC\\n``."""
    words = [str(int(seq)), "OK" if ok else "ERR"]
    if not ok:
        words.append(str(int(code)))
    words.append(name)
    for k, v in (fields or {}).items():
        words.append(f"{k}={v}")
    return _frame(" ".join(words))


def decode_reply(line: bytes) -> Reply:
    """Parse one line sent by the device; raises :class:`ProtocolError` when malformed."""
    line = _strip(bytes(line))
    if not line.startswith(b"$"):
        raise ProtocolError(ErrorCode.BAD_FRAME, f"reply {line!r} does not start with '$'")
    seq, words = _unframe(line)
    kind = words[0]
    if kind == "OK" and len(words) >= 2:
        name, rest, code = words[1], words[2:], 0
    elif kind == "ERR" and len(words) >= 3 and words[1].isdigit():
        code, name, rest = int(words[1]), words[2], words[3:]
    else:
        raise ProtocolError(ErrorCode.BAD_FRAME, f"reply {line!r} is neither 'OK NAME ...' nor 'ERR code NAME ...'")
    fields: dict[str, str] = {}
    for w in rest:
        k, sep, v = w.partition("=")
        if not sep or not k:
            raise ProtocolError(ErrorCode.BAD_FRAME, f"reply {line!r}: field {w!r} is not key=value")
        fields[k] = v
    return Reply(seq, kind == "OK", name, code, fields)


def mask_to_holes(mask: int) -> list[int]:
    """Bit mask (bit 0 = hole 1) to a sorted list of 1-based hole numbers."""
    return [i + 1 for i in range(mask.bit_length()) if mask >> i & 1]
