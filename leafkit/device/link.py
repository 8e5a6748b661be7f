"""``EndEffector(url)``: the host side of the end-effector serial link.

The port is opened with :func:`serial.serial_for_url`, so a real port
(``/dev/ttyACM0``, ``COM3``), ``socket://host:port``, ``loop://`` and the
simulated ``sim://?...`` all work.  Every command is framed with a sequence
number and CRC (:mod:`leafkit.device.protocol`), sent, and awaited; a lost or
corrupted reply is retried with the *same* sequence number, which the firmware
answers from its replay cache without executing the command again.  A dropped
port is reopened.  When every try fails a :class:`~leafkit.errors.DeviceError`
names the port, the command and what went wrong.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from leafkit.device import protocol as P
from leafkit.errors import DeviceError, number


class DeviceRefused(DeviceError):
    """The device answered with an error code (``reply.code``)."""

    def __init__(self, message: str, reply: P.Reply):
        super().__init__(message)
        self.reply = reply
        self.code = P.ErrorCode(reply.code) if reply.code in P.ErrorCode._value2member_map_ else reply.code


class TrayFull(DeviceError):
    """Every hole of the tray is used: fit a new tray."""


@dataclass(frozen=True)
class Status:
    """The device's answer to STATUS."""

    tray: int
    hole: int
    filled: int
    unc: int
    homed: bool
    lid_closed: bool
    cool_ms: int
    boots: int

    def used(self, hole: int) -> bool:
        return bool((self.filled | self.unc) >> (hole - 1) & 1)

    @classmethod
    def from_reply(cls, r: P.Reply) -> Status:
        return cls(tray=r.int("tray"), hole=r.int("hole"), filled=r.int("filled"), unc=r.int("unc"),
                   homed=bool(r.int("homed")), lid_closed=bool(r.int("lid")), cool_ms=r.int("cool"),
                   boots=r.int("boots"))


#: seconds a command may take on the device before its reply is late
COMMAND_TIMEOUT_S = {"HOME": 3.0, "NEWTRAY": 3.0}


