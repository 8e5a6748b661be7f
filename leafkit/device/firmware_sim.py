"""A simulated end-effector firmware: the same state machine as the C++ core.

:class:`Core` is a line-for-line Python rendering of
``firmware/end_effector/ee_core.cpp`` (the protocol parser and state machine
that runs on the Arduino); both are checked against the shared vectors in
``firmware/end_effector/protocol_vectors.json``.  :class:`SimHardware` stands
in for the pins: a solenoid, a stepper that can lose steps, a home switch at
hole 1, an index switch that sees a slot at every hole, a lid switch and an
EEPROM (optionally a JSON file, so the tray position survives host processes
as it does on a real device).  :class:`SimDevice` adds a serial line with
faults (lost and garbled bytes, late replies, disconnects, reboots in the
middle of a command, stalls, an opened lid) on a virtual clock, so a thousand
runs take seconds.  Everything it produces is synthetic.

State machine (one command at a time; the firmware is blocking)::

    boot: load EEPROM, boots += 1, an interrupted punch (pending) marks its hole
          uncertain, homed = false, banner "$0 OK BOOT ..."
    HOME      lid closed -> seek the home switch, step forward to the stored hole
    PUNCH [h] lid closed, homed, tray not full, h = hole, hole unused, coil cool
              -> pending = hole (saved), coil pulse, filled |= hole (saved)
    ADVANCE [h] lid closed, homed, h = hole, hole < holes -> one hole forward
    SAMPLE [h]  PUNCH then ADVANCE (no advance at the last hole)
    NEWTRAY   lid closed, homed -> forward to hole 1, tray += 1, no hole used
    STOP      coil off, driver off, homed = false
    HELLO / STATUS  read only

Replies of commands that change state are kept with their sequence number in
EEPROM: the same ``seq`` and words again are answered with the kept reply and
not executed.  Refusals (lid open, busy, ...) change nothing and are not kept.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from leafkit.device import protocol as P
from leafkit.errors import InvalidParameter

FIRMWARE_VERSION = "1.0"


def steps_per_hole(holes: int = 20, step_angle_deg: float = 1.8, microsteps: int = 1) -> int:
    """Full (or micro) steps that turn the tray by one hole: 360 / holes / step_angle * microsteps.

    The thesis: 20 holes, 1.8 deg per step -> 18 deg per hole -> 10 steps.
    Raises InvalidParameter when the tray pitch is not a whole number of steps.
    """
    if int(holes) < 1 or int(holes) > 32:
        raise InvalidParameter(f"holes must be 1..32 (the firmware keeps a 32-bit mask), got {holes!r}")
    if not step_angle_deg > 0:
        raise InvalidParameter(f"step_angle_deg must be > 0, got {step_angle_deg!r}")
    steps = 360.0 / int(holes) / float(step_angle_deg) * int(microsteps)
    if not math.isclose(steps, round(steps), abs_tol=1e-9) or round(steps) < 1:
        raise InvalidParameter(
            f"360 deg / {holes} holes / {step_angle_deg} deg per step x {microsteps} microsteps = {steps:g} steps: "
            "the hole pitch must be a whole number of steps"
        )
    return int(round(steps))


@dataclass
class FirmwareConfig:
    """Compile-time settings of the firmware (``ee_config.h``)."""

    holes: int = 20
    step_angle_deg: float = 1.8  # Nema 17
    microsteps: int = 1  # A4988/DRV8825 MS pins
    pulse_ms: int = 60  # solenoid pulse per punch
    max_pulse_ms: int = 150  # hard limit on one coil pulse (59 W coil)
    duty_pct: int = 25  # duty-cycle guard: rest >= on * (100 - duty) / duty
    step_ms: int = 5  # step period (200 steps/s)
    has_home: bool = True  # home switch at hole 1
    has_index: bool = True  # slot switch at every hole (stall detection)
    has_lid: bool = True  # lid switch

    @functools.cached_property
    def steps_per_hole(self) -> int:
        return steps_per_hole(self.holes, self.step_angle_deg, self.microsteps)

    @functools.cached_property
    def steps_per_rev(self) -> int:
        return self.steps_per_hole * self.holes

    @functools.cached_property
    def all_holes(self) -> int:
        return (1 << self.holes) - 1

    def validate(self) -> FirmwareConfig:
        """Check the settings (call after changing any; it also refreshes the derived step counts)."""
        for k in ("steps_per_hole", "steps_per_rev", "all_holes"):
            self.__dict__.pop(k, None)
        self.steps_per_hole  # noqa: B018 - raises on a bad geometry
        if not 0 < self.pulse_ms <= self.max_pulse_ms:
            raise InvalidParameter(f"pulse_ms must be 1..max_pulse_ms ({self.max_pulse_ms}), got {self.pulse_ms}")
        if not 1 <= self.duty_pct <= 100:
            raise InvalidParameter(f"duty_pct must be 1..100, got {self.duty_pct}")
        return self


@dataclass
class NvState:
    """What the firmware keeps in EEPROM."""

    tray: int = 1
    hole: int = 1
    filled: int = 0  # bit i = hole i+1 holds a sample
    unc: int = 0  # bit i = a punch at hole i+1 was interrupted by a reset: may hold a sample
    pending: int = 0  # hole being punched right now (0 = none)
    last_seq: int = 0
    last_cmd: str = ""
    last_reply: str = ""
    boots: int = 0


class Reboot(Exception):
    """Raised by simulated hardware to cut power in the middle of a command."""


class Hardware:
    """The pins and EEPROM the core drives; the Arduino sketch implements the same calls."""

    def now_ms(self) -> int: ...
    def delay_ms(self, ms: int) -> None: ...
    def coil(self, on: bool) -> None: ...
    def enable(self, on: bool) -> None: ...
    def step(self) -> None: ...
    def home_switch(self) -> bool: ...
    def index_switch(self) -> bool: ...
    def lid_closed(self) -> bool: ...
    def load(self) -> NvState | None: ...
    def save(self, nv: NvState) -> None: ...


def _hex(mask: int) -> str:
    return f"{mask:X}"


class Core:
    """Protocol parser and state machine (mirror of ee_core.cpp)."""

    def __init__(self, hw: Hardware, cfg: FirmwareConfig | None = None):
        self.hw = hw
        self.cfg = (cfg or FirmwareConfig()).validate()
        self.nv = NvState()
        self.homed = False
        self.lost = False  # position lost by a stall (only a home switch recovers it)
        self.last_on_ms = 0
        self.last_off_ms = 0
        self._rx = bytearray()
        self._overflow = False

    # -- boot ------------------------------------------------------------------
    def boot(self) -> bytes:
        self.hw.coil(False)
        self.hw.enable(False)
        nv = self.hw.load()
        self.nv = copy.copy(nv) if nv is not None else NvState()
        if not 1 <= self.nv.hole <= self.cfg.holes:
            self.nv = NvState()
        self.nv.boots += 1
        if self.nv.pending:
            self.nv.unc |= 1 << (self.nv.pending - 1)
            self.nv.pending = 0
        self.hw.save(self.nv)
        self.homed = False
        self.lost = False
        # thermal guard: assume the coil was on for the longest pulse just before the reset
        self.last_on_ms = self.cfg.max_pulse_ms
        self.last_off_ms = self.hw.now_ms()
        self._rx.clear()
        self._overflow = False
        return P.encode_reply(0, True, "BOOT", {"fw": FIRMWARE_VERSION, "boots": self.nv.boots, "hole": self.nv.hole,
                                               "unc": _hex(self.nv.unc)})

    # -- bytes in, lines out ------------------------------------------------------
    def receive(self, data: bytes) -> list[bytes]:
        """Feed received bytes; return the reply lines of the lines they complete.

        Byte by byte (as ee_core.cpp does it): '$' starts a frame and drops noise
        before it, a line longer than MAX_LINE is answered BAD_FRAME, '\\n' ends a line.
        Done here on slices of the input, which is the same and faster in Python.
        """
        out = []
        data = bytes(data)
        while data:
            part, nl, data = data.partition(b"\n")
            d = part.rfind(b"$")
            if d >= 0:
                self._rx.clear()
                self._overflow = False
                part = part[d:]
            room = P.MAX_LINE + 1 - len(self._rx)
            if len(part) > room:
                self._rx += part[:room]
                self._overflow = True
            else:
                self._rx += part
            if not nl:
                break
            line, over = bytes(self._rx), self._overflow
            self._rx.clear()
            self._overflow = False
            if over:
                out.append(self._err(0, P.ErrorCode.BAD_FRAME))
                continue
            if line.endswith(b"\r"):
                line = line[:-1]
            if line:
                out.append(self.handle(line))
        return out

    def _err(self, seq: int, code: P.ErrorCode, extra: dict | None = None) -> bytes:
        fields = {"hole": self.nv.hole, **(extra or {})}
        return P.encode_reply(seq, False, code.name, fields, code=int(code))

    def handle(self, line: bytes) -> bytes:
        try:
            cmd = P.decode_command(line)
        except P.ProtocolError as e:
            return self._err(e.seq, e.code)
        seq = cmd.seq
        if seq and seq == self.nv.last_seq and cmd.text == self.nv.last_cmd:
            return self.nv.last_reply.encode("ascii")
        # arguments
        hole_arg = 0
        if cmd.name in P.HOLE_ARG:
            if len(cmd.args) > 1:
                return self._err(seq, P.ErrorCode.BAD_ARG)
            if cmd.args:
                a = cmd.args[0]
                if not a.isdigit() or len(a) > 2 or not 1 <= int(a) <= self.cfg.holes:
                    return self._err(seq, P.ErrorCode.BAD_ARG)
                hole_arg = int(a)
        elif cmd.args:
            return self._err(seq, P.ErrorCode.BAD_ARG)
        name = cmd.name
        if name == "HELLO":
            c = self.cfg
            return P.encode_reply(seq, True, "HELLO", {"fw": FIRMWARE_VERSION, "proto": P.PROTOCOL_VERSION,
                                                       "holes": c.holes, "sph": c.steps_per_hole, "last": self.nv.last_seq,
                                                       "boots": self.nv.boots, "hole": self.nv.hole})
        if name == "STATUS":
            return P.encode_reply(seq, True, "STATUS", self._status_fields())
        refusal = self._check(name, hole_arg)
        if refusal is not None:
            code, extra = refusal
            return self._err(seq, code, extra)
        reply = getattr(self, "_do_" + name.lower())(seq)
        if seq:  # typed commands (seq 0) are not kept: they must not evict the host's last command
            self.nv.last_seq, self.nv.last_cmd, self.nv.last_reply = seq, cmd.text, reply.decode("ascii")
        self.hw.save(self.nv)
        return reply

    def _status_fields(self) -> dict:
        return {"tray": self.nv.tray, "hole": self.nv.hole, "filled": _hex(self.nv.filled), "unc": _hex(self.nv.unc),
                "homed": int(self.homed), "lid": int(self._lid_closed()), "cool": self._cool_ms(),
                "boots": self.nv.boots}

    def _lid_closed(self) -> bool:
        return self.hw.lid_closed() if self.cfg.has_lid else True

    def _cool_ms(self) -> int:
        rest = self.last_on_ms * (100 - self.cfg.duty_pct) // self.cfg.duty_pct
        since = (self.hw.now_ms() - self.last_off_ms) % 2**32  # millis() is 32 bits: it wraps every ~49.7 days
        return max(0, rest - since)

    def _used(self) -> int:
        return self.nv.filled | self.nv.unc

    def _check(self, name: str, hole_arg: int):
        """The refusal (code, extra fields) of a command, or None to run it."""
        E = P.ErrorCode
        if name == "STOP":
            return None
        if not self._lid_closed():
            return E.LID_OPEN, None
        if name == "HOME":
            return None
        if not self.homed:
            return E.NOT_HOMED, None
        if name == "NEWTRAY":
            return None
        if name in ("PUNCH", "SAMPLE"):
            if self._used() == self.cfg.all_holes:
                return E.TRAY_FULL, None
            if hole_arg and hole_arg != self.nv.hole:
                return E.WRONG_HOLE, None
            if self._used() >> (self.nv.hole - 1) & 1:
                return E.HOLE_FILLED, None
            cool = self._cool_ms()
            if cool > 0:
                return E.BUSY, {"wait": cool}
            return None
        # ADVANCE
        if hole_arg and hole_arg != self.nv.hole:
            return E.WRONG_HOLE, None
        if self.nv.hole >= self.cfg.holes:
            return E.TRAY_FULL, None
        return None

    # -- actions -----------------------------------------------------------------
    def _punch(self) -> None:
        self.nv.pending = self.nv.hole
        self.hw.save(self.nv)
        pulse = min(self.cfg.pulse_ms, self.cfg.max_pulse_ms)
        self.hw.coil(True)
        self.last_on_ms = pulse
        self.hw.delay_ms(pulse)
        self.hw.coil(False)
        self.last_off_ms = self.hw.now_ms()
        self.nv.filled |= 1 << (self.nv.hole - 1)
        self.nv.pending = 0
        self.hw.save(self.nv)

    def _move_holes(self, n: int) -> bool:
        """Step ``n`` holes forward; False on a stall (index slot not left or not found)."""
        self.hw.enable(True)
        for _ in range(n):
            left = not self.cfg.has_index
            for _ in range(self.cfg.steps_per_hole):
                self.hw.step()
                self.hw.delay_ms(self.cfg.step_ms)
                if self.cfg.has_index and not self.hw.index_switch():
                    left = True
            if self.cfg.has_index and not (left and self.hw.index_switch()):
                self.homed = False
                self.lost = True
                return False
        return True

    def _stall(self, seq: int, extra: dict | None = None) -> bytes:
        return self._err(seq, P.ErrorCode.STALL, extra)

    def _do_home(self, seq: int) -> bytes:
        if self.cfg.has_home:
            self.hw.enable(True)
            budget = self.cfg.steps_per_rev + self.cfg.steps_per_hole
            while not self.hw.home_switch():
                if budget == 0:
                    self.homed = False
                    return self._stall(seq)
                self.hw.step()
                self.hw.delay_ms(self.cfg.step_ms)
                budget -= 1
            self.homed = True  # at hole 1's position; go to the stored hole
            if not self._move_holes(self.nv.hole - 1):
                return self._stall(seq)
        elif self.lost:
            return self._stall(seq)
        self.homed = True
        self.lost = False
        return P.encode_reply(seq, True, "HOME", {"hole": self.nv.hole})

    def _do_punch(self, seq: int) -> bytes:
        self._punch()
        return P.encode_reply(seq, True, "PUNCH", {"hole": self.nv.hole})

    def _do_advance(self, seq: int) -> bytes:
        if not self._move_holes(1):
            return self._stall(seq)
        self.nv.hole += 1
        return P.encode_reply(seq, True, "ADVANCE", {"hole": self.nv.hole})

    def _do_sample(self, seq: int) -> bytes:
        punched = self.nv.hole
        self._punch()
        if punched == self.cfg.holes:
            return P.encode_reply(seq, True, "SAMPLE", {"punched": punched, "hole": self.nv.hole, "full": 1})
        if not self._move_holes(1):
            return self._stall(seq, {"punched": punched})
        self.nv.hole += 1
        return P.encode_reply(seq, True, "SAMPLE", {"punched": punched, "hole": self.nv.hole})

    def _do_newtray(self, seq: int) -> bytes:
        if not self._move_holes((self.cfg.holes - self.nv.hole + 1) % self.cfg.holes):
            return self._stall(seq)
        self.nv.tray += 1
        self.nv.hole = 1
        self.nv.filled = 0
        self.nv.unc = 0
        return P.encode_reply(seq, True, "NEWTRAY", {"tray": self.nv.tray, "hole": 1})

    def _do_stop(self, seq: int) -> bytes:
        self.hw.coil(False)
        self.hw.enable(False)
        self.homed = False
        return P.encode_reply(seq, True, "STOP", {"hole": self.nv.hole})


# ---------------------------------------------------------------------------------------
# the simulated world
# ---------------------------------------------------------------------------------------


@dataclass
class Faults:
    """Fault probabilities: per byte (lost, garble), per command (the rest)."""

    lost: float = 0.0  # a byte vanishes (either direction)
    garble: float = 0.0  # a byte is flipped (either direction)
    delay: float = 0.0  # a reply arrives late (after the host's timeout)
    disconnect: float = 0.0  # the USB link drops; reopening resets the board (DTR)
    reboot: float = 0.0  # the board resets at a random point of a command
    stall: float = 0.0  # the motor loses steps during a move
    lid: float = 0.0  # the lid is opened for a while

    NAMES = ("lost", "garble", "delay", "disconnect", "reboot", "stall", "lid")

    @classmethod
    def parse(cls, spec: str) -> Faults:
        """``"lost:0.01,reboot:0.05"``; ``"default"`` is a mix of every fault; ``""``/``"none"`` none."""
        spec = (spec or "").strip()
        if spec in ("", "none", "0"):
            return cls()
        if spec == "default":
            return cls(lost=0.002, garble=0.002, delay=0.02, disconnect=0.01, reboot=0.02, stall=0.03, lid=0.02)
        out = cls()
        for part in spec.split(","):
            name, sep, val = part.partition(":")
            name = name.strip()
            if not sep or name not in cls.NAMES:
                raise InvalidParameter(f"faults item {part!r} must be NAME:P with NAME one of {', '.join(cls.NAMES)}")
            try:
                p = float(val)
            except ValueError:
                raise InvalidParameter(f"faults item {part!r}: probability {val!r} is not a number") from None
            if not 0.0 <= p <= 1.0:
                raise InvalidParameter(f"faults item {part!r}: probability must be in [0, 1]")
            setattr(out, name, p)
        return out

    def any(self) -> bool:
        return any(getattr(self, n) > 0 for n in self.NAMES)


@dataclass
class World:
    """Ground truth a real device cannot report: where the tray is and what it holds."""

    phys: int = 0  # shaft position in steps (0 = hole 1 under the punch)
    discs: list[int] = field(default_factory=list)  # leaf discs per hole of the fitted tray
    trays: list[list[int]] = field(default_factory=list)  # discs of the trays taken out
    misplaced: int = 0  # punches fired while no hole was under the punch
    coil_on_ms: int = -1  # device time the coil went on (-1: off)
    pulses: list[tuple[int, int]] = field(default_factory=list)  # (on, off) device ms of every pulse
    lid_open_until: int = -1


class SimHardware(Hardware):
    """Pins of a simulated end effector on a virtual millisecond clock."""

    def __init__(self, cfg: FirmwareConfig, world: World, rng, faults: Faults, trace: list | None = None,
                 state_path: Path | None = None, realtime_ms: float = 0.0):
        self.cfg, self.world, self.rng, self.faults = cfg, world, rng, faults
        self.t = 0
        self.flash: NvState | None = None
        self.trace = trace
        self.state_path = state_path
        self.realtime_ms = realtime_ms
        self.reboot_in = -1  # hardware calls until a reset (-1: none)
        self.stall_steps = 0  # steps the motor will lose
        self.enabled = False
        if not world.discs:
            world.discs = [0] * cfg.holes

    def _tick(self) -> None:
        if self.reboot_in >= 0:
            if self.reboot_in == 0:
                self.reboot_in = -1
                if self.world.coil_on_ms >= 0:  # power is gone: the coil drops
                    self.world.pulses.append((self.world.coil_on_ms, self.t))
                    self.world.coil_on_ms = -1
                raise Reboot()
            self.reboot_in -= 1

    def _sleep(self) -> None:
        if self.realtime_ms > 0:
            import time

            time.sleep(self.realtime_ms / 1000.0)

    def now_ms(self) -> int:
        return self.t % 2**32  # as millis(): 32 bits, wraps after ~49.7 days

    def delay_ms(self, ms: int) -> None:
        self.t += int(ms)

    def coil(self, on: bool) -> None:
        self._tick()
        w = self.world
        if on and w.coil_on_ms < 0:
            w.coil_on_ms = self.t
            spr, sph = self.cfg.steps_per_rev, self.cfg.steps_per_hole
            pos = w.phys % spr
            if pos % sph == 0:
                w.discs[pos // sph] += 1
            else:
                w.misplaced += 1
            if self.trace is not None:
                self.trace.append((self.t, "coil_on", pos // sph + 1))
            self.persist_world()
            self._sleep()
        elif not on and w.coil_on_ms >= 0:
            w.pulses.append((w.coil_on_ms, self.t))
            w.coil_on_ms = -1
            if self.trace is not None:
                self.trace.append((self.t, "coil_off", 0))

    def enable(self, on: bool) -> None:
        self.enabled = bool(on)

    def step(self) -> None:
        self._tick()
        if self.stall_steps > 0:
            self.stall_steps -= 1
        else:
            self.world.phys = (self.world.phys + 1) % self.cfg.steps_per_rev
        if self.trace is not None:
            self.trace.append((self.t, "step", self.world.phys))
        if self.world.phys % self.cfg.steps_per_hole == 0:
            self.persist_world()
            self._sleep()

    def home_switch(self) -> bool:
        return self.world.phys % self.cfg.steps_per_rev == 0

    def index_switch(self) -> bool:
        return self.world.phys % self.cfg.steps_per_hole == 0

    def lid_closed(self) -> bool:
        return self.t >= self.world.lid_open_until

    def load(self) -> NvState | None:
        return copy.copy(self.flash) if self.flash is not None else None

    def save(self, nv: NvState) -> None:
        self._tick()
        self.flash = copy.copy(nv)
        self.persist_world()

    # -- the state file ------------------------------------------------------------
    def persist_world(self) -> None:
        if self.state_path is None:
            return
        from leafkit.fsutil import write_json

        write_json(self.state_path, {"synthetic": True, "nv": asdict(self.flash) if self.flash else None,
                                     "world": {k: v for k, v in asdict(self.world).items() if k not in ("pulses",)},
                                     "holes": self.cfg.holes})

    @staticmethod
    def read_state(path: Path) -> tuple[NvState | None, World]:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
        try:
            nv = NvState(**doc["nv"]) if doc.get("nv") else None
            w = doc.get("world") or {}
            world = World(**{k: v for k, v in w.items() if k in World.__dataclass_fields__})
        except (AttributeError, KeyError, TypeError) as exc:  # a JSON file, but not a simulator's state
            from leafkit.errors import FileFormatError

            raise FileFormatError(f"simulator state file {path}: not a leafkit simulator state ({exc})") from None
        world.coil_on_ms = -1
        world.lid_open_until = -1
        return nv, world


class SimDevice:
    """A simulated end effector behind a serial line, on a virtual clock.

    ``write(data)`` delivers host bytes (through the byte faults) to the
    firmware, which answers at the device time its blocking command ends;
    ``read_ready(now_ms)`` hands the host what has arrived by ``now_ms``.
    """

    BOOT_MS = 300

    def __init__(self, cfg: FirmwareConfig | None = None, faults: Faults | None = None, seed: int | None = 0,
                 state_path: str | os.PathLike | None = None, realtime_ms: float = 0.0, trace: bool = False):
        import numpy as np

        self.cfg = (cfg or FirmwareConfig()).validate()
        self.faults = faults or Faults()
        self.rng = np.random.default_rng(seed)
        self.state_path = Path(state_path) if state_path else None
        nv, world = None, World()
        if self.state_path is not None and self.state_path.exists():
            nv, world = SimHardware.read_state(self.state_path)
        self.trace: list | None = [] if trace else None
        self.hw = SimHardware(self.cfg, world, self.rng, self.faults, self.trace, self.state_path, realtime_ms)
        self.hw.flash = nv
        self.world = world
        self.core = Core(self.hw, self.cfg)
        self.outbox: list[tuple[int, bytes]] = []  # (arrival host ms, bytes)
        self.busy_until = 0
        self.disconnected = False
        self.counts = {n: 0 for n in Faults.NAMES}
        self._gap: int | None = None  # bytes until the next lost or garbled one
        self.commands = 0
        self._boot(0)

    # -- power -----------------------------------------------------------------------
    def _boot(self, t: int) -> None:
        self.hw.t = t
        self.hw.reboot_in = -1
        banner = self.core.boot()
        self.hw.t += self.BOOT_MS
        self.busy_until = self.hw.t
        self._send(banner, self.hw.t)
        if self.trace is not None:
            self.trace.append((self.hw.t, "boot", self.core.nv.boots))

    def reset(self, t: int) -> None:
        """Power-cycle the board (DTR on reopening the port, brown-out, watchdog)."""
        self.hw.coil(False) if self.world.coil_on_ms >= 0 else None
        self._boot(max(t, self.busy_until))

    # -- the serial line ------------------------------------------------------------
    def _corrupt(self, data: bytes) -> bytes:
        """Drop or flip bytes, each with its probability (independently per byte).

        The gap to the next faulty byte is drawn from the geometric distribution, which is
        the same process as a coin per byte and lets clean stretches pass untouched.
        """
        f = self.faults
        p = f.lost + f.garble
        if p <= 0 or not data:
            return data
        if self._gap is None:
            self._gap = int(self.rng.geometric(p))
        if self._gap > len(data):
            self._gap -= len(data)
            return data
        out = bytearray(data)
        i = self._gap - 1  # index of the faulty byte
        drop = []
        while i < len(out):
            if self.rng.random() < f.lost / p:
                drop.append(i)
                self.counts["lost"] += 1
            else:
                out[i] ^= int(self.rng.integers(1, 256))
                self.counts["garble"] += 1
            i += int(self.rng.geometric(p))
        self._gap = i - len(out) + 1
        for j in reversed(drop):
            del out[j]
        return bytes(out)

    def _send(self, line: bytes, t: int) -> None:
        self.outbox.append((t, self._corrupt(line)))

    def write(self, data: bytes, now_ms: int) -> None:
        data = self._corrupt(bytes(data))
        while data:
            part, nl, data = data.partition(b"\n")
            if part:
                self.hw.t = max(now_ms, self.busy_until)
                self.core.receive(part)
            if nl:
                self._end_of_line(now_ms)

    def _end_of_line(self, now_ms: int) -> None:
        t0 = max(now_ms, self.busy_until)
        self.hw.t = t0
        self.commands += 1
        f, rng = self.faults, self.rng
        if f.lid > 0 and rng.random() < f.lid:
            self.counts["lid"] += 1
            self.world.lid_open_until = t0 + int(rng.integers(200, 3000))
        if f.stall > 0 and rng.random() < f.stall:
            self.counts["stall"] += 1
            self.hw.stall_steps = int(rng.integers(1, self.cfg.steps_per_hole + 1))
        rebooting = f.reboot > 0 and rng.random() < f.reboot
        if rebooting:
            self.counts["reboot"] += 1
            self.hw.reboot_in = int(rng.integers(0, 30))
        tray_before = self.core.nv.tray
        try:
            replies = self.core.receive(b"\n")
            if rebooting and self.hw.reboot_in >= 0:  # the command ended first: reset before the reply
                self.hw.reboot_in = -1
                raise Reboot()
        except Reboot:
            if self.core.nv.tray != tray_before:
                self.fit_new_tray()
            self._boot(self.hw.t)
            return
        if self.core.nv.tray != tray_before:  # NEWTRAY ran: the operator has fitted an empty tray
            self.fit_new_tray()
        self.busy_until = self.hw.t
        extra = 0
        if replies and f.delay > 0 and rng.random() < f.delay:
            self.counts["delay"] += 1
            extra = int(rng.integers(500, 4000))
        for r in replies:
            self._send(r, self.hw.t + extra)
            if self.trace is not None:
                self.trace.append((self.hw.t, "reply", r.decode("ascii", "replace").strip()))
        self.hw._sleep()

    def read_ready(self, now_ms: int) -> bytes:
        ready = [x for x in self.outbox if x[0] <= now_ms]
        if not ready:
            return b""
        self.outbox = [x for x in self.outbox if x[0] > now_ms]
        return b"".join(b for _, b in sorted(ready, key=lambda x: x[0]))

    def next_arrival(self) -> int | None:
        return min((t for t, _ in self.outbox), default=None)

    def cut_power_after(self, calls: int) -> None:
        """Reset the board at its ``calls``-th next hardware call (save, coil, step): a power cut."""
        self.hw.reboot_in = int(calls)

    # -- ground truth for tests -----------------------------------------------------------
    def fit_new_tray(self) -> None:
        """The operator takes the full tray out and fits an empty one."""
        self.world.trays.append(list(self.world.discs))
        self.world.discs = [0] * self.cfg.holes
