"""GPS fixes from NMEA GGA/RMC sentences (u-blox ZED-F9P or any NMEA receiver).

:class:`GpsReader` opens the receiver with :func:`serial.serial_for_url` (a
real port, ``socket://`` for an NTRIP/ser2net bridge, or ``sim://gps?...``),
parses sentences with pynmea2 and returns a :class:`Fix` per sample.  A
position is ``ok`` only if the receiver reported a valid fix (GGA quality > 0)
while the sample was being taken; otherwise the last valid position is kept
but marked ``stale`` with its age, or the fix is ``none`` when there never was
one.  A stale fix is never passed off as a fresh one.

GGA fix quality: 0 no fix, 1 GPS, 2 DGPS/SBAS, 4 RTK fixed, 5 RTK float, 6 dead reckoning.
"""

from __future__ import annotations

import datetime as dt
import time
import warnings
from dataclasses import dataclass

from leafkit.errors import DeviceError, InvalidParameter

QUALITY_NAMES = {0: "no fix", 1: "GPS", 2: "DGPS", 3: "PPS", 4: "RTK fixed", 5: "RTK float", 6: "dead reckoning",
                 7: "manual", 8: "simulation"}
GPS_STATES = ("ok", "stale", "none")


@dataclass(frozen=True)
class Fix:
    """One GPS reading as recorded with a sample.

    state : 'ok' (a valid fix arrived for this sample), 'stale' (lat/lon/alt are the
        last valid fix, ``age_s`` old) or 'none' (no valid fix ever; lat/lon/alt None).
    quality : the GGA fix quality of the latest sentence (None when nothing was heard).
    """

    state: str
    quality: int | None = None
    lat: float | None = None
    lon: float | None = None
    alt: float | None = None
    age_s: float | None = None
    gps_utc: str | None = None
    sats: int | None = None
    hdop: float | None = None

    @classmethod
    def missing(cls) -> Fix:
        return cls(state="none")