class EndEffector:
    """A connection to the end effector.

    Parameters
    ----------
    url : str
        Anything :func:`serial.serial_for_url` opens, or ``sim://?...``.
    timeout : float
        Seconds to wait for a reply to a quick command (HOME and NEWTRAY get more).
    retries : int
        Extra tries of a command whose reply is lost, corrupted or late.
    baudrate : int
        Serial speed (the sketch uses 115200).
    transcript : bool
        Keep every line sent and received in :attr:`transcript` as (time, ">" or "<", bytes).
    """

    def __init__(self, url: str, timeout: float = 0.5, retries: int = 12, baudrate: int = 115200,
                 transcript: bool = False):
        import serial

        import leafkit.device  # noqa: F401 - registers sim://

        self.url = url
        self.timeout = float(timeout)
        self.retries = number("retries", retries, 0, integer=True)
        # a device file (/dev/ttyACM0) is opened exclusively (flock): a second run on the same port is
        # refused instead of splitting the replies with the first; URLs (sim://, socket://) have no such lock
        extra = {"exclusive": True} if os.name == "posix" and "://" not in url else {}
        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=self.timeout, write_timeout=2.0,
                                              **extra)
        except (serial.SerialException, OSError) as exc:
            if "exclusively lock" in str(exc):
                raise DeviceError(f"end-effector port {url!r} is in use by another program (is another "
                                  "`leafkit device` running?)") from None
            raise DeviceError(f"cannot open end-effector port {url!r}: {exc}") from None
        except ValueError as exc:
            if isinstance(exc, DeviceError) or type(exc).__module__.startswith("leafkit"):
                raise
            raise DeviceError(f"cannot open end-effector port {url!r}: {exc}") from None
        self._clock = getattr(self.port, "sim_clock", time.monotonic)
        self._sleep = getattr(self.port, "sim_sleep", time.sleep)
        self._buf = bytearray()
        self._seq = 0
        self.boots_seen = 0
        self.stats = {"sent": 0, "retries": 0, "timeouts": 0, "garbled": 0, "reopened": 0, "busy": 0, "stale": 0}
        self.refusals: dict[str, int] = {}  # error replies by name (STALL, LID_OPEN, ...)
        self.info: dict[str, str] = {}
        self.transcript: list[tuple[float, str, bytes]] | None = [] if transcript else None
        try:
            self.hello()
        except BaseException:
            self.close()
            raise

    # -- plumbing ---------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - closing a dead port must not hide the real error
            pass

    def __enter__(self) -> EndEffector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def now(self) -> float:
        """Seconds on the link's clock (virtual for sim://)."""
        return self._clock()

    def wait(self, seconds: float) -> None:
        self._sleep(seconds)

    def _next_seq(self) -> int:
        self._seq = self._seq % P.MAX_SEQ + 1
        return self._seq

    def _reopen(self) -> None:
        import serial

        self.stats["reopened"] += 1
        self.close()
        self._buf.clear()
        deadline = self.now() + 10.0
        while True:
            try:
                self.port.open()
                return
            except (serial.SerialException, OSError) as exc:
                if self.now() > deadline:
                    raise DeviceError(f"end effector at {self.url!r} disconnected and cannot be reopened: {exc}") from None
                self.wait(0.5)

    def _lines(self, deadline: float):
        """Yield decoded replies until ``deadline`` (link clock)."""
        import serial

        while True:
            while b"\n" in self._buf:
                line, _, rest = bytes(self._buf).partition(b"\n")
                self._buf = bytearray(rest)
                if self.transcript is not None:
                    self.transcript.append((self.now(), "<", line))
                start = line.rfind(b"$")  # a frame starts at its '$': drop noise before it
                if start > 0:
                    self.stats["garbled"] += 1
                    line = line[start:]
                try:
                    reply = P.decode_reply(line)
                except P.ProtocolError:
                    if line.strip():
                        self.stats["garbled"] += 1
                    continue
                if reply.seq == 0 and reply.ok and reply.name == "BOOT":
                    self.boots_seen += 1
                yield reply
            remaining = deadline - self.now()
            if remaining <= 0:
                return
            self.port.timeout = min(remaining, 0.25)
            try:
                chunk = self.port.read(max(1, self.port.in_waiting))
            except serial.SerialException:
                raise
            if len(self._buf) > 4 * P.MAX_LINE:  # noise without line ends
                self._buf.clear()
            self._buf += chunk

    def command(self, name: str, *args: object, timeout: float | None = None) -> P.Reply:
        """Send ``name args`` and return the device's reply (OK or an error code).

        Raises DeviceError when no valid reply comes after ``retries`` extra tries.
        """
        import serial

        seq = self._next_seq()
        line = P.encode_command(seq, name, *args)
        timeout = timeout or max(self.timeout, COMMAND_TIMEOUT_S.get(name, 0.0))
        why = "no reply"
        tries = 0
        busy_wait = 0.0
        free_boots = 3  # a board that resets when the port opens (DTR) is not a failed try, three times
        while tries <= self.retries:
            if tries:
                self.stats["retries"] += 1
            tries += 1
            try:
                if self.transcript is not None:
                    self.transcript.append((self.now(), ">", line.rstrip(b"\n")))
                self.port.write(line)
                self.stats["sent"] += 1
                resend = False
                for reply in self._lines(self.now() + timeout):
                    if reply.seq == 0:
                        if not reply.ok and reply.code in (P.ErrorCode.BAD_CHECKSUM, P.ErrorCode.BAD_FRAME):
                            why = "the device received a corrupted line"
                            resend = True
                            break
                        if reply.name == "BOOT":  # it reset while we waited: ask again at once
                            why = "the device restarted"
                            if free_boots > 0:
                                free_boots -= 1
                                tries -= 1
                            resend = True
                            break
                        continue
                    if reply.seq != seq or (reply.ok and reply.name != name):
                        self.stats["stale"] += 1
                        continue
                    if not reply.ok and reply.code == P.ErrorCode.BUSY and busy_wait < 30.0:
                        self.stats["busy"] += 1
                        pause = reply.int("wait", 100) / 1000.0 + 0.005
                        busy_wait += pause
                        self.wait(pause)
                        tries -= 1  # a cooling coil is not a failed try
                        resend = True
                        break
                    if not reply.ok:
                        self.refusals[reply.name] = self.refusals.get(reply.name, 0) + 1
                    return reply
                if not resend:
                    self.stats["timeouts"] += 1
                    why = f"no reply within {timeout:g} s"
            except serial.SerialException as exc:
                why = f"port error: {exc}"
                self._reopen()
        raise DeviceError(f"end effector at {self.url!r} did not answer {name} after {tries} tries ({why})")

    def ok(self, name: str, *args: object) -> P.Reply:
        """Like :meth:`command` but raise :class:`DeviceRefused` for an error reply."""
        r = self.command(name, *args)
        if not r.ok:
            raise DeviceRefused(f"end effector refused {' '.join([name, *map(str, args)])}: error {r.code} {r.name} "
                                f"(hole {r.fields.get('hole', '?')})", r)
        return r

    # -- commands ---------------------------------------------------------------------
    def hello(self) -> dict[str, str]:
        r = self.ok("HELLO")
        self.info = dict(r.fields)
        # continue after the device's last kept command, never reusing one of ours
        self._seq = max(int(r.fields.get("last", "0")) % P.MAX_SEQ, self._seq)
        if int(r.fields.get("proto", "0")) != P.PROTOCOL_VERSION:
            raise DeviceError(f"end effector at {self.url!r} speaks protocol {r.fields.get('proto')!r}, "
                              f"this leafkit speaks {P.PROTOCOL_VERSION}")
        return self.info

    @property
    def holes(self) -> int:
        return int(self.info["holes"])

    def status(self) -> Status:
        return Status.from_reply(self.ok("STATUS"))

    def home(self) -> int:
        return self.ok("HOME").int("hole")

    def _hole(self, hole) -> int:
        """A hole number checked here (1..holes), not sent to come back as BAD_ARG."""
        return number("hole", hole, 1, self.holes, integer=True)

    def punch(self, hole: int) -> P.Reply:
        return self.command("PUNCH", self._hole(hole))

    def advance(self, from_hole: int) -> P.Reply:
        return self.command("ADVANCE", self._hole(from_hole))

    def sample(self, hole: int) -> P.Reply:
        return self.command("SAMPLE", self._hole(hole))

    def new_tray(self) -> int:
        return self.ok("NEWTRAY").int("tray")

    def stop(self) -> P.Reply:
        return self.ok("STOP")
