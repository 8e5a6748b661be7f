"""pyserial URL handler for ``sim://``: a simulated end effector or GPS receiver.

:func:`serial.serial_for_url` finds this module once ``leafkit.device`` is in
``serial.protocol_handler_packages`` (importing :mod:`leafkit.device` adds it).

``sim://[ee]?OPTIONS``   the end effector (:class:`leafkit.device.firmware_sim.SimDevice`)
    faults=SPEC      ``lost:P,garble:P,delay:P,disconnect:P,reboot:P,stall:P,lid:P`` or ``default``
    seed=N           random seed of the faults (default 0)
    delay_ms=MS      real milliseconds spent per coil pulse, hole moved and reply (default 0:
                     everything runs on a virtual clock, as fast as the host can go)
    state=FILE       keep EEPROM and tray (ground truth) in FILE, so that the device keeps its
                     tray position across host processes
    holes=N, home=0|1, index=0|1, lid=0|1, pulse_ms=MS   firmware settings
``sim://gps?OPTIONS``    a u-blox-like receiver (:class:`leafkit.device.gps.GpsSim`), see there.

The port runs on a virtual clock: a read that finds nothing advances the clock
by the port's timeout instead of sleeping, so a host talking to it through the
ordinary pyserial calls sees the same timing as on hardware, only faster.
"""

from __future__ import annotations

import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException


def _options(url: str) -> tuple[str, dict[str, str]]:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "sim":
        raise SerialException(f"expected a URL sim://[ee|gps]?options, got {url!r}")
    kind = (parts.netloc or parts.path.strip("/") or "ee").lower()
    opts = {k: v[-1] for k, v in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items()}
    return kind, opts


class Serial(SerialBase):
    """A pyserial port whose other end is a simulated device."""

    def __init__(self, *args, **kwargs):
        self.sim = None
        self.kind = None
        self._clock_ms = 0.0
        self._rx = bytearray()
        self._down = False
        self._dtr_reset = True
        super().__init__(*args, **kwargs)

    # -- life cycle ------------------------------------------------------------------
    def open(self):
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.sim is None:
            self._create(self._port)
        elif self.kind == "ee" and self._dtr_reset:
            self.sim.reset(int(self._clock_ms))  # opening the port pulses DTR: the board resets
        self._down = False
        self._rx.clear()
        self.is_open = True

    def _create(self, url: str) -> None:
        from leafkit.errors import InvalidParameter

        kind, opts = _options(url)
        try:
            if kind == "ee":
                from leafkit.device.firmware_sim import Faults, FirmwareConfig, SimDevice

                cfg = FirmwareConfig()
                for key, attr in (("holes", "holes"), ("pulse_ms", "pulse_ms")):
                    if key in opts:
                        setattr(cfg, attr, int(opts.pop(key)))
                for key in ("home", "index", "lid"):
                    if key in opts:
                        setattr(cfg, "has_" + key, opts.pop(key) not in ("0", "false", "no"))
                faults = Faults.parse(opts.pop("faults", ""))
                seed = int(opts.pop("seed", "0"))
                delay = float(opts.pop("delay_ms", "0"))
                if not 0 <= delay <= 10_000:  # NaN fails too
                    raise InvalidParameter(f"sim:// delay_ms must be 0..10000 ms, got {delay!r}")
                state = opts.pop("state", None) or None
                trace = opts.pop("trace", "0") not in ("0", "false", "no")
                self._dtr_reset = opts.pop("dtr_reset", "1") not in ("0", "false", "no")
                if opts:
                    raise InvalidParameter(f"sim:// option(s) {', '.join(sorted(opts))} unknown; known: faults, seed, "
                                           "delay_ms, state, holes, pulse_ms, home, index, lid, dtr_reset")
                self.sim = SimDevice(cfg, faults, seed, state, realtime_ms=delay, trace=trace)
            elif kind == "gps":
                from leafkit.device.gps import GpsSim

                self.sim = GpsSim.from_options(opts)
            else:
                raise InvalidParameter(f"sim:// device {kind!r} unknown: expected sim://?... (end effector) or sim://gps?...")
        except ValueError as exc:
            if isinstance(exc, InvalidParameter):
                raise
            raise InvalidParameter(f"sim:// URL {url!r}: {exc}") from None
        self.kind = kind

    def close(self):
        self.is_open = False
        super().close()

    def _reconfigure_port(self):
        pass

    def _update_dtr_state(self):
        pass

    def _update_rts_state(self):
        pass

    def _update_break_state(self):
        pass

    # -- virtual time ----------------------------------------------------------------
    def sim_clock(self) -> float:
        """The virtual clock in seconds (what the host uses instead of time.monotonic)."""
        return self._clock_ms / 1000.0

    def sim_sleep(self, seconds: float) -> None:
        self._clock_ms += max(0.0, float(seconds)) * 1000.0

    def _check(self):
        if not self.is_open:
            raise PortNotOpenError()
        if self._down:
            raise SerialException(f"{self._port}: device disconnected (USB link dropped); reopen the port")

    def _pull(self):
        self._rx += self.sim.read_ready(int(self._clock_ms))

    @property
    def in_waiting(self):
        self._check()
        self._pull()
        return len(self._rx)

    def read(self, size=1):
        self._check()
        self._pull()
        if not self._rx:
            timeout = self._timeout if self._timeout is not None else 3600.0
            nxt = self.sim.next_arrival()
            limit = self._clock_ms + timeout * 1000.0
            if nxt is not None and nxt <= limit:
                self._clock_ms = max(self._clock_ms, float(nxt))
                self._pull()
            else:
                self._clock_ms = limit
        data = bytes(self._rx[:size])
        del self._rx[:size]
        return data

    def write(self, data):
        self._check()
        data = bytes(data)
        sim = self.sim
        if self.kind == "ee" and sim.faults.disconnect > 0 and data.endswith(b"\n"):
            r = sim.rng.random()
            if r < sim.faults.disconnect:
                sim.counts["disconnect"] += 1
                self._down = True
                if r < sim.faults.disconnect / 2:  # dropped before the line got through
                    raise SerialException(f"{self._port}: write failed: device disconnected")
                sim.write(data, int(self._clock_ms))  # ... or after: the reply is lost
                sim.outbox.clear()
                raise SerialException(f"{self._port}: device disconnected")
        sim.write(data, int(self._clock_ms))
        return len(data)

    def reset_input_buffer(self):
        self._check()
        self._pull()
        self._rx.clear()

    def reset_output_buffer(self):
        self._check()

    @property
    def out_waiting(self):
        return 0

    @property
    def cts(self):
        return True

    @property
    def dsr(self):
        return True

    @property
    def ri(self):
        return False

    @property
    def cd(self):
        return True


__all__ = ["Serial"]