class GpsReader:
    """Reads NMEA from a receiver and returns one :class:`Fix` per call to :meth:`fix`.

    Parameters
    ----------
    url : str
        Port or URL for :func:`serial.serial_for_url`.
    wait_s : float
        How long :meth:`fix` waits for a fresh GGA sentence (a receiver at 1 Hz sends one per second).
    baudrate : int
        The ZED-F9P's default UART speed is 38400.
    flush : bool
        Drop what the port buffered before each :meth:`fix`, so that only sentences sent while
        the sample is taken count (default True).
    """

    def __init__(self, url: str, wait_s: float = 1.5, baudrate: int = 38400, flush: bool = True):
        import serial

        import leafkit.device  # noqa: F401 - registers sim://

        if not wait_s > 0:
            raise InvalidParameter(f"GPS wait_s must be > 0 s, got {wait_s!r}")
        self.url, self.wait_s, self.flush, self.baudrate = url, float(wait_s), bool(flush), baudrate
        self.port_failures = 0  # times the port failed during fix() (each answered with a stale or missing fix)
        self._outage = False
        try:
            self.port = self._open()
        except (serial.SerialException, OSError, ValueError) as exc:
            if type(exc).__module__.startswith("leafkit"):
                raise
            raise DeviceError(f"cannot open GPS port {url!r}: {exc}") from None
        self._clock = getattr(self.port, "sim_clock", time.monotonic)
        self._buf = bytearray()
        self._last_valid: tuple[float, object] | None = None  # (clock, GGA)
        self._date: dt.date | None = None
        self._rmc: dt.datetime | None = None  # date and time of the latest RMC (naive UTC)
        self.bad_sentences = 0

    def close(self) -> None:
        if self.port is not None:
            self.port.close()

    def _open(self):
        import serial

        return serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=min(0.25, self.wait_s))

    def _lost(self, exc: BaseException) -> None:
        """The port failed: close it, warn once per outage, and try to open it again (for the next fix)."""
        self.port_failures += 1
        if not self._outage:
            self._outage = True
            warnings.warn(f"GPS port {self.url!r} failed ({exc}): samples are logged with the last fix as "
                          "stale (or none) until it answers again", UserWarning, stacklevel=3)
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - a port that failed may fail to close too; it is replaced below
            pass
        self.port = _DeadPort()
        self._buf.clear()
        try:
            self.port = self._open()
        except Exception:  # noqa: BLE001 - still gone: the next fix() tries again
            pass

    def _feed(self, line: bytes):
        import pynmea2

        try:
            msg = pynmea2.parse(line.decode("ascii", errors="strict").strip(), check=True)
        except (pynmea2.ParseError, UnicodeDecodeError, ValueError, AttributeError, IndexError, KeyError, TypeError):
            # pynmea2 indexes the fields of proprietary sentences ($PUBX, $PASH...) without checking their count
            self.bad_sentences += 1
            return None
        kind = getattr(msg, "sentence_type", "")
        try:
            if kind == "RMC":
                day = msg.datestamp  # pynmea2 gives a date, or raises / leaves the raw text when it is malformed
                if day is not None and not isinstance(day, dt.date):
                    raise ValueError("bad date")
                if day is not None:
                    self._date = day
                    t = getattr(msg, "timestamp", None)
                    self._rmc = dt.datetime.combine(day, t).replace(tzinfo=None) if isinstance(t, dt.time) else None
                return None
            if kind != "GGA":
                return None
            gga = _gga_fields(msg)
            gga["utc"] = self._gga_utc(gga["time"])  # dated now: a stale fix keeps the day it was taken
            return gga
        except (ValueError, TypeError, AttributeError, OverflowError):
            # a sentence whose checksum is right but whose fields are not numbers (sats "1x", an empty
            # coordinate with a fix, latitude 91 deg): counted and skipped, never a traceback or a 0,0 fix
            self.bad_sentences += 1
            return None

    def fix(self) -> Fix:
        """Wait up to ``wait_s`` for a GGA sentence and return the fix for a sample taken now."""
        import serial

        deadline = self._clock() + self.wait_s
        latest = None
        try:
            if self.flush:
                self.port.reset_input_buffer()  # only sentences from now on describe this sample
            while latest is None and self._clock() < deadline:
                chunk = self.port.read(max(1, self.port.in_waiting))
                self._buf += chunk
                while b"\n" in self._buf:
                    line, _, rest = bytes(self._buf).partition(b"\n")
                    self._buf = bytearray(rest)
                    gga = self._feed(line)
                    if gga is not None:
                        latest = gga
                if len(self._buf) > 1024:
                    self._buf.clear()
        except (serial.SerialException, OSError) as exc:
            # A receiver unplugged or a dropped NMEA socket must not stop the sampling: the sample is
            # recorded with the last fix as stale (or none), and the port is opened again for the next.
            self._lost(exc)
        now = self._clock()
        quality = None
        if latest is not None:
            self._outage = False
            quality = latest["quality"]
            if quality > 0 and latest["lat"] is not None:
                self._last_valid = (now, latest)
                return self._make("ok", quality, latest, 0.0)
        if self._last_valid is not None:
            t, gga = self._last_valid
            return self._make("stale", quality, gga, now - t)
        return Fix(state="none", quality=quality)

    def _gga_utc(self, t: dt.time | None) -> str | None:
        """A GGA time (no date in GGA) with the date of the latest RMC, in the sample log's format
        (``2026-12-25T06:32:08.030Z``).  Across UTC midnight the two sentences of an epoch can carry
        different days: the GGA time is put on the day that brings it within 12 h of the RMC's time."""
        if t is None:
            return None
        t = t.replace(tzinfo=None)
        if self._rmc is not None:
            when = dt.datetime.combine(self._rmc.date(), t)
            if when - self._rmc > dt.timedelta(hours=12):
                when -= dt.timedelta(days=1)
            elif self._rmc - when > dt.timedelta(hours=12):
                when += dt.timedelta(days=1)
        else:
            when = dt.datetime.combine(self._date or dt.datetime.now(dt.UTC).date(), t)
        return when.isoformat(timespec="milliseconds") + "Z"

    def _make(self, state: str, quality: int | None, gga: dict, age: float) -> Fix:
        return Fix(state=state, quality=quality, lat=round(gga["lat"], 9), lon=round(gga["lon"], 9), alt=gga["alt"],
                   age_s=round(age, 3), gps_utc=gga.get("utc"), sats=gga["sats"], hdop=gga["hdop"])


class _DeadPort:
    """Stands in for a GPS port that failed and could not be opened again: every read fails, so
    :meth:`GpsReader.fix` tries to open the real one again."""

    in_waiting = 0

    def reset_input_buffer(self) -> None:
        raise OSError("port closed")

    def read(self, n: int = 1) -> bytes:
        raise OSError("port closed")

    def close(self) -> None:
        pass


def _gga_fields(msg) -> dict:
    """The numbers of a GGA sentence, checked: ValueError when a field is not what it must be.

    With a fix (quality > 0) the position must be there and on the Earth: pynmea2 reads an empty
    coordinate as 0.0, which must not become a fix at 0 N 0 E.
    """
    import math

    def opt(raw, conv):
        return None if raw in (None, "") else conv(raw)

    quality = opt(msg.gps_qual, int) or 0
    if quality < 0:
        raise ValueError("negative fix quality")
    lat = lon = None
    if quality > 0:
        if not msg.lat or not msg.lon or msg.lat_dir not in ("N", "S") or msg.lon_dir not in ("E", "W"):
            raise ValueError("a fix without a position (or without N/S, E/W)")
        if not (0 <= float(msg.lat[2:]) < 60 and 0 <= float(msg.lon[3:]) < 60):  # ddmm.mmmm, dddmm.mmmm
            raise ValueError("minutes of arc out of range")
        lat, lon = float(msg.latitude), float(msg.longitude)
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError("a position off the Earth")
    alt = opt(msg.altitude, float)
    hdop = opt(msg.horizontal_dil, float)
    if (alt is not None and not math.isfinite(alt)) or (hdop is not None and not (math.isfinite(hdop) and hdop >= 0)):
        raise ValueError("bad altitude or HDOP")
    sats = opt(msg.num_sats, int)
    if sats is not None and sats < 0:
        raise ValueError("negative satellite count")
    t = msg.timestamp
    if t is not None and not isinstance(t, dt.time):
        raise ValueError("bad time")
    return {"quality": quality, "lat": lat, "lon": lon, "alt": alt, "hdop": hdop, "sats": sats, "time": t}


# ------------------------------------------------------------------------------------------
# a simulated receiver
# ------------------------------------------------------------------------------------------


def _nmea_latlon(value: float, is_lat: bool) -> tuple[str, str]:
    hemi = ("N" if value >= 0 else "S") if is_lat else ("E" if value >= 0 else "W")
    v = abs(value)
    deg = int(v)
    minutes = (v - deg) * 60.0
    return (f"{deg:02d}{minutes:010.7f}" if is_lat else f"{deg:03d}{minutes:010.7f}"), hemi


class GpsSim:
    """A simulated NMEA receiver on a virtual clock (``sim://gps?...``); its output is synthetic.

    Options: ``seed``, ``lat``, ``lon``, ``alt`` (start position; default a field at
    Urbana, IL), ``quality`` (fix quality when it has a fix, default 4 = RTK fixed),
    ``rate_hz`` (default 1), ``outage`` (probability per epoch that a no-fix outage
    of 1-10 epochs starts), ``silent`` (probability per epoch that nothing is sent),
    ``garble`` (probability per sentence of a corrupted byte).
    """

    def __init__(self, seed: int = 0, lat: float = 40.0625, lon: float = -88.2467, alt: float = 222.0,
                 quality: int = 4, rate_hz: float = 1.0, outage: float = 0.0, silent: float = 0.0,
                 garble: float = 0.0):
        import numpy as np

        if not 0 < rate_hz <= 20:
            raise InvalidParameter(f"sim://gps rate_hz must be in (0, 20], got {rate_hz!r}")
        if not -90 <= lat <= 90 or not -180 <= lon <= 180 or not -1000 <= alt <= 1e5:
            raise InvalidParameter(f"sim://gps position must be lat in [-90, 90], lon in [-180, 180] and alt in "
                                   f"[-1000, 100000] m, got lat={lat!r} lon={lon!r} alt={alt!r}")
        for name, p in (("outage", outage), ("silent", silent), ("garble", garble)):
            if not 0 <= p <= 1:
                raise InvalidParameter(f"sim://gps {name} must be a probability in [0, 1], got {p!r}")
        self.rng = np.random.default_rng(seed)
        self.lat, self.lon, self.alt = float(lat), float(lon), float(alt)
        self.quality, self.period_ms = int(quality), 1000.0 / float(rate_hz)
        self.p_outage, self.p_silent, self.p_garble = float(outage), float(silent), float(garble)
        self.next_epoch = 0.0
        self.outage_left = 0
        self.faults = None

    @classmethod
    def from_options(cls, opts: dict[str, str]) -> GpsSim:
        known = {"seed": int, "lat": float, "lon": float, "alt": float, "quality": int, "rate_hz": float,
                 "outage": float, "silent": float, "garble": float}
        unknown = sorted(set(opts) - set(known))
        if unknown:
            raise InvalidParameter(f"sim://gps option(s) {', '.join(unknown)} unknown; known: {', '.join(known)}")
        try:
            return cls(**{k: known[k](v) for k, v in opts.items()})
        except ValueError as exc:
            if isinstance(exc, InvalidParameter):
                raise
            raise InvalidParameter(f"sim://gps options {opts}: {exc}") from None

    def _epoch(self) -> bytes:
        import pynmea2

        rng = self.rng
        if self.outage_left == 0 and rng.random() < self.p_outage:
            self.outage_left = int(rng.integers(1, 11))
        q = 0 if self.outage_left > 0 else self.quality
        self.outage_left = max(0, self.outage_left - 1)
        if rng.random() < self.p_silent:
            return b""
        # a few centimetres of random walk (the robot creeping along a row)
        self.lat += float(rng.normal(0, 2e-8))
        self.lon += float(rng.normal(0, 2e-8))
        now = dt.datetime.now(dt.UTC)
        hhmmss = now.strftime("%H%M%S.") + f"{now.microsecond // 10000:02d}"
        lat, ns = _nmea_latlon(self.lat, True)
        lon, ew = _nmea_latlon(self.lon, False)
        if q > 0:
            gga = pynmea2.GGA("GN", "GGA", (hhmmss, lat, ns, lon, ew, str(q), "12", "0.6", f"{self.alt:.3f}", "M",
                                            "-33.9", "M", "1.0" if q in (4, 5) else "", "0000" if q in (4, 5) else ""))
            rmc = pynmea2.RMC("GN", "RMC", (hhmmss, "A", lat, ns, lon, ew, "0.02", "", now.strftime("%d%m%y"), "", "",
                                            "R" if q in (4, 5) else "A", "V"))
        else:
            gga = pynmea2.GGA("GN", "GGA", (hhmmss, "", "", "", "", "0", "00", "99.99", "", "", "", "", "", ""))
            rmc = pynmea2.RMC("GN", "RMC", (hhmmss, "V", "", "", "", "", "", "", now.strftime("%d%m%y"), "", "",
                                            "N", "V"))
        out = bytearray()
        for s in (rmc, gga):
            line = bytearray(str(s).encode("ascii") + b"\r\n")
            if rng.random() < self.p_garble:
                i = int(rng.integers(1, len(line) - 5))
                line[i] ^= int(rng.integers(1, 128))
            out += line
        return bytes(out)

    # the port interface used by protocol_sim.Serial
    def read_ready(self, now_ms: int) -> bytes:
        out = bytearray()
        while self.next_epoch <= now_ms:
            out += self._epoch()
            self.next_epoch += self.period_ms
        return bytes(out)

    def next_arrival(self) -> float:
        return self.next_epoch

    def write(self, data: bytes, now_ms: int) -> None:
        pass  # configuration messages (UBX) are ignored

    def reset(self, now_ms: int) -> None:
        pass
